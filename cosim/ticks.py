"""Logical time: every duration of a run becomes an integer number of ticks, once.

The tick is the run's resolution (`simulation.tick`, default the macro step), at least
`limits.MIN_TICK`. A duration that must be an exact multiple (a step, a period, a
constant delay) is rounded to the nearest tick and rejected when it is off by more than
1e-9 of a tick; a duration drawn at run time (jitter, a delay table) is rounded *up* to
the next tick, because a message is delivered at the first step at or after its due time.

Tick counts stay below `limits.MAX_TICKS` (< 2**53): a fixed duration beyond it is bad
input; a drawn one beyond it is `NEVER`, a tick no run reaches.
"""

from __future__ import annotations

import math

from . import limits as L
from .errors import BadInput

_REL = 1e-9
NEVER = 2**62          # a delivery tick after the end of any run; still an int64


class Clock:
    """Converts seconds to ticks and back for one run."""

    def __init__(self, tick: float, where: str = "simulation.tick"):
        if not (math.isfinite(tick) and tick >= L.MIN_TICK):
            raise BadInput(f"{where} = {tick!r}: the tick (time resolution) must be a finite "
                           f"number of seconds >= {L.MIN_TICK:g}")
        self.tick = float(tick)

    def exact(self, seconds: float, where: str, allow_zero: bool = True) -> int:
        """Ticks of a duration that must be a whole number of ticks."""
        if not math.isfinite(seconds) or seconds < 0:
            raise BadInput(f"{where} = {seconds!r}: must be a finite duration >= 0 s")
        ratio = seconds / self.tick
        if ratio > L.MAX_TICKS:
            raise BadInput(f"{where} = {seconds!r} s: more than the limit of {L.MAX_TICKS:.0e} "
                           f"ticks of {self.tick!r} s; use a shorter duration or a coarser tick")
        n = round(ratio)
        if abs(n * self.tick - seconds) > _REL * max(self.tick, abs(seconds)) and \
                abs(n - ratio) > _REL:
            raise BadInput(f"{where} = {seconds!r} s is not a whole number of ticks of "
                           f"{self.tick!r} s; use a multiple of simulation.tick or set a finer tick")
        if n == 0 and not allow_zero:
            raise BadInput(f"{where} = {seconds!r}: must be at least one tick ({self.tick!r} s)")
        return int(n)

    def ceil(self, seconds: float) -> int:
        """Ticks of a run-time duration, rounded up (first tick at or after it); NEVER for
        one beyond MAX_TICKS (or inf), so no draw overflows."""
        if not seconds > 0:
            return 0
        ratio = seconds / self.tick
        if not ratio <= L.MAX_TICKS:
            return NEVER
        return int(math.ceil(ratio - _REL))

    def time(self, ticks: int) -> float:
        """Seconds of a tick count; computed from the integer, never accumulated."""
        return ticks * self.tick
