"""Files stay in their place: paths of requests resolved against configured data roots.

A node that takes file paths from the graph (Load/Save calibration, Identify,
recording and replay) resolves every requested path with `DataRoots.resolve`:

- a relative path is taken relative to a named root (the default root unless
  the caller names another); ``~`` is expanded, ``..`` and symbolic links are
  resolved, and the result must lie inside one of the configured roots (or the
  ones the caller allows), else `DataPathError`;
- every file is opened through `safe_files` (a descriptor walk from the root, each
  folder and the file opened with ``O_NOFOLLOW``; hidden names alike), so a path
  checked by `resolve` and then swapped for a symbolic link is refused, never
  followed: there is no check-then-open by name;
- reads (`read_bytes`, `read_text`) open only regular files: opened
  ``O_NONBLOCK`` and checked with ``fstat`` before any byte is read, so a FIFO,
  device or directory is refused at once and never blocks; every read is bounded
  by a size limit the error names;
- writes (`write_bytes`, `write_text`, `write_many`) are all or nothing
  (`safe_files.write_files`: temporary files in the targets' folders, fsync, then
  renamed) with the permissions a shared lab machine expects (files 0o644, folders
  0o755); missing parent folders are created only on request and only inside the
  root; a folder or file without its owner's write bit is refused even when the
  process runs as root (who could write it anyway);
- error messages name what was wrong and the requested path (cut to a bounded
  length), never the content of a file.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from xyt_core.records.safe_files import (
    FileWrite,
    WriteRefused,
    open_beneath,
    open_dir_beneath,
    write_files,
)
from xyt_core.records.text import bounded

__all__ = [
    "DIR_MODE",
    "FILE_MODE",
    "MAX_MESSAGE_CHARS",
    "MAX_PATH_CHARS",
    "DataPathError",
    "DataRoots",
]

FILE_MODE = 0o644  # rw-r--r--: the lab can read results, only the owner changes them
DIR_MODE = 0o755  # rwxr-xr-x
MAX_MESSAGE_CHARS = 300  # an error message is cut to this length
MAX_PATH_CHARS = 4096  # PATH_MAX on Linux: longer requested paths are refused
_SHOWN_PATH_CHARS = 120  # a requested path is quoted in errors cut to this length


def _bounded(text: object, limit: int = MAX_MESSAGE_CHARS) -> str:
    """`text` cut to at most `limit` characters (``…`` marks the cut)."""
    return bounded(text, limit, mark="…")


def _show(path: object) -> str:
    """A requested path as errors quote it: repr (control bytes escaped), bounded."""
    text = os.fspath(path) if isinstance(path, os.PathLike) else path
    return _bounded(repr(text), _SHOWN_PATH_CHARS)


class DataPathError(ValueError):
    """A requested path or file is refused; the message says why (bounded, no file content).

    `kind` is one of ``"invalid"``, ``"outside"``, ``"missing"``, ``"not_regular"``,
    ``"too_large"``, ``"read_only"``, ``"exists"``, ``"encoding"``, ``"os"``.
    """

    def __init__(self, message: str, kind: str = "invalid") -> None:
        self.kind = kind
        super().__init__(_bounded(message))


_KINDS = {
    stat.S_IFDIR: "a directory",
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFLNK: "a symbolic link",
}


def _kind_of(mode: int) -> str:
    return _KINDS.get(stat.S_IFMT(mode), "not a regular file")


def _os_error(what: str, shown: str, exc: OSError) -> DataPathError:
    reason = exc.strerror or type(exc).__name__
    if exc.errno in (errno.ENOENT, errno.ENOTDIR):
        return DataPathError(f"{what} {shown}: no such file", "missing")
    if exc.errno == errno.ELOOP:
        return DataPathError(f"{what} {shown}: is a symbolic link (refused)", "outside")
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return DataPathError(f"{what} {shown}: permission denied ({reason})", "read_only")
    return DataPathError(f"{what} {shown}: {reason}", "os")


class DataRoots:
    """Named data folders (e.g. ``store``, ``runs``, ``sessions``) that requests may use.

    roots: name -> folder; each is resolved once here (symbolic links
    followed), so a root may itself be a link. default: the root a relative
    path is taken in. create: make missing roots (mode 0o755) instead of
    refusing them. The filesystem root ``/`` is refused as a data root.
    """

    def __init__(
        self, roots: Mapping[str, Path | str], default: str | None = None, *, create: bool = False
    ) -> None:
        if not roots:
            raise DataPathError("no data roots configured", "invalid")
        resolved: dict[str, Path] = {}
        for name, folder in roots.items():
            if not isinstance(name, str) or not name:
                raise DataPathError(f"data root name {name!r} must be a non-empty string")
            path = Path(os.path.expanduser(os.fspath(folder)))
            if create and not path.exists():
                existing = next(p for p in path.parents if p.exists())
                if not os.stat(existing).st_mode & stat.S_IWUSR:  # also for root
                    raise DataPathError(
                        f"data root {name!r} = {_show(folder)} cannot be made: "
                        f"{_show(existing)} is read-only",
                        "read_only",
                    )
                try:
                    path.mkdir(mode=DIR_MODE, parents=True)
                except OSError as exc:
                    raise _os_error(f"data root {name!r}", _show(folder), exc) from None
            real = Path(os.path.realpath(path))
            if not real.is_dir():
                raise DataPathError(
                    f"data root {name!r} = {_show(folder)} is not an existing folder", "missing"
                )
            if real == Path(real.anchor):
                raise DataPathError(f"data root {name!r} is the filesystem root: refused")
            resolved[name] = real
        self.roots: dict[str, Path] = resolved
        self.default = default if default is not None else next(iter(resolved))
        if self.default not in resolved:
            raise DataPathError(
                f"default root {self.default!r} is not one of the roots {sorted(resolved)}"
            )

    def __repr__(self) -> str:
        folders = {k: str(v) for k, v in self.roots.items()}
        return f"DataRoots({folders}, default={self.default!r})"

    # -- resolution --------------------------------------------------------------------

    def root_of(self, path: Path | str) -> str | None:
        """The name of the root a resolved path lies in (the innermost), None if none."""
        real = Path(os.path.realpath(os.fspath(path)))
        inside = [(len(r.parts), n) for n, r in self.roots.items() if real.is_relative_to(r)]
        return max(inside)[1] if inside else None

    def resolve(
        self,
        requested: Path | str,
        *,
        root: str | None = None,
        within: Iterable[str] | None = None,
    ) -> Path:
        """The real path of a requested file, refused unless it lies inside a data root.

        requested: absolute, ``~``-prefixed, or relative to the root named `root`
        (default: the default root). within: names of the roots the result may
        lie in (default: all). ``..`` and symbolic links are resolved before the
        check; a path naming a root itself (not a file in it) is refused.
        """
        if isinstance(requested, os.PathLike):
            requested = os.fspath(requested)
        if not isinstance(requested, str):
            raise DataPathError(
                f"a path must be a string, got {type(requested).__name__}", "invalid"
            )
        shown = _show(requested)
        if not requested.strip():
            raise DataPathError("the path is empty", "invalid")
        if "\x00" in requested:
            raise DataPathError(f"path {shown} contains a NUL byte", "invalid")
        if len(requested) > MAX_PATH_CHARS:
            raise DataPathError(
                f"path of {len(requested)} characters is longer than {MAX_PATH_CHARS}", "invalid"
            )
        base_name = root if root is not None else self.default
        if base_name not in self.roots:
            raise DataPathError(f"no data root {base_name!r}; roots: {sorted(self.roots)}")
        allowed = list(self.roots) if within is None else list(within)
        unknown = [n for n in allowed if n not in self.roots]
        if unknown:
            raise DataPathError(f"no data root(s) {unknown}; roots: {sorted(self.roots)}")
        path = os.path.expanduser(requested)
        if not os.path.isabs(path):
            path = os.path.join(self.roots[base_name], path)
        try:
            real = Path(os.path.realpath(path))
        except (OSError, ValueError) as exc:
            raise DataPathError(f"path {shown} cannot be resolved ({exc})", "invalid") from None
        for name in allowed:
            top = self.roots[name]
            if real.is_relative_to(top):
                if real == top:
                    raise DataPathError(
                        f"path {shown} is the data root {name!r} itself, not a file in it",
                        "not_regular",
                    )
                return real
        places = ", ".join(f"{n}={self.roots[n]}" for n in allowed)
        raise DataPathError(
            f"path {shown} is outside the data roots ({places}) after resolving '..', '~' "
            f"and symbolic links: refused",
            "outside",
        )

    def _top_of(self, real: Path) -> Path:
        """The innermost root holding the resolved path `real` (lexically: no link followed)."""
        inside = [r for r in self.roots.values() if real.is_relative_to(r)]
        return max(inside, key=lambda r: len(r.parts))

    # -- reading -----------------------------------------------------------------------

    def read_bytes(
        self,
        requested: Path | str,
        *,
        max_bytes: int,
        root: str | None = None,
        within: Iterable[str] | None = None,
    ) -> bytes:
        """The bytes of a regular file inside the roots, at most `max_bytes` of them.

        Opened non-blocking and checked with ``fstat`` before reading: a FIFO,
        device, socket or directory is refused at once; a larger file is
        refused with the limit named (also when it grows while being read).
        """
        if not isinstance(max_bytes, int) or max_bytes < 0:
            raise DataPathError(f"max_bytes must be an integer >= 0, got {max_bytes!r}")
        real = self.resolve(requested, root=root, within=within)
        shown = _show(requested)
        try:
            fd = open_beneath(self._top_of(real), real, os.O_RDONLY)
        except OSError as exc:
            raise _os_error("file", shown, exc) from None
        try:
            return read_regular_fd(fd, max_bytes)
        except FileRefused as exc:
            if exc.mode is not None:
                raise DataPathError(
                    f"file {shown} is {_kind_of(exc.mode)}, not a regular file: refused",
                    "not_regular",
                ) from None
            if exc.size is not None:
                raise DataPathError(
                    f"file {shown} has {exc.size} bytes, more than the limit of {max_bytes} bytes",
                    "too_large",
                ) from None
            raise DataPathError(
                f"file {shown} grew beyond the limit of {max_bytes} bytes while read",
                "too_large",
            ) from None
        except OSError as exc:
            raise _os_error("file", shown, exc) from None
        finally:
            os.close(fd)

    def read_text(
        self,
        requested: Path | str,
        *,
        max_bytes: int,
        root: str | None = None,
        within: Iterable[str] | None = None,
        encoding: str = "utf-8",
    ) -> str:
        """`read_bytes` decoded; text that is not `encoding` is refused (no byte quoted)."""
        data = self.read_bytes(requested, max_bytes=max_bytes, root=root, within=within)
        try:
            return data.decode(encoding)
        except UnicodeDecodeError as exc:
            raise DataPathError(
                f"file {_show(requested)} is not {encoding.upper()} text (undecodable byte at "
                f"offset {exc.start})",
                "encoding",
            ) from None

    # -- writing -----------------------------------------------------------------------

    def make_dirs(
        self, requested: Path | str, *, root: str | None = None, within: Iterable[str] | None = None
    ) -> Path:
        """Create a folder (and its missing parents) inside a root, each mode 0o755."""
        real = self.resolve(requested, root=root, within=within)
        try:
            os.close(open_dir_beneath(self._top_of(real), real, create=True))
        except NotADirectoryError:
            raise DataPathError(
                f"path {_show(requested)} exists and is not a folder", "not_regular"
            ) from None
        except OSError as exc:
            raise _os_error("folder", _show(requested), exc) from None
        return real

    def write_bytes(
        self,
        requested: Path | str,
        data: bytes,
        *,
        root: str | None = None,
        within: Iterable[str] | None = None,
        parents: bool = False,
        overwrite: bool = True,
        max_bytes: int | None = None,
    ) -> Path:
        """Write a file inside the roots atomically (temp file + rename), mode 0o644.

        parents: create missing folders between the root and the file (0o755),
        else a missing folder is refused. overwrite: replace an existing
        regular file (never a FIFO, device, folder or link); with False an
        existing file is refused (atomically: the temp file is hard-linked).
        A folder or file without its owner's write bit is refused as read-only,
        also for root. max_bytes: refuse larger data before touching the disk.
        Returns the real path written. A failure leaves no partial file.
        """
        return self.write_many(
            [(requested, data)],
            root=root,
            within=within,
            parents=parents,
            overwrite=overwrite,
            max_bytes=max_bytes,
        )[0]

    def write_many(
        self,
        files: Iterable[tuple[Path | str, bytes]],
        *,
        root: str | None = None,
        within: Iterable[str] | None = None,
        parents: bool = False,
        overwrite: bool | Iterable[bool] = True,
        max_bytes: int | None = None,
    ) -> list[Path]:
        """`write_bytes` of several files, all or none (`safe_files.write_files`).

        overwrite: one flag for all, or one per file. Returns the real paths written.
        """
        files = list(files)
        flags = [overwrite] * len(files) if isinstance(overwrite, bool) else list(overwrite)
        if len(flags) != len(files):
            raise DataPathError(f"{len(flags)} overwrite flags for {len(files)} files")
        items: list[FileWrite] = []
        reals: list[Path] = []
        tops = set()
        for (requested, data), again in zip(files, flags, strict=True):
            if not isinstance(data, bytes | bytearray | memoryview):
                raise DataPathError(f"data must be bytes, got {type(data).__name__}")
            if max_bytes is not None and len(data) > max_bytes:
                raise DataPathError(
                    f"{len(data)} bytes to write, more than the limit of {max_bytes} bytes",
                    "too_large",
                )
            real = self.resolve(requested, root=root, within=within)
            reals.append(real)
            tops.add(self._top_of(real))
            items.append(FileWrite(real.parent, real.name, bytes(data), again))
        if len(tops) != 1:
            raise DataPathError("the files of one write must lie in one data root")
        shown = ", ".join(_show(r) for r, _ in files)
        try:
            write_files(tops.pop(), items, create=parents)
        except WriteRefused as exc:
            which = _show(exc.filename)
            kind = {errno.EROFS: "read_only", errno.EEXIST: "exists"}.get(exc.errno, "os")
            if "not a regular file" in (exc.strerror or ""):
                kind = "not_regular"
            raise DataPathError(f"{which}: {exc.strerror}: refused", kind) from None
        except FileNotFoundError:
            raise DataPathError(
                f"folder of {shown} does not exist (not created without parents=True)",
                "missing",
            ) from None
        except NotADirectoryError:
            raise DataPathError(
                f"the parent of {shown} is not a folder or is a symbolic link: refused",
                "not_regular",
            ) from None
        except OSError as exc:
            raise _os_error("file", shown, exc) from None
        return reals

    def write_text(
        self,
        requested: Path | str,
        text: str,
        *,
        root: str | None = None,
        within: Iterable[str] | None = None,
        parents: bool = False,
        overwrite: bool = True,
        max_bytes: int | None = None,
        encoding: str = "utf-8",
    ) -> Path:
        """`write_bytes` of `text` encoded."""
        if not isinstance(text, str):
            raise DataPathError(f"text must be a string, got {type(text).__name__}")
        return self.write_bytes(
            requested,
            text.encode(encoding),
            root=root,
            within=within,
            parents=parents,
            overwrite=overwrite,
            max_bytes=max_bytes,
        )


class FileRefused(Exception):  # noqa: N818 - the read is refused, not an error of ours
    """`read_regular_fd` refused: not a regular file (`mode`), too large (`size`), or grew."""

    def __init__(self, mode: int | None = None, size: int | None = None) -> None:
        super().__init__(mode, size)
        self.mode, self.size = mode, size


def read_regular_fd(fd: int, max_bytes: int) -> bytes:
    """The bytes of the open file `fd` if it is a regular file of at most `max_bytes`.

    The one bounded read of the project (DataRoots, `errors.read_text_file`): open
    the file with O_NONBLOCK so a FIFO cannot block, then this checks it with fstat
    before reading, and refuses a file that grows past the limit while read.
    """
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        raise FileRefused(mode=st.st_mode)
    if st.st_size > max_bytes:
        raise FileRefused(size=st.st_size)
    chunks: list[bytes] = []
    total = 0
    while True:
        chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)
        total += len(chunk)
        if total > max_bytes:
            raise FileRefused()


def atomic_write(path: Path, data: bytes, *, overwrite: bool = True) -> None:
    """Write `data` to `path` so a crash leaves the old file or the new one, never half.

    A temporary file in the same folder (mode FILE_MODE), fsync, then rename
    over `path` (or, with overwrite=False, a hard link that fails with
    FileExistsError if `path` exists), then fsync of the folder. The folder
    must exist; no root check (DataRoots.write_bytes does that first).
    """
    folder = path.parent
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name[:80]}.", suffix=".tmp")
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fchmod(fd, FILE_MODE)
            os.fsync(fd)
        finally:
            os.close(fd)
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # fails if the target appeared meanwhile
            os.unlink(tmp)
        tmp = ""
        _fsync_dir(folder)
    finally:
        if tmp:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (best effort: some filesystems refuse fsync on folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
