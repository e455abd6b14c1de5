"""Serve a byte-level controller emulator on a pseudo-terminal.

`PtyPort` owns a pty pair (`os.openpty`) and a symlink at a path it controls; the
symlink points at the pty's slave device, which is the serial port a client opens.
A thread reads the commands from the master side, hands them to a `Protocol`
(the emulated controller) and writes the replies back, applying the reply faults
armed on the controller that produced each reply.

Disconnect closes the master (clients see EIO, as on an unplugged USB adapter)
and removes the symlink; reconnect makes a new pty and points the same symlink at
it, so a driver can reopen the same path.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from typing import Protocol as TypingProtocol

from xyt_driver.emulators.faults import FaultState, garble, truncate

Reply = tuple[bytes, FaultState | None]


class Protocol(TypingProtocol):
    """An emulated controller as the port sees it."""

    def feed(self, data: bytes) -> list[Reply]:
        """Consume received bytes; return the replies to send, each with its faults."""
        ...

    def reset(self) -> None:
        """Forget partial input (called when the port comes back)."""
        ...


class PtyPort:
    """A pseudo-terminal serial port at a stable path, served from a thread."""

    def __init__(self, link_path: str, protocol: Protocol, *, name: str = "") -> None:
        self.path = link_path
        self.protocol = protocol
        self.name = name or os.path.basename(link_path)
        self._master: int | None = None
        self._slave: int | None = None
        self.slave_name: str | None = None
        self._lock = threading.Lock()
        self._requests: list[tuple[str, float | None]] = []
        self._reconnect_at: float | None = None
        self._closing = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self.disconnects = 0

    @property
    def connected(self) -> bool:
        return self._master is not None

    def start(self) -> None:
        """Create the pty and the symlink and start serving."""
        self._make_pty()
        self._thread = threading.Thread(target=self._serve, name=f"pty-{self.name}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop serving and remove the pty and the symlink."""
        self._closing.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._drop_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def disconnect(self, seconds: float | None = None) -> None:
        """Take the port away; bring it back after `seconds` (None/0: on `reconnect`)."""
        self._request("disconnect", seconds)

    def reconnect(self) -> None:
        """Bring a disconnected port back now (a new pty behind the same path)."""
        self._request("reconnect", None)

    def wait_connected(self, connected: bool, timeout: float = 5.0) -> bool:
        """Wait until the port is (dis)connected; True if it happened in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.connected == connected and not self._requests:
                return True
            time.sleep(0.005)
        return False

    # -- serving thread ---------------------------------------------------------

    def _request(self, what: str, seconds: float | None) -> None:
        with self._lock:
            self._requests.append((what, seconds))
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _serve(self) -> None:
        while not self._closing.is_set():
            self._handle_requests()
            master = self._master
            watch = [self._wake_r] if master is None else [self._wake_r, master]
            ready, _, _ = select.select(watch, [], [], 0.05)
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 512)
            if master is None or master not in ready:
                continue
            try:
                data = os.read(master, 4096)
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EINTR, errno.EIO):
                    continue
                raise
            for reply, faults in self.protocol.feed(data):
                self._send(reply, faults)

    def _handle_requests(self) -> None:
        with self._lock:
            requests, self._requests = self._requests, []
        for what, seconds in requests:
            if what == "disconnect":
                self._drop_pty()
                self.disconnects += 1
                self._reconnect_at = time.monotonic() + seconds if seconds else None
            elif what == "reconnect" and self._master is None:
                self._reconnect_at = time.monotonic()
        if (
            self._master is None
            and self._reconnect_at is not None
            and time.monotonic() >= self._reconnect_at
        ):
            self._reconnect_at = None
            self.protocol.reset()
            self._make_pty()

    def _send(self, reply: bytes, faults: FaultState | None) -> None:
        fault = faults.next_reply_fault() if faults is not None else None
        if fault is not None:
            if fault.kind == "no_reply":
                return
            if fault.kind == "garbled":
                reply = garble(reply)
            elif fault.kind == "truncated":
                reply = truncate(reply)
            elif fault.kind == "delay" and self._closing.wait(fault.seconds):
                return
        master = self._master
        while reply and master is not None:
            try:
                reply = reply[os.write(master, reply) :]
            except OSError:  # nobody reads (buffer full) or the pty is gone: drop it
                return

    # -- pty management ---------------------------------------------------------

    def _make_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.slave_name = os.ttyname(slave)
        tmp = f"{self.path}.new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.path)
        self._master, self._slave = master, slave

    def _drop_pty(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
