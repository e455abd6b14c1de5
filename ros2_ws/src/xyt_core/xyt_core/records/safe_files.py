"""Opening files below a folder without following a link: the one way into the data roots.

Every file read from or written into a data root (`data_roots.DataRoots`, the
calibration store, bag folders) is reached through a descriptor walk: the root is
opened as a folder, then each folder below it with ``openat(..., O_NOFOLLOW |
O_DIRECTORY)`` and the file itself with ``O_NOFOLLOW``, so a component swapped for a
symbolic link at any moment is refused (``ELOOP`` / ``ENOTDIR``) instead of followed;
there is no check of a name followed by an open of the same name. Hidden names are
walked like any other. No ROS import.

`write_files` is the one all-or-nothing write of several files: every new content is
first written to a temporary file beside its target (``O_EXCL | O_NOFOLLOW``, fsync),
and only when all of them are on disk are they renamed over their targets; any failure
(a full disk, ``RLIMIT_FSIZE``, a refused folder) removes the temporary files and puts
back what was renamed already, so the folders are left as they were.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DIR_FLAGS",
    "FileWrite",
    "open_beneath",
    "open_dir_beneath",
    "write_files",
]

#: flags of every folder opened on a walk: never a link, never a non-folder
DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE_MODE = 0o644
_DIR_MODE = 0o755


def _parts(top: Path, path: Path) -> tuple[str, ...]:
    """The components of `path` below `top` (both absolute); ValueError if not below."""
    parts = path.relative_to(top).parts
    if any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"{path} has '.' or '..' components")
    return parts


def open_dir_beneath(top: Path, folder: Path, *, create: bool = False) -> int:
    """A descriptor of `folder` (at or below `top`), reached without following a link.

    create: make missing folders on the way (mode 0o755, not narrowed by the umask).
    Raises OSError: ELOOP / ENOTDIR where a component is a link or not a folder.
    """
    fd = os.open(top, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for part in _parts(top, folder):
            try:
                nxt = os.open(part, DIR_FLAGS, dir_fd=fd)
            except FileNotFoundError:
                if not create:
                    raise
                if not os.fstat(fd).st_mode & stat.S_IWUSR:  # checked also for root
                    raise WriteRefused(errno.EROFS, "folder is read-only", part) from None
                try:
                    os.mkdir(part, _DIR_MODE, dir_fd=fd)
                except FileExistsError:
                    pass
                nxt = os.open(part, DIR_FLAGS, dir_fd=fd)
                os.chmod(nxt, _DIR_MODE)
            os.close(fd)
            fd = nxt
    except BaseException:
        os.close(fd)
        raise
    return fd


def open_beneath(top: Path, path: Path, flags: int = os.O_RDONLY, mode: int = _FILE_MODE) -> int:
    """A descriptor of the file `path` below `top`, no component (the file too) followed.

    `flags` are or-ed with O_NOFOLLOW, O_CLOEXEC, O_NOCTTY and, for reads, O_NONBLOCK
    (a FIFO must not block the open). The caller checks the descriptor (`fstat`).
    """
    if path == top:
        raise IsADirectoryError(errno.EISDIR, "a data root is not a file", str(path))
    dfd = open_dir_beneath(top, path.parent)
    try:
        extra = os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NOCTTY
        if flags & os.O_ACCMODE == os.O_RDONLY:
            extra |= os.O_NONBLOCK
        return os.open(path.name, flags | extra, mode, dir_fd=dfd)
    finally:
        os.close(dfd)


@dataclass(frozen=True)
class FileWrite:
    """One file of `write_files`: `data` into `name` in the folder `folder` (below `top`).

    overwrite: replace an existing regular file; False: the name must be new.
    """

    folder: Path
    name: str
    data: bytes
    overwrite: bool = True


class WriteRefused(OSError):
    """`write_files` refused a target (not a regular file, read-only, exists)."""

    def __init__(self, code: int, reason: str, target: str) -> None:
        super().__init__(code, reason, target)


@contextmanager
def _folders(top: Path, folders: Sequence[Path], create: bool) -> Iterator[dict[Path, int]]:
    fds: dict[Path, int] = {}
    try:
        for folder in folders:
            if folder not in fds:
                fds[folder] = open_dir_beneath(top, folder, create=create)
        yield fds
    finally:
        for fd in fds.values():
            os.close(fd)


def _check_target(dfd: int, item: FileWrite) -> bool:
    """Refuse a read-only folder or target, a non-regular one, or an existing new name.

    The mode bits are checked, not the kernel's answer: a node running as root would
    otherwise write a folder its owner made read-only. True: the target exists.
    """
    fst = os.fstat(dfd)
    if not fst.st_mode & stat.S_IWUSR:
        raise WriteRefused(errno.EROFS, f"folder is read-only (mode {fst.st_mode & 0o777:o})", "")
    try:
        tst = os.stat(item.name, dir_fd=dfd, follow_symlinks=False)
    except FileNotFoundError:
        return False
    if not stat.S_ISREG(tst.st_mode):
        raise WriteRefused(errno.EEXIST, "exists and is not a regular file: not replaced", "")
    if not item.overwrite:
        raise WriteRefused(errno.EEXIST, "exists already: not overwritten", "")
    if not tst.st_mode & stat.S_IWUSR:
        raise WriteRefused(errno.EROFS, f"file is read-only (mode {tst.st_mode & 0o777:o})", "")
    return True


def _write_temp(dfd: int, item: FileWrite, k: int) -> str:
    base = f".{item.name[:80]}.{os.getpid()}.{k}"
    for n in range(100):
        tmp = f"{base}.{n}.tmp"
        try:
            fd = os.open(
                tmp,
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                _FILE_MODE,
                dir_fd=dfd,
            )
        except FileExistsError:
            continue
        try:
            try:
                view = memoryview(item.data)
                while view:
                    view = view[os.write(fd, view) :]
                os.fchmod(fd, _FILE_MODE)
                os.fsync(fd)
            finally:
                os.close(fd)
        except BaseException:
            _unlink(dfd, tmp)
            raise
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", item.name)


#: errors of a filesystem without hard links (some network and FAT filesystems)
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK}


def _link(dfd: int, src: str, dst: str) -> str | None:
    """Hard-link src to dst in one folder (a link itself is never followed): dst, or None
    where the filesystem has no hard links (the write goes on without that backup)."""
    try:
        os.link(src, dst, src_dir_fd=dfd, dst_dir_fd=dfd, follow_symlinks=False)
    except OSError as exc:
        if exc.errno in _NO_LINKS:
            return None
        raise
    return dst


def _unlink(dfd: int, name: str) -> None:
    try:
        os.unlink(name, dir_fd=dfd)
    except OSError:
        pass


def write_files(top: Path, items: Sequence[FileWrite], *, create: bool = False) -> None:
    """Write every item or none (see the module docstring); folders walked from `top`.

    create: make missing folders (0o755) below `top`. Raises OSError (WriteRefused for
    a refused target, whose `filename` is the target's name) and leaves the files as
    they were.
    """
    with _folders(top, [i.folder for i in items], create) as fds:
        exists = []
        for item in items:
            try:
                exists.append(_check_target(fds[item.folder], item))
            except WriteRefused as exc:
                raise WriteRefused(exc.errno, exc.strerror, item.name) from None
        temps: list[str] = []
        done: list[tuple[FileWrite, bool, str | None]] = []  # renamed: (item, existed, backup)
        try:
            for k, item in enumerate(items):
                temps.append(_write_temp(fds[item.folder], item, k))
            for k, item in enumerate(items):
                dfd = fds[item.folder]
                backup = None
                if exists[k]:
                    backup = _link(dfd, item.name, f"{temps[k]}.old")
                    os.replace(temps[k], item.name, src_dir_fd=dfd, dst_dir_fd=dfd)
                elif _link(dfd, temps[k], item.name) is not None:
                    os.unlink(temps[k], dir_fd=dfd)
                else:  # no hard links on this filesystem: the name was checked new above
                    os.rename(temps[k], item.name, src_dir_fd=dfd, dst_dir_fd=dfd)
                done.append((item, exists[k], backup))
        except BaseException:
            for item, existed, backup in reversed(done):
                dfd = fds[item.folder]
                if not existed:
                    _unlink(dfd, item.name)
                elif backup is not None:
                    try:
                        os.replace(backup, item.name, src_dir_fd=dfd, dst_dir_fd=dfd)
                    except OSError:
                        pass
            for item, tmp in zip(items, temps, strict=False):
                _unlink(fds[item.folder], tmp)
                _unlink(fds[item.folder], f"{tmp}.old")
            raise
        for item, _existed, backup in done:
            if backup is not None:
                _unlink(fds[item.folder], backup)
        for fd in fds.values():
            try:
                os.fsync(fd)
            except OSError:
                pass  # some filesystems refuse fsync on folders
