"""Wall-clock timing of event handlers, kept outside every system's state.

Drake systems keep what they need between events in their Context; how long a handler
took is not something a system needs, so it goes to an :class:`EventProfiler` that the
caller passes in explicitly (``profiler=`` of :class:`~reach_drake.systems.belief_system.
BeliefSystem` and :class:`~reach_drake.systems.planners.QueryPlanner`). A system only
appends to it and never reads it back, so nothing it computes depends on it; one
profiler may be shared by several systems and simulators (the samples of all of them
under each name, in the order they happened).
"""

import time
from contextlib import contextmanager

import numpy as np


class EventProfiler:
    """Named lists of wall-clock durations [s].

    Attributes:
        seconds: name -> durations [s] in the order they were added.
    """

    def __init__(self):
        self.seconds: dict[str, list[float]] = {}

    def add(self, name: str, seconds: float) -> None:
        """Record one duration [s] under ``name``."""
        self.seconds.setdefault(name, []).append(float(seconds))

    @contextmanager
    def time(self, name: str):
        """``with profiler.time(name): ...`` records the block's wall-clock duration."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def samples(self, name: str) -> list[float]:
        """The durations [s] recorded under ``name`` (a copy; empty if none)."""
        return list(self.seconds.get(name, ()))

    def median_ms(self, name: str) -> float | None:
        """Median duration [ms] under ``name``, or None when nothing was recorded."""
        s = self.seconds.get(name)
        return 1e3 * float(np.median(s)) if s else None


def timed(profiler: EventProfiler | None, name: str):
    """``profiler.time(name)``, or a no-op context when ``profiler`` is None."""
    if profiler is None:
        return _NULL
    return profiler.time(name)


class _Null:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


_NULL = _Null()
