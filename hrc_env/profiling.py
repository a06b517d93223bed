"""A near-free per-stage clock for the env's hot path (used by ``chico-hrc bench env``).

``clock.lap("stage")`` adds the time since the previous lap to that stage; a disabled clock's
``lap`` is a no-op, so the env can call it unconditionally.
"""

from __future__ import annotations

from collections import defaultdict
from time import perf_counter


class StageClock:
    """Accumulates wall time per named stage between consecutive :meth:`lap` calls."""

    def __init__(self, enabled: bool = False) -> None:
        self.enabled = enabled
        self.totals: dict[str, float] = defaultdict(float)
        self._last = perf_counter()

    def start(self) -> None:
        if self.enabled:
            self._last = perf_counter()

    def lap(self, stage: str) -> None:
        if self.enabled:
            now = perf_counter()
            self.totals[stage] += now - self._last
            self._last = now

    def reset(self) -> None:
        self.totals.clear()
        self._last = perf_counter()

    def per_step_us(self, steps: int) -> dict[str, float]:
        """Mean microseconds per step of every stage."""
        return {k: 1e6 * v / max(steps, 1) for k, v in self.totals.items()}
