"""One least-recently-used cache for the server's in-memory copies (maps' content, cell bytes, answers)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class LRU(Generic[K, V]):
    """A thread-safe mapping that drops its least recently used entries beyond ``max_entries`` entries
    or ``max_bytes`` bytes (``size`` of each value, ``len`` by default; None: no such bound). The entry
    just stored is never dropped, so one value larger than ``max_bytes`` is kept alone."""

    def __init__(self, max_entries: int | None = None, max_bytes: int | None = None,
                 size: Callable[[V], int] = len):  # type: ignore[assignment]
        if max_entries is None and max_bytes is None:
            raise ValueError("an LRU needs a bound: max_entries, max_bytes or both")
        self.max_entries = max_entries
        self.max_bytes = max_bytes
        self._size = size
        self._items: OrderedDict[K, V] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def bytes(self) -> int:
        """The sum of the kept values' sizes (0 without ``max_bytes``)."""
        return self._bytes

    def get(self, key: K) -> V | None:
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
            return hit

    def put(self, key: K, value: V) -> V:
        """Keep ``value`` under ``key`` (replacing what was there) and return it."""
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None and self.max_bytes is not None:
                self._bytes -= self._size(old)
            self._items[key] = value
            if self.max_bytes is not None:
                self._bytes += self._size(value)
            while len(self._items) > 1 and (
                    (self.max_entries is not None and len(self._items) > self.max_entries)
                    or (self.max_bytes is not None and self._bytes > self.max_bytes)):
                _k, dropped = self._items.popitem(last=False)
                if self.max_bytes is not None:
                    self._bytes -= self._size(dropped)
        return value

    def get_or_load(self, key: K, load: Callable[[], V]) -> V:
        """The value of ``key``, made by ``load()`` on a miss (outside the lock: two threads missing the
        same key at once may both load it; the later one is kept) and kept."""
        hit = self.get(key)
        return hit if hit is not None else self.put(key, load())

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0
