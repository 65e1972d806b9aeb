"""Traffic context from the snapshot stream alone: what a deployed controller can know.

The true pattern is never read. The estimator watches the kiosks' cumulative registrations
(`registered_up/down` in the snapshot) over a sliding window and classifies the window by its
arrival rate, its share of lobby departures and its share of downward trips. Training, evaluation
and the controller all call this one class, so a policy is trained on exactly what it will see.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .config import PATTERNS, BuildingConfig
from .state import BuildingState

WINDOW_STEPS = 60  # two minutes of arrivals
QUIET, MORNING, EVENING, LUNCH = (PATTERNS.index(p) for p in ("quiet", "morning_rush",
                                                              "evening_rush", "lunch_time"))


class ContextEstimator:
    """Online estimate of the traffic pattern; `update(state)` returns a one-hot over PATTERNS."""

    window_steps = WINDOW_STEPS  # a class default too: copies made field by field keep it

    def __init__(self, config: BuildingConfig, window_steps: int = WINDOW_STEPS):
        self.window_steps = window_steps  # the policy's context uses the default; drift a longer one
        rates = config.traffic
        busy = min(rates.morning_rush, rates.evening_rush, rates.lunch_time)
        self.quiet_rate = (rates.quiet + busy) / 2  # below this, the window reads as quiet
        self.reset()

    def reset(self) -> None:
        self._last: tuple[int, int, int] | None = None  # cumulative (lobby, down, all) registrations
        self._window: deque[tuple[int, int, int]] = deque()  # per step (all, lobby, down)
        self._sums = [0, 0, 0]  # running sums over the window, kept in step with it
        self._last_step = -1

    def clone(self) -> "ContextEstimator":
        """A copy of the window that evolves alone."""
        k = ContextEstimator.__new__(ContextEstimator)
        k.window_steps, k.quiet_rate, k._last = self.window_steps, self.quiet_rate, self._last
        k._window, k._sums, k._last_step = deque(self._window), list(self._sums), self._last_step
        return k

    def update(self, state: BuildingState) -> np.ndarray:
        if state.step <= self._last_step:  # a new episode on the same building object
            self.reset()
        lobby = state.registered_up[0] + state.registered_down[0]
        down = sum(state.registered_down)
        total = sum(state.registered_up) + down
        if self._last is not None:
            new = (total - self._last[2], lobby - self._last[0], down - self._last[1])
            self._window.append(new)
            old = self._window.popleft() if len(self._window) > self.window_steps else (0, 0, 0)
            self._sums = [s + a - b for s, a, b in zip(self._sums, new, old)]
        self._last = (lobby, down, total)
        self._last_step = state.step
        return self.onehot()

    def window(self) -> tuple[int, int, int, int]:
        """(steps in the window, arrivals, of them from the lobby, of them downward): the figures
        the pattern is read from (deploy/monitors.py compares them with the training traffic)."""
        n, lobby_n, down_n = self._sums
        return len(self._window), n, lobby_n, down_n

    def pattern_index(self) -> int:
        if not self._window:
            return QUIET
        n, lobby_n, down_n = self._sums
        rate = n / len(self._window)
        if n == 0 or rate < self.quiet_rate:
            return QUIET
        lobby, down = lobby_n / n, down_n / n
        if lobby > 0.58:
            return MORNING
        if down > 0.65 and lobby < 0.25:
            return EVENING
        return LUNCH

    def pattern(self) -> str:
        return PATTERNS[self.pattern_index()]

    def onehot(self) -> np.ndarray:
        v = np.zeros(len(PATTERNS), dtype=np.float32)
        v[self.pattern_index()] = 1.0
        return v
