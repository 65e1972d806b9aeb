"""What a deployed model is watched by, from the live state stream alone (no passenger list):
the red flags that roll a building back (docs/deployment.md, "Automatic rollback") and the drift
of live traffic away from what the model was trained on. Pure: no I/O, no zenoh, no clock.

Call waits. The controller sees, per floor and direction, the wait of the oldest passenger behind
a lit hall call. When that wait stops growing (the call is answered, or its oldest passenger
boarded and a younger one is now the oldest), the last wait seen is one completed *call wait*:
the hall-call waiting time elevator engineers report. The gate records the same statistic for
the candidate on its evaluation seeds (gate.py, paired-evaluation), so a live p95 is compared
with a p95 measured the same way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..sim.config import PATTERNS, BuildingConfig
from ..sim.state import BuildingState
from ..sim.traffic import Traffic


class CallWaits:
    """Completed call waits from consecutive snapshots of one building (reset per episode)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._last: tuple | None = None  # (step, wait_up, wait_down)

    def update(self, state: BuildingState) -> list[float]:
        """The call waits that completed between the previous snapshot and this one."""
        done: list[float] = []
        last = self._last
        if last is not None and state.step > last[0]:
            for before, now in ((last[1], state.wait_up), (last[2], state.wait_down)):
                for w0, w1 in zip(before, now):
                    if w0 > 0 and w1 <= w0:  # stopped growing: its oldest passenger boarded
                        done.append(float(w0))
        self._last = (state.step, state.wait_up, state.wait_down)
        return done


class RecordingCallWaits:
    """A dispatcher wrapper that feeds every state it decides on to a CallWaits (the gate's
    evaluation: the same statistic as the live monitor, on the same decisions)."""

    def __init__(self, dispatcher, sink: list[float]):
        self.dispatcher, self.sink, self.waits = dispatcher, sink, CallWaits()

    def reset(self, seed: int = 0) -> None:
        self.waits.reset()
        self.dispatcher.reset(seed)

    def decide(self, state):
        self.sink.extend(self.waits.update(state))
        return self.dispatcher.decide(state)

    def stats(self) -> dict:
        return getattr(self.dispatcher, "stats", lambda: {})()


def p95(values) -> float:
    return float(np.percentile(np.asarray(list(values), dtype=float), 95)) if len(values) else 0.0


# -- red flags -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RedFlagSettings:
    """Thresholds of the rollback monitors (docs/deployment.md states why each value)."""
    max_wait_s: float = 120.0  # any oldest wait above this: a flag at once
    window_steps: int = 30  # the rolling window of the intervention and clustering monitors
    intervention_rate: float = 0.5  # share of steps the shield changed the proposal or held fallback
    p95_calls: int = 40  # call waits in the p95 window (the last this many completed)
    p95_factor: float = 1.5  # live p95 above factor x the champion's evidence + slack: a flag
    p95_slack_s: float = 10.0
    cluster_floors: int = 2  # all cars within this many floors of each other ...
    cluster_steps: int = 15  # ... for this many consecutive steps ...
    cluster_call_wait_s: float = 20.0  # ... while a call outside that band has waited this long
    grace_steps: int = 3  # after a swap the first steps cannot flag intervention rate (warming)


class RedFlags:
    """Rolling monitors of one building under one model; `update` returns the flags raised."""

    def __init__(self, settings: RedFlagSettings | None = None, reference_p95: dict | None = None):
        self.s = settings or RedFlagSettings()
        self.reference_p95 = reference_p95 or {}  # pattern -> call-wait p95 the champion's evidence predicts
        self.reset()

    def reset(self) -> None:
        s = self.s
        self.steps = 0
        self.repairs: deque[bool] = deque(maxlen=s.window_steps)
        self.calls: deque[float] = deque(maxlen=s.p95_calls)
        self.waits = CallWaits()
        self.clustered = 0
        self.last: dict = {}

    def new_episode(self) -> None:
        self.waits.reset()

    def update(self, state: BuildingState, repaired: bool, pattern: str) -> list[tuple[str, str, dict]]:
        """Feed one decided step: `repaired` when the shield changed the proposal or held the
        building in fallback. Returns [(monitor, reason, figures)] for every flag raised now."""
        s = self.s
        self.steps += 1
        flags = []
        oldest = max(max(state.wait_up, default=0.0), max(state.wait_down, default=0.0))
        if oldest > s.max_wait_s:
            flags.append(("max_wait", f"a call has waited {oldest:.0f} s (over {s.max_wait_s:.0f} s)",
                          {"oldest_wait_s": oldest}))
        if self.steps > s.grace_steps:
            self.repairs.append(bool(repaired))
        rate = sum(self.repairs) / len(self.repairs) if self.repairs else 0.0
        if len(self.repairs) == s.window_steps and rate > s.intervention_rate:
            flags.append(("intervention_rate", f"the shield changed or replaced {rate:.0%} of the last "
                          f"{s.window_steps} decisions (over {s.intervention_rate:.0%})",
                          {"intervention_rate": rate}))
        self.calls.extend(self.waits.update(state))
        live = p95(self.calls)
        ref = self.reference_p95.get(pattern)
        limit = None if ref is None else s.p95_factor * ref + s.p95_slack_s
        if limit is not None and len(self.calls) == s.p95_calls and live > limit:
            flags.append(("wait_p95", f"call-wait p95 {live:.0f} s over the last {s.p95_calls} calls, "
                          f"the champion's evidence predicts {ref:.0f} s at {pattern} (limit {limit:.0f} s)",
                          {"p95_s": live, "reference_s": ref, "limit_s": limit, "pattern": pattern}))
        spread, stranded = _cluster(state, s.cluster_floors, s.cluster_call_wait_s)
        self.clustered = self.clustered + 1 if stranded else 0
        if self.clustered >= s.cluster_steps:
            flags.append(("clustering", f"all cars within {spread:.1f} floors for {self.clustered} steps "
                          f"while calls elsewhere waited over {s.cluster_call_wait_s:.0f} s",
                          {"spread_floors": spread, "steps": self.clustered}))
        self.last = {"steps": self.steps, "oldest_wait_s": round(oldest, 1),
                     "intervention_rate": round(rate, 3), "call_wait_p95_s": round(live, 1),
                     "call_waits": len(self.calls), "p95_limit_s": None if limit is None else round(limit, 1),
                     "pattern": pattern, "clustered_steps": self.clustered}
        return flags


def _cluster(state: BuildingState, floors: int, wait_s: float) -> tuple[float, bool]:
    """(spread of the cars in floors, whether they are bunched while a call outside waits long)."""
    pos = [c.position for c in state.cars]
    lo, hi = min(pos), max(pos)
    if len(pos) < 2 or hi - lo > floors:
        return hi - lo, False
    outside = any(w >= wait_s and not (lo - 1 <= f <= hi + 1)
                  for waits in (state.wait_up, state.wait_down) for f, w in enumerate(waits))
    return hi - lo, outside


# -- drift ----------------------------------------------------------------------------------

DRIFT_SAMPLE_STEPS = 20_000  # steps of each trained pattern sampled for its expected figures


def trained_patterns(train_config: dict | None, building: BuildingConfig) -> list[str]:
    """The traffic a model was trained on, by name, from its recorded training config."""
    traffic = (train_config or {}).get("traffic", "mix") if isinstance(train_config, dict) else "mix"
    if traffic == "mix":
        return list(PATTERNS)
    if traffic == "day":
        return sorted({p.pattern for p in building.traffic.day})
    return [traffic] if traffic in PATTERNS else list(PATTERNS)


def traffic_figures(building: BuildingConfig, pattern: str, steps: int = DRIFT_SAMPLE_STEPS) -> dict:
    """Arrivals a step, the lobby's share of departures and the down share, measured on the
    pattern itself (seed 0, the generator the building uses): what the context estimator sees."""
    t = Traffic(building, pattern, 0)
    n = lobby = down = 0
    for step in range(steps):
        for o, d in t.arrivals(step):
            n += 1
            lobby += o == 0
            down += d < o
    return {"pattern": pattern, "rate": n / steps, "lobby_share": lobby / max(n, 1),
            "down_share": down / max(n, 1)}


def log_figures(log: dict, building: BuildingConfig, name: str) -> dict:
    """The same figures for a replayed arrival log, over the episode it fills."""
    n = lobby = down = 0
    for arrivals in log.values():
        for o, d in arrivals:
            n += 1
            lobby += o == 0
            down += d < o
    return {"pattern": name, "rate": n / building.episode_steps, "lobby_share": lobby / max(n, 1),
            "down_share": down / max(n, 1)}


def training_distribution(train_config: dict | None, building: BuildingConfig) -> list[dict]:
    """What the manifest records as the model's training traffic (registry add). A model trained
    on an arrival log (`liftshield train --arrivals`) is judged against that log's figures; an
    unreadable log records none (drift then never fires for it, and its status says so)."""
    if isinstance(train_config, dict) and train_config.get("arrivals"):
        from ..errors import USER_ERRORS
        from ..sim.traffic import load_arrival_log

        try:
            log = load_arrival_log(train_config["arrivals"], building)
        except (OSError, *USER_ERRORS):
            return []
        return [log_figures(log, building, "arrival log")]
    return [traffic_figures(building, p) for p in trained_patterns(train_config, building)]


@dataclass(frozen=True)
class DriftSettings:
    # The context estimator's figures over a longer window than the policy's 2 minutes: at quiet
    # traffic 2 minutes hold ~9 arrivals, too few to tell quiet from lunch (measured: flicker).
    window_steps: int = 180
    sigmas: float = 3.0  # Poisson/binomial deviations allowed on a full window
    share_slack: float = 0.05  # plus this much on each share
    sustain_steps: int = 60  # out of (back in) distribution this long raises (clears) drift


class Drift:
    """Live traffic against the training distribution: out of distribution when no trained
    pattern explains the context estimator's window (rate, lobby share, down share). Feed it
    `estimator.window()` of a ContextEstimator(config, DriftSettings.window_steps)."""

    def __init__(self, distribution: list[dict], settings: DriftSettings | None = None):
        self.distribution, self.s = distribution, settings or DriftSettings()
        self.out = self.back = 0
        self.drifting = False
        self.live: dict = {}

    def fits(self, steps: int, n: int, lobby_n: int, down_n: int, p: dict) -> bool:
        s = self.s
        lam = p["rate"] * steps
        if abs(n - lam) > s.sigmas * math.sqrt(max(lam, 1.0)) + 2:
            return False
        if n == 0:
            return True
        for got, share in ((lobby_n / n, p["lobby_share"]), (down_n / n, p["down_share"])):
            if abs(got - share) > s.sigmas * math.sqrt(share * (1 - share) / n) + s.share_slack:
                return False
        return True

    def update(self, window: tuple[int, int, int, int]) -> str | None:
        """Feed the estimator's window (steps, arrivals, from the lobby, downward); 'raised' or
        'cleared' when the drift state changes, else None."""
        steps, n, lobby_n, down_n = window
        if not self.distribution or steps < self.s.window_steps:
            return None
        self.live = {"rate": round(n / steps, 3), "lobby_share": round(lobby_n / max(n, 1), 3),
                     "down_share": round(down_n / max(n, 1), 3), "window_steps": steps}
        ok = any(self.fits(steps, n, lobby_n, down_n, p) for p in self.distribution)
        self.out, self.back = (0, self.back + 1) if ok else (self.out + 1, 0)
        if not self.drifting and self.out >= self.s.sustain_steps:
            self.drifting = True
            return "raised"
        if self.drifting and self.back >= self.s.sustain_steps:
            self.drifting = False
            return "cleared"
        return None
