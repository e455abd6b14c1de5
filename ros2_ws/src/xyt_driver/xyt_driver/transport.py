"""Serial link shared by the PI GCS and SmarAct MCS clients (no ROS).

A `SerialLink` wraps one pyserial port opened with `serial.serial_for_url`, so a
device path, a `socket://host:port` URL or a pseudo-terminal all work. It knows
nothing about either protocol: it writes bytes, reads until a caller-supplied
completeness test says a reply is whole, and turns every way a reply can fail
into one of five exceptions whose message names the fault:

- `LinkTimeout`: nothing came back in time ("no reply");
- `LinkTruncated`: part of a reply came, then silence ("truncated reply");
- `LinkSlow`: nothing in time, but a late reply was seen while resynchronising
  ("slow reply");
- `LinkGarbled`: a whole reply came that the protocol cannot parse ("garbled
  reply"; raised by the protocol clients);
- `LinkDisconnected`: the port is gone (unplugged cable, closed pty, refused open).

After a timeout or a garbled reply the byte stream may be out of step with the
commands (a late reply would be taken for the answer to the next command), so
the link is marked `needs_resync`; the protocol clients resynchronise with a
query whose answer cannot be mistaken before their next transaction.

Locking: `transaction()` holds the link for one request/reply exchange;
`write()` alone only takes the short write lock, so a stop command goes out at once
even while another thread waits for a reply.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn

import serial

try:
    import termios
except ImportError:  # not POSIX
    termios = None

# What a port raises when it is gone (tcflush on a hung-up pty raises termios.error).
_PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError) + (
    (termios.error,) if termios is not None else ()
)

# How long one pyserial read may block before the deadline is checked again.
_POLL_S = 0.02


class LinkError(Exception):
    """A reply could not be obtained from the controller on `port`."""

    def __init__(self, message: str, *, port: str, command: str | None = None) -> None:
        super().__init__(message)
        self.port = port
        self.command = command


class LinkTimeout(LinkError):
    """No reply within the timeout."""


class LinkTruncated(LinkTimeout):
    """Part of a reply arrived, then nothing more within the timeout."""


class LinkSlow(LinkTimeout):
    """Nothing within the timeout, but a (late) reply came afterwards."""


class LinkGarbled(LinkError):
    """A reply arrived that does not have the protocol's form."""


class LinkDisconnected(LinkError):
    """The port could not be opened or disappeared."""


class SerialLink:
    """One serial port with timeouts, a transaction lock and reconnect support."""

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115200,
        timeout: float = 0.5,
        name: str = "",
    ) -> None:
        if timeout <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        self.url = url
        self.baudrate = int(baudrate)
        self.timeout = float(timeout)
        self.name = name or url
        self.needs_resync = False
        self._serial: serial.SerialBase | None = None
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()

    # -- connection -------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True while the port is open (it may still turn out to be gone)."""
        return self._serial is not None

    def open(self) -> None:
        """Open the port; raise LinkDisconnected naming the port if that fails."""
        if self._serial is not None:
            return
        kwargs = {"baudrate": self.baudrate, "timeout": _POLL_S, "write_timeout": self.timeout}
        if "://" not in self.url:
            kwargs["exclusive"] = True  # two drivers on one port would corrupt both
        try:
            self._serial = serial.serial_for_url(self.url, **kwargs)
        except (*_PORT_ERRORS, ValueError) as exc:
            raise LinkDisconnected(
                f"cannot open port {self.url} ({self.name}): {exc}", port=self.url
            ) from exc
        self.needs_resync = False
        self._discard_input()

    def close(self) -> None:
        """Close the port (idempotent)."""
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except _PORT_ERRORS:
                pass

    # -- exchanges --------------------------------------------------------------

    @contextmanager
    def transaction(self, timeout: float | None = None) -> Iterator[SerialLink]:
        """Hold the link for one request/reply exchange (bounded wait for the lock)."""
        wait = timeout if timeout is not None else 4 * self.timeout + 1.0
        if not self._lock.acquire(timeout=wait):
            raise LinkTimeout(
                f"port {self.url} ({self.name}) busy: lock not free within {wait:.2f} s",
                port=self.url,
            )
        try:
            yield self
        finally:
            self._lock.release()

    def write(self, data: bytes, command: str) -> None:
        """Write `data`; normally inside a transaction, outside it only for urgent stops."""
        port = self._require_open(command)
        with self._write_lock:
            try:
                port.write(data)
            except serial.SerialTimeoutException as exc:
                raise LinkTimeout(
                    f"write of {command!r} to {self.url} ({self.name}) timed out", port=self.url
                ) from exc
            except _PORT_ERRORS as exc:
                self._lost(command, exc)

    def discard_input(self, command: str = "") -> None:
        """Drop whatever has arrived and not been read (stale replies) before `command`."""
        self._require_open(command)
        self._discard_input(command)

    def read_reply(
        self,
        complete: Callable[[bytes], bool],
        command: str,
        timeout: float | None = None,
    ) -> bytes:
        """Read until `complete(buffer)` is true; raise LinkTimeout/LinkTruncated if not."""
        port = self._require_open(command)
        limit = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        buf = bytearray()
        while True:
            try:
                waiting = port.in_waiting
                chunk = port.read(max(1, waiting))
            except _PORT_ERRORS as exc:
                self._lost(command, exc)
            if chunk:
                buf.extend(chunk)
                if complete(bytes(buf)):
                    return bytes(buf)
            elif time.monotonic() >= deadline:
                break
        self.needs_resync = True
        if buf:
            raise LinkTruncated(
                f"truncated reply from {self.url} ({self.name}) to {command!r}: got "
                f"{bytes(buf)!r} and then nothing for {limit:.2f} s",
                port=self.url,
                command=command,
            )
        raise LinkTimeout(
            f"no reply from {self.url} ({self.name}) to {command!r} within {limit:.2f} s",
            port=self.url,
            command=command,
        )

    def garbled(self, command: str, reply: bytes | str, why: str) -> LinkGarbled:
        """Build (and mark the link for) a garbled-reply error; the caller raises it."""
        self.needs_resync = True
        return LinkGarbled(
            f"garbled reply from {self.url} ({self.name}) to {command!r}: {reply!r} ({why})",
            port=self.url,
            command=command,
        )

    # -- internals --------------------------------------------------------------

    def _require_open(self, command: str) -> serial.SerialBase:
        port = self._serial
        if port is None:
            raise LinkDisconnected(
                f"port {self.url} ({self.name}) is not open (sending {command!r})",
                port=self.url,
                command=command,
            )
        return port

    def _discard_input(self, command: str = "") -> None:
        port = self._serial
        if port is None:
            return
        try:
            port.reset_input_buffer()
        except _PORT_ERRORS as exc:
            self._lost(command, exc)

    def _lost(self, command: str, exc: BaseException) -> NoReturn:
        self.close()
        at = f" (at {command!r})" if command else ""
        raise LinkDisconnected(
            f"port {self.url} ({self.name}) disconnected{at}: {exc}",
            port=self.url,
            command=command,
        ) from exc
