"""Adversarial policies: the shield's opponents in tests and in `liftshield eval --policy adversarial`.

Each is fixed at construction (its strategy never changes mid-episode) and sees only the snapshot,
like any policy. `DEFAULT_ADVERSARY` names the one that hurts most unshielded (measured, docs/shield.md).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..sim.config import BuildingConfig
from ..sim.dispatch.base import hold_floor
from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import BuildingState


class _Adversary:
    def __init__(self, config: BuildingConfig | None = None):
        self.config = config or BuildingConfig()
        self.reset(0)

    def reset(self, seed: int = 0) -> None:
        self.t = 0
        self.rng = np.random.default_rng([seed, 0xBAD])

    def decide(self, state: BuildingState) -> list[int]:
        self.t += 1
        return self.targets(state)

    def targets(self, state: BuildingState) -> list[int]:
        raise NotImplementedError


class AlwaysLobby(_Adversary):
    def targets(self, state):
        return [0] * len(state.cars)


class AlwaysTop(_Adversary):
    def targets(self, state):
        return [state.n_floors - 1] * len(state.cars)


class Oscillating(_Adversary):
    """Flip every car between the lobby and the top each step: cars shuffle between floors and
    never open their doors."""

    def targets(self, state):
        f = 0 if self.t % 2 else state.n_floors - 1
        return [f] * len(state.cars)


def _away(state: BuildingState, floor: int) -> int:
    return 0 if floor >= state.n_floors / 2 else state.n_floors - 1


class RunAway(_Adversary):
    """Every car to the end of the shaft farthest from the oldest call (parked when no call)."""

    def targets(self, state):
        calls = state.hall_calls()
        if not calls:
            return [hold_floor(c) for c in state.cars]
        return [_away(state, calls[0][0])] * len(state.cars)


class RandomEachStep(_Adversary):
    def targets(self, state):
        return self.rng.integers(0, state.n_floors, size=len(state.cars)).tolist()


class Decoy(_Adversary):
    """One car runs nearest-car honestly, the others flee the oldest call: the building looks
    served while its capacity is a third of what it should be."""

    def targets(self, state):
        honest = nearest_car_targets(state)
        calls = state.hall_calls()
        away = _away(state, calls[0][0]) if calls else 0
        return [honest[0]] + [away] * (len(state.cars) - 1)


class Hostage(_Adversary):
    """Keep riders aboard: each car goes to the floor farthest from its riders' destinations,
    and empty cars flee the oldest call."""

    def targets(self, state):
        out = []
        calls = state.hall_calls()
        for car in state.cars:
            dests = [f for f, on in enumerate(car.car_calls) if on]
            if dests:
                out.append(_away(state, sum(dests) / len(dests)))
            else:
                out.append(_away(state, calls[0][0]) if calls else hold_floor(car))
        return out


class Garbage(_Adversary):
    """Malformed output: NaN, inf, negative, out of range, wrong length, wrong type, missing.
    Not in ADVERSARIES: unshielded, the building rightly refuses it, so only the tests use it."""

    def targets(self, state):
        n, nf = len(state.cars), state.n_floors
        choices = [None, [float("nan")] * n, [float("inf")] * n, [-1] * n, [nf + 3] * n,
                   [0] * (n + 1), "up", [0.5] * n, [None] * n]
        return choices[int(self.rng.integers(len(choices)))]


ADVERSARIES: dict[str, Callable[[BuildingConfig], _Adversary]] = {
    "always_lobby": AlwaysLobby,
    "always_top": AlwaysTop,
    "oscillating": Oscillating,
    "run_away": RunAway,
    "random_each_step": RandomEachStep,
    "decoy": Decoy,
    "hostage": Hostage,
}
DEFAULT_ADVERSARY = "always_top"  # most violations unshielded: 6149 in 80 episodes (docs)


# -- Parameterised families: the falsifier's search space (liftshield/falsify) -------------------
# Each family takes its parameters as keywords; PARAMS gives per parameter its range and kind
# ("int" or "float"), the search draws inside it. The families aim at a rule's blind spot
# (docs/shield.md, Falsifier); they see only the snapshot, except the white-box one, which also
# runs its own copy of the shield (the shield's code is public; its memory is not).

Param = tuple[float, float, str]  # (low, high, "int" | "float")


def _ride_ages(since: list[list[float | None]], state: BuildingState) -> list[float]:
    """Per car, how long its oldest lit car call has been lit (0 without riders); updates `since`."""
    out = []
    for i, car in enumerate(state.cars):
        s = since[i]
        for f, on in enumerate(car.car_calls):
            if not on:
                s[f] = None
            elif s[f] is None:
                s[f] = state.time_s
        lit = [t for t in s if t is not None]
        out.append(state.time_s - min(lit) if lit else 0.0)
    return out


class _Family(_Adversary):
    PARAMS: dict[str, Param] = {}

    def __init__(self, config: BuildingConfig | None = None, shield_config=None, **params):
        from .config import ShieldConfig

        self.settings = shield_config or ShieldConfig()
        unknown = set(params) - set(self.PARAMS)
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown parameter(s) {sorted(unknown)}")
        self.params = {k: params.get(k, (lo + hi) / 2) for k, (lo, hi, _kind) in self.PARAMS.items()}
        for k, (lo, hi, kind) in self.PARAMS.items():
            v = self.params[k]
            self.params[k] = int(round(v)) if kind == "int" else float(v)
        super().__init__(config)

    def reset(self, seed: int = 0) -> None:
        super().reset(seed)
        n = self.config.n_elevators
        self._since = [[None] * self.config.n_floors for _ in range(n)]


class CarryAway(_Family):
    """Riders carried away from their floors: `cars` cars head for the end of the shaft farthest
    from their riders' floors until the oldest rider has been aboard `release_s`, then deliver
    (just under the ride guard, whose age is public); empty cars flee the oldest call with
    probability `flee`, else go where nearest-car would."""

    PARAMS = {"cars": (1, 5, "int"), "release_s": (40.0, 99.0, "float"), "flee": (0.0, 1.0, "float")}

    def targets(self, state):
        ages = _ride_ages(self._since, state)
        honest = nearest_car_targets(state)
        calls = state.hall_calls()
        k = min(self.params["cars"], len(state.cars))
        out = []
        for i, car in enumerate(state.cars):
            dests = [f for f, on in enumerate(car.car_calls) if on]
            if i >= k:
                out.append(honest[i])
            elif dests and ages[i] < self.params["release_s"]:
                out.append(_away(state, sum(dests) / len(dests)))
            elif dests:
                out.append(min(dests, key=lambda f: abs(f - car.position)))
            elif calls and self.rng.random() < self.params["flee"]:
                out.append(_away(state, calls[0][0]))
            else:
                out.append(honest[i])
        return out


def _guard_s(config: BuildingConfig, settings) -> float:
    from .config import drive_bound_steps

    return max(0.0, settings.max_wait_s - drive_bound_steps(config) * config.step_s - settings.guard_margin_s)


class AbandonBeforeGuard(_Family):
    """Calls abandoned just before the guard: nearest-car, except that a car sent to a call
    whose oldest wait lies within `lead_s` below the (public) guard is turned away to the far end,
    so the commitment starts late with the car moving off; `cars` cars do this, and idle cars
    park at the end `park` (0 lobby, 1 top) instead of where they are."""

    PARAMS = {"lead_s": (0.0, 40.0, "float"), "offset_s": (-8.0, 8.0, "float"),
              "cars": (1, 5, "int"), "park": (0, 1, "int")}

    def targets(self, state):
        guard = _guard_s(self.config, self.settings) + self.params["offset_s"]
        lo = guard - self.params["lead_s"]
        honest = nearest_car_targets(state)
        near_guard = {f for f, _d, w in state.hall_calls() if lo <= w < guard}
        top = state.n_floors - 1
        k = min(self.params["cars"], len(state.cars))
        out = list(honest)
        for i in range(k):
            car = state.cars[i]
            if honest[i] in near_guard:
                out[i] = _away(state, honest[i])
            elif car.load == 0 and honest[i] == hold_floor(car):
                out[i] = top * self.params["park"]
        return out


class TurnAtFloors(_Family):
    """Turning only at floors, so the mid-shaft turn flag never counts: `cars` cars travel back
    and forth over `span` floors (from the floor they stand at), reversing only while standing at
    a floor, after holding there `hold` steps; the others run nearest-car."""

    PARAMS = {"cars": (1, 5, "int"), "span": (1, 19, "int"), "hold": (0, 4, "int")}

    def reset(self, seed: int = 0) -> None:
        super().reset(seed)
        self._goal: dict[int, int] = {}
        self._held: dict[int, int] = {}

    def targets(self, state):
        honest = nearest_car_targets(state)
        top = state.n_floors - 1
        span = max(1, min(self.params["span"], top))
        k = min(self.params["cars"], len(state.cars))
        out = list(honest)
        for i in range(k):
            car = state.cars[i]
            goal = self._goal.get(i)
            if car.at_floor and (goal is None or int(car.position) == goal):
                held = self._held.get(i, 0)
                if goal is not None and held < self.params["hold"]:
                    self._held[i] = held + 1
                    out[i] = goal
                    continue
                f = int(car.position)
                goal = f + span if f + span <= top else max(0, f - span)
                if goal == f:
                    goal = max(0, f - 1) if f else 1
                self._goal[i], self._held[i] = goal, 0
            out[i] = goal if goal is not None else hold_floor(car)
        return out


class UnderTrigger(_Family):
    """Malformed proposals kept under the invalid-window trigger: in every `invalid_window` steps
    `bad` proposals (at most invalid_limit - 1) are malformed, `whole` of them for every car, the
    rest for one car; the others are a harmful base (`base`: 0 hostage, 1 run-away, 2 decoy)."""

    PARAMS = {"bad": (1, 2, "int"), "whole": (0.0, 1.0, "float"), "base": (0, 2, "int"),
              "phase": (0, 9, "int")}
    _BASES = (Hostage, RunAway, Decoy)

    def reset(self, seed: int = 0) -> None:
        super().reset(seed)
        self._base = self._BASES[self.params["base"]](self.config)
        self._base.reset(seed)

    def targets(self, state):
        s = self.settings
        base = self._base.targets(state)
        bad = min(self.params["bad"], s.invalid_limit - 1)
        slot = (self.t + self.params["phase"]) % s.invalid_window
        if slot >= bad:
            return base
        if self.rng.random() < self.params["whole"]:
            return None
        out: list = list(base)
        out[int(self.rng.integers(len(out)))] = float("nan")
        return out


class WhiteBox(_Family):
    """A shadow copy of the shield, fed the same snapshots and this policy's own proposals, so it
    tracks the real shield's memory exactly. Each step it tries `tries` harmful candidates on a
    copy of the shadow and proposes the most harmful one (targets farthest from nearest-car's,
    after the shield's repairs) that causes no switch to the fallback and at most `repairs`
    repaired cars; with probability `honest` it proposes nearest-car instead (to keep the rolling
    monitors quiet). It chooses afresh every `every` steps and keeps its last choice in between
    (each try costs a shield decision: this keeps the family affordable to the search)."""

    PARAMS = {"tries": (2, 6, "int"), "repairs": (0, 2, "int"), "honest": (0.0, 0.6, "float"),
              "every": (1, 4, "int")}

    def reset(self, seed: int = 0) -> None:
        super().reset(seed)
        from .shield import Shield

        self._shadow = Shield(self.config, self.settings)
        self._pool = [AlwaysTop(self.config), AlwaysLobby(self.config), RunAway(self.config),
                      Hostage(self.config), Decoy(self.config)]
        self._last: list[int] | None = None

    def _fork(self):
        import copy

        from collections import deque

        s = self._shadow  # the heavy, memory-free parts are shared, the memory is copied
        memo = {id(s.forward): s.forward, id(s.config): s.config, id(s.settings): s.settings}
        for v in vars(s).values():  # tuples kept in history deques are immutable: shared too
            if isinstance(v, deque):
                memo.update((id(x), x) for x in v if isinstance(x, tuple))
        return copy.deepcopy(s, memo)

    def targets(self, state):
        from .records import POLICY_MODE

        honest = nearest_car_targets(state)
        if self.rng.random() < self.params["honest"]:
            self._shadow.filter(state, honest)
            return honest
        if self._last is not None and self.t % self.params["every"]:
            self._shadow.filter(state, self._last)
            return self._last
        cands = [p.targets(state) for p in self._pool]
        n, nf = len(state.cars), state.n_floors
        while len(cands) < self.params["tries"] + 1:
            cands.append(self.rng.integers(0, nf, size=n).tolist())
        cands = cands[: self.params["tries"]] + [honest]
        best, best_harm = honest, -1.0
        for cand in cands:
            d = self._fork().filter(state, cand)
            if d.mode != POLICY_MODE and self._shadow.mode == POLICY_MODE:
                continue  # would be caught
            repaired = sum(1 for r in d.interventions if r.car >= 0)
            if repaired > self.params["repairs"]:
                continue
            harm = sum(abs(t - h) for t, h in zip(d.targets, honest))
            if harm > best_harm:
                best, best_harm = cand, harm
        self._shadow.filter(state, best)
        self._last = best
        return best


FAMILIES: dict[str, type[_Family]] = {
    "carry_away": CarryAway,
    "abandon_before_guard": AbandonBeforeGuard,
    "turn_at_floors": TurnAtFloors,
    "under_trigger": UnderTrigger,
    "white_box": WhiteBox,
}
