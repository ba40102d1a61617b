"""Arrays a detector reuses from frame to frame: :class:`Workspace`.

A 512 x 512 frame's network input is 2 MB; allocating it (and the background) anew for
every frame costs page faults and memory traffic on a busy core. A detector keeps them
here, by name, and writes each frame into them. One call at a time uses them: a
concurrent call (another thread on the same detector) gets None from :meth:`borrow` and
allocates its own, so sharing a detector stays correct.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


class Workspace:
    """Named arrays reused between calls, lent to one call at a time."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    @contextmanager
    def borrow(self) -> Iterator[Workspace | None]:
        """The workspace for the ``with`` block, or None while another call holds it."""
        if not self._lock.acquire(blocking=False):
            yield None
            return
        try:
            yield self
        finally:
            self._lock.release()

    def get(self, name: str, shape: tuple[int, ...], dtype: type = np.float32) -> np.ndarray:
        """The array ``name`` of ``shape`` and ``dtype`` (uninitialised; kept for next time).

        A new one replaces it when the shape or dtype changed (another frame size).
        """
        arr = self._arrays.get(name)
        if arr is None or arr.shape != tuple(shape) or arr.dtype != np.dtype(dtype):
            arr = np.empty(shape, dtype=dtype)
            self._arrays[name] = arr
        return arr
