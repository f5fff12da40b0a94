"""The survey's clock: wall time per stage (``survey.json`` ``timings_s``), and the whole run's wall and CPU time."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

STAGES = ("poses", "decode", "tracking", "bundle_adjustment", "dense", "dem", "write")
"""The timed stages, in the order of the method (and of ``timings_s``)."""


def cpu_s() -> float:
    """CPU seconds of this process and of its waited-for children (the forked tracking workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class SurveyClock:
    """Started with the survey; each stage records its wall time once (``stage`` or ``record``)."""

    def __init__(self) -> None:
        self.wall0 = time.perf_counter()
        self.cpu0 = cpu_s()
        self._timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as stage ``name`` (not recorded if it raises)."""
        t0 = time.perf_counter()
        yield
        self.record(name, time.perf_counter() - t0)

    def record(self, name: str, seconds: float) -> None:
        """Stage ``name`` took ``seconds`` of wall time."""
        if name not in STAGES:
            raise ValueError(f"unknown survey stage {name!r} (a bug: the stages are {STAGES})")
        self._timings[name] = seconds

    def timings_s(self) -> dict[str, float]:
        """The stages recorded so far, in ``STAGES`` order, seconds rounded to milliseconds."""
        return {k: round(self._timings[k], 3) for k in STAGES if k in self._timings}

    def wall_s(self) -> float:
        """Wall time since the start."""
        return time.perf_counter() - self.wall0

    def cpu_s(self) -> float:
        """CPU time since the start, this process's and that of the worker processes it forked and waited for."""
        return cpu_s() - self.cpu0
