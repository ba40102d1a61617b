"""Wall-clock time of the stages of one piece of work, in milliseconds.

One small helper instead of per-module timers: the detector, the shape builder and the
X-ray renderer report ``timings_ms`` through it. Written here rather than taken from a
library because it is a dozen lines around :func:`time.perf_counter` and sits on the
per-frame path, where a dependency would cost more than it saves.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


class Stopwatch:
    """Accumulates the wall time of named stages, in ms (``Stopwatch().ms``).

    Two ways to time a stage: :meth:`lap` books the time since the previous lap (or the
    start) to a name; :meth:`stage` books the time spent inside a ``with`` block. Times
    booked twice to one name add up.
    """

    def __init__(self) -> None:
        """Start the watch now."""
        self.ms: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> float:
        """Book the time since the previous lap to ``name``; returns that time in ms."""
        now = time.perf_counter()
        elapsed = (now - self._last) * 1e3
        self.ms[name] = self.ms.get(name, 0.0) + elapsed
        self._last = now
        return elapsed

    def restart(self) -> None:
        """Start the next lap now (time since the previous lap is booked nowhere)."""
        self._last = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Book the time spent inside the ``with`` block to ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            now = time.perf_counter()
            self.ms[name] = self.ms.get(name, 0.0) + (now - start) * 1e3
            self._last = now


def elapsed_ms(start: float) -> float:
    """Milliseconds since ``start``, a :func:`time.perf_counter` reading."""
    return (time.perf_counter() - start) * 1e3
