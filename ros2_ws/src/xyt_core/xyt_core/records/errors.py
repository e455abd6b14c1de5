"""Short error text and bounded reading of user-named text files (no ROS import).

Error messages that reach a service response or a log must stay short and must not
echo what a file holds (a request could name any file): ``read_text_file`` reads a
regular file of bounded size as UTF-8 without ever quoting its bytes, and its messages
are cut by ``xyt_core.records.text.bounded``.
"""

from __future__ import annotations

import os
from pathlib import Path

from xyt_core.records.data_roots import FileRefused, read_regular_fd
from xyt_core.records.text import bounded, bounded_path

__all__ = ["ParameterError", "read_text_file"]


def read_text_file(
    path: str | os.PathLike[str],
    *,
    max_bytes: int,
    error: type[Exception],
    what: str = "file",
) -> str:
    """UTF-8 text of the regular file `path` (a UTF-8 BOM is dropped).

    Raises `error` (with a bounded message naming the path, never its content) when
    the file is missing, unreadable, not a regular file (a FIFO, device or directory
    is refused without blocking), larger than `max_bytes`, or not UTF-8.
    """
    where = bounded_path(path)
    try:
        fd = os.open(Path(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError as exc:
        raise error(bounded(f"{where}: no such {what} ({exc.strerror})")) from None
    except OSError as exc:
        raise error(bounded(f"{where}: cannot open the {what}: {exc.strerror}")) from None
    try:
        data = read_regular_fd(fd, max_bytes)
    except FileRefused as exc:
        if exc.mode is not None:
            raise error(bounded(f"{where}: not a regular file; a {what} must be one")) from None
        if exc.size is not None:
            raise error(
                bounded(
                    f"{where}: {exc.size} bytes is larger than the limit of "
                    f"{max_bytes} bytes for a {what}"
                )
            ) from None
        raise error(bounded(f"{where}: larger than the limit of {max_bytes} bytes")) from None
    except OSError as exc:
        raise error(bounded(f"{where}: cannot read the {what}: {exc.strerror}")) from None
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(
            bounded(f"{where}: not UTF-8 text (invalid byte at offset {exc.start})")
        ) from None


class ParameterError(ValueError):
    """A parameter value makes no sense; the message names the parameter.

    The one error type of every node's parameter validation (driver, vision,
    simulated camera), so a launch or a test catches one class.
    """
