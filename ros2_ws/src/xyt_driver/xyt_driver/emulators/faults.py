"""Fault injection for the controller emulators (in-process or over a UNIX socket).

Fault kinds, each armed on one emulated controller (`pi_x`, `pi_y`, `mcs`):

- `no_reply`: the next `count` replies are not sent (the commands still act);
- `garbled`: the next `count` replies have their bytes scrambled (LF kept);
- `truncated`: the next `count` replies are cut to their first half, no LF;
- `delay`: the next `count` replies are sent `seconds` late (the port is busy
  meanwhile, as a real controller would be);
- `error`: the next `count` set commands (or only those named by `command`) are
  refused with controller error `code` and do nothing;
- `stuck`: the axis stops progressing: moves never reach their target, the
  controller keeps reporting "moving / not on target" until stopped;
- `disconnect`: the pseudo-terminal is closed; after `seconds` (or on
  `reconnect`) a new one appears at the same path.

`count = -1` keeps a fault armed until cleared. The control socket speaks one
JSON object per line, answered by one JSON object per line:
`{"op": "inject", "target": "pi_x", "kind": "delay", "seconds": 2.0}`,
`{"op": "clear", "target": "pi_x"}`, `{"op": "reconnect", "target": "pi_x"}`,
`{"op": "status"}`; replies carry `"ok": true` or `"ok": false, "error": …`.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

REPLY_FAULTS = ("no_reply", "garbled", "truncated", "delay")
DEVICE_FAULTS = ("error", "stuck")
PORT_FAULTS = ("disconnect",)
FAULT_KINDS = REPLY_FAULTS + DEVICE_FAULTS + PORT_FAULTS


class ControlError(RuntimeError):
    """The emulator refused a control request."""


@dataclass
class Fault:
    """One armed fault (see the module docstring for the kinds)."""

    kind: str
    count: int = 1
    seconds: float = 0.0
    code: int = 0
    command: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        if self.count == 0 or self.count < -1:
            raise ValueError(f"fault count must be >= 1 or -1 (until cleared), got {self.count}")
        if self.seconds < 0:
            raise ValueError(f"fault seconds must be >= 0, got {self.seconds}")
        if self.kind == "delay" and self.seconds <= 0:
            raise ValueError("a delay fault needs seconds > 0")
        if self.kind == "error" and self.code <= 0:
            raise ValueError("an error fault needs a controller error code > 0")


class FaultState:
    """The faults armed on one emulated controller; safe to use from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reply: list[Fault] = []
        self._errors: list[Fault] = []
        self._stuck = False

    def inject(self, fault: Fault) -> None:
        """Arm `fault` (port-level kinds are handled by the port, not here)."""
        with self._lock:
            if fault.kind in REPLY_FAULTS:
                self._reply.append(replace(fault))
            elif fault.kind == "error":
                self._errors.append(replace(fault))
            elif fault.kind == "stuck":
                self._stuck = True
            else:
                raise ValueError(f"{fault.kind!r} is a port fault, not a controller fault")

    def clear(self, kind: str | None = None) -> None:
        """Disarm every fault, or only those of `kind`."""
        with self._lock:
            if kind in (None, *REPLY_FAULTS):
                self._reply = [f for f in self._reply if kind is not None and f.kind != kind]
            if kind in (None, "error"):
                self._errors = []
            if kind in (None, "stuck"):
                self._stuck = False

    @property
    def stuck(self) -> bool:
        return self._stuck

    def next_reply_fault(self) -> Fault | None:
        """The fault to apply to the reply about to be sent (consumes one count)."""
        with self._lock:
            if not self._reply:
                return None
            fault = self._reply[0]
            if fault.count > 0:
                fault.count -= 1
                if fault.count == 0:
                    self._reply.pop(0)
            return fault

    def take_error(self, mnemonic: str, is_query: bool) -> int | None:
        """The error code to refuse this command with, if an error fault matches it."""
        with self._lock:
            for fault in self._errors:
                wanted = fault.command.upper() if fault.command else None
                if (wanted is None and not is_query) or wanted == mnemonic.upper():
                    if fault.count > 0:
                        fault.count -= 1
                        if fault.count == 0:
                            self._errors.remove(fault)
                    return fault.code
            return None

    def describe(self) -> list[dict]:
        """The armed faults, as dictionaries (for status replies)."""
        with self._lock:
            armed = [asdict(f) for f in self._reply + self._errors]
            if self._stuck:
                armed.append({"kind": "stuck"})
            return armed


def garble(reply: bytes) -> bytes:
    """Scramble a reply's bytes, keeping its final LF (no byte of the result is an LF)."""
    payload = reply[:-1] if reply.endswith(b"\n") else reply
    return bytes((b ^ 0x5A) | 0x80 for b in payload or b"?") + b"\n"


def truncate(reply: bytes) -> bytes:
    """The first half of a reply, without its terminator."""
    payload = reply.rstrip(b"\n")
    return payload[: max(1, len(payload) // 2)]


class ControlServer:
    """Answer JSON-line requests on a UNIX socket with `handler(request) -> dict`."""

    def __init__(self, path: str, handler: Callable[[dict], dict]) -> None:
        self.path = path
        self._handler = handler
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()

    def start(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.bind(self.path)
        sock.listen(4)
        sock.settimeout(0.1)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="emulator-control", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._closing.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(2.0)
                try:
                    line = _read_line(conn)
                    reply = self._answer(line)
                    conn.sendall(json.dumps(reply).encode() + b"\n")
                except (OSError, TimeoutError):
                    continue

    def _answer(self, line: bytes) -> dict:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("a request must be a JSON object")
            return {"ok": True, **self._handler(request)}
        except (ValueError, KeyError, TypeError) as exc:
            return {"ok": False, "error": str(exc)}


def _read_line(conn: socket.socket) -> bytes:
    data = b""
    while not data.endswith(b"\n"):
        chunk = conn.recv(4096)
        if not chunk:
            break
        data += chunk
    return data


def send_control(path: str, request: dict, timeout: float = 5.0) -> dict:
    """Send one request to an emulator's control socket; raise ControlError if refused."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        sock.connect(path)
        sock.sendall(json.dumps(request).encode() + b"\n")
        line = _read_line(sock)
    if not line:
        raise ControlError(f"no answer from the emulator control socket {path}")
    reply = json.loads(line)
    if not reply.get("ok"):
        raise ControlError(reply.get("error", "refused"))
    return reply
