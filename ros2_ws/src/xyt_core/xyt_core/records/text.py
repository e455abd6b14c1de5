"""Message text bounded for a response, a log or an exception (no ROS import).

Error messages that reach a service response, an action result or a log must stay
short and must not echo what a file or a request holds: `bounded` cuts any text to
one printable line of at most a given number of characters, `bounded_path` does so
for a path keeping its end. The one home of text bounding in the workspace.
"""

from __future__ import annotations

import os

__all__ = ["ELLIPSIS", "MESSAGE_LIMIT", "PATH_LIMIT", "bounded", "bounded_path"]

#: Longest error message (characters) the readers of xyt_core produce.
MESSAGE_LIMIT = 200
#: Longest path (characters) a message shows whole: a session folder's file under a home
#: directory, or pytest's per-worker temporary folder, fits (80 cut those); a longer one
#: keeps its end, and its message still fits in MESSAGE_LIMIT.
PATH_LIMIT = 120
#: What marks a cut by default.
ELLIPSIS = "..."


def bounded(text: object, limit: int = MESSAGE_LIMIT, *, mark: str = ELLIPSIS) -> str:
    """`text` as one printable line of at most `limit` characters (cut with `mark`).

    Control characters (newlines, escapes, NUL) become spaces; str() of a non-string.
    """
    if limit < len(mark) + 1:
        raise ValueError(f"limit must be >= {len(mark) + 1}, got {limit}")
    s = text if isinstance(text, str) else str(text)
    if len(s) > 4 * limit:  # do not scan a giant string just to cut it
        s = s[: 4 * limit]
    s = "".join(c if c.isprintable() else " " for c in s)
    if len(s) <= limit:
        return s
    return s[: limit - len(mark)] + mark


def bounded_path(path: str | os.PathLike[str], limit: int = PATH_LIMIT) -> str:
    """A path for a message: one line, at most `limit` characters, keeping its end."""
    text = bounded(os.fspath(path), 4 * limit)
    if len(text) <= limit:
        return text
    return ELLIPSIS + text[len(text) - (limit - len(ELLIPSIS)) :]
