"""A bounded, thread-safe queue that drops its oldest item when full. No ROS import."""

from __future__ import annotations

import collections
import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class DropOldestQueue(Generic[T]):
    """FIFO of at most ``maxsize`` items; ``put`` on a full queue discards the oldest.

    Counts what went through it: ``received`` (put), ``dropped`` (discarded),
    ``taken`` (returned by ``get``); ``received == taken + dropped + len(queue)``.
    """

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._maxsize = int(maxsize)
        self._items: collections.deque[T] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self.received = 0
        self.dropped = 0
        self.taken = 0

    @property
    def maxsize(self) -> int:
        return self._maxsize

    def resize(self, maxsize: int) -> int:
        """Change the bound; drops the oldest items beyond it; returns how many were dropped."""
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        with self._cond:
            self._maxsize = int(maxsize)
            n = 0
            while len(self._items) > self._maxsize:
                self._items.popleft()
                n += 1
            self.dropped += n
            return n

    def put(self, item: T) -> bool:
        """Append ``item``; returns True when the oldest item was dropped to make room."""
        with self._cond:
            self.received += 1
            dropped = len(self._items) >= self._maxsize
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()
            return dropped

    def get(self, timeout: float) -> T | None:
        """The oldest item, waiting up to ``timeout`` s; None on timeout or after ``close``."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            if self._closed or not self._items:
                return None
            self.taken += 1
            return self._items.popleft()

    def close(self) -> None:
        """Wake every waiting ``get`` (which then returns None) and refuse to hand out more."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def counts(self) -> tuple[int, int, int, int]:
        """(received, taken, dropped, queued), consistent with each other."""
        with self._cond:
            return self.received, self.taken, self.dropped, len(self._items)
