"""One node per resource: an exclusive lock that names its holder (no ROS).

Two calibration_nodes on one store both served every request (one goal ran in both, each
save wrote two history versions); two drivers on one set of serial ports would command the
same stages. `InstanceLock(path, owner).acquire()` takes an exclusive ``fcntl.flock`` on a
lock file and writes "<pid> <owner>" into it; a second taker is refused with
`InstanceLockError` naming the holder's pid and owner. The kernel drops a flock when its
holder's descriptor closes, so a lock left by a killed process (kill -9) is simply taken
over: no stale-pid guessing.

- calibration_node locks its store folder (`STORE_LOCK_NAME` inside it);
- driver_node locks each serial port (`port_lock_path`: a file per port in `lock_dir()`).
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import tempfile
from pathlib import Path

__all__ = [
    "STORE_LOCK_NAME",
    "InstanceLock",
    "InstanceLockError",
    "lock_dir",
    "port_lock_path",
]

#: the lock file calibration_node holds in its store folder
STORE_LOCK_NAME = ".calibration_node.lock"
#: environment variable: the folder of the serial ports' lock files (default: /run/lock)
LOCK_DIR_ENV = "XYT_LOCK_DIR"
_HOLDER_BYTES = 256  # the most of a lock file's text read to name its holder


class InstanceLockError(RuntimeError):
    """The resource is held by a live process; the message names it (pid, owner)."""


def lock_dir() -> Path:
    """Where the serial ports' lock files live: $XYT_LOCK_DIR, /run/lock, or the temp dir."""
    env = os.environ.get(LOCK_DIR_ENV, "")
    if env:
        return Path(env)
    run_lock = Path("/run/lock")
    if run_lock.is_dir() and os.access(run_lock, os.W_OK | os.X_OK):
        return run_lock
    return Path(tempfile.gettempdir())


def port_lock_path(port: str, folder: Path | None = None) -> Path:
    """The lock file of serial port `port` (a device path, pty or URL), one per device: a
    path is resolved first, so two names (a symlink, the device) of one port share it."""
    port = port.strip()
    if "://" not in port:
        port = os.path.realpath(port)
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", port).strip("_") or "port"
    return (folder or lock_dir()) / f"xyt-port-{name[:100]}.lock"


class InstanceLock:
    """An exclusive flock on `path` held by this process for `owner` (see the module)."""

    def __init__(self, path: str | Path, owner: str, what: str = "") -> None:
        self.path, self.owner = Path(path), owner
        self.what = what or str(self.path)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> InstanceLock:
        """Take the lock (InstanceLockError naming the live holder); returns self."""
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            fd = self._folder_fd(exc)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _holder(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise InstanceLockError(
                    f"{self.what} is in use by {holder} (lock {self.path}); stop it first"
                ) from exc
            raise InstanceLockError(f"cannot lock {self.what}: {exc.strerror or exc}") from exc
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {self.owner}\n".encode(), 0)
        except OSError:  # a read-only lock file still locks; only the holder's name is lost
            pass
        self._fd = fd
        return self

    def _folder_fd(self, exc: OSError) -> int:
        """The lock file's folder opened instead, when the file cannot be made there (a
        read-only store): it locks as well, only the holder's name is not recorded."""
        if exc.errno in (errno.EACCES, errno.EROFS, errno.EPERM):
            try:
                return os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
            except OSError:
                pass
        raise InstanceLockError(
            f"cannot lock {self.what}: {self.path}: {exc.strerror or exc}"
        ) from exc

    def release(self) -> None:
        """Drop the lock (the file stays, unchanged: removing it would race a new taker, and
        its text names a holder only while it is locked)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> InstanceLock:
        return self.acquire()

    def __exit__(self, *_exc: object) -> None:
        self.release()


def _holder(fd: int) -> str:
    """'pid 123 (calibration_node)' from a lock file's text, or 'another process'."""
    try:
        text = os.pread(fd, _HOLDER_BYTES, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    pid, _, owner = text.partition(" ")
    if not pid.isdigit():
        return "another process"
    owner = re.sub(r"[^\w./:-]+", "_", owner)[:80]
    return f"pid {pid} ({owner})" if owner else f"pid {pid}"
