"""Rule 2, the decision module: the monitors (red flags), the backup window's verdict and the
mode with its dwell and hysteresis (docs/shield.md, G2 and G5). A part of `Shield`: the state it
reads and writes (the rolling windows, the mode, the anchor of a failing streak) is the shield's,
set up and cleared by `Shield.reset`."""

from __future__ import annotations

from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import BuildingState
from .forward import ForwardResult
from .records import FALLBACK_MODE, MODE, Intervention


class DecisionModule:
    def _window_plan(self):
        """The plan the backup window predicts fallback mode with, `(snapshot, reserved) ->
        targets`: the fallback plan that runs (`window_plan`), so ETD where it runs (20 x 5), a
        fresh copy for each rollout; else nearest-car (also while `fallback_plan="best"` runs it)."""
        if self._etd is None or self.settings.window_plan == "nearest" or self._nearest_now:
            return nearest_car_targets
        return self._etd.planner().around

    def _around(self, state: BuildingState, keep: dict[int, tuple[int, bool]] | None) -> list[int]:
        """The window's fallback targets with the cars in `keep` held to their floors."""
        return self._window_plan()(state, {i: k[0] for i, k in (keep or {}).items()})

    def _red_flag(self, strict: bool = False) -> str:
        s = self.settings
        bad = sum(self._bad)
        if bad >= (1 if strict else s.invalid_limit):
            return f"{bad} invalid or missing proposals in the last {len(self._bad)} steps"
        turns = sum(self._turns)
        if turns >= (1 if strict else s.turn_limit):
            return f"{turns} proposals turning a moving car between floors in the last {len(self._turns)} steps"
        if len(self._waits) == s.red_flag_window:
            mean = sum(self._waits) / len(self._waits)
            # Scaled by the bound as it stands (cars out of service raise it: promise.standing).
            if mean > self.red_flag_wait_s * self.wait_bound() / self.max_wait_s * (0.75 if strict else 1.0):
                return f"rolling oldest wait {mean:.0f} s over {len(self._waits)} steps"
        if len(self._repairs) >= min(s.red_flag_window, 10):
            rate = sum(self._repairs) / len(self._repairs)
            if rate > s.red_flag_intervention_rate:
                return f"interventions on {rate:.0%} of the last {len(self._repairs)} steps"
        return ""

    def dwell_steps(self) -> int:
        """Minimum stay in fallback mode: doubles with each entry this episode (a policy caught
        again and again earns less trust), up to 8x."""
        return self.settings.fallback_dwell_steps * 2 ** min(3, max(0, self._entries - 1))

    def arrival_rates(self) -> tuple[list[float], list[float]]:
        """Per floor and direction, registrations per step over the recent window."""
        (t0, up0, down0), (t1, up1, down1) = self._registered[0], self._registered[-1]
        dt = max(1, t1 - t0)
        return [(b - a) / dt for a, b in zip(up0, up1)], [(b - a) / dt for a, b in zip(down0, down1)]

    def _oldest_ride(self, state: BuildingState) -> float:
        """Age of the oldest lit car call: an upper bound on how long any rider has been aboard."""
        ages = [t for since in self._call_since for t in since if t is not None]
        return state.time_s - min(ages) if ages else 0.0

    def suspect(self, state: BuildingState) -> bool:
        return bool(self._entries) and state.step - self._last_entry < self.settings.suspicion_steps

    def _backup_fails(self, state: BuildingState, cand: list[int], margin_s: float,
                      entering: bool = True, keep: dict[int, tuple[int, bool]] | None = None) -> str:
        """The backup window: the proposal held for a few steps, then nearest-car, must board
        everyone within max_wait_s - margin_s. Entering the fallback helps only when nearest-car
        from now does better: otherwise the state is beyond what any switch repairs and the
        commitments carry the promise. Leaving it (entering=False) needs the window to pass.
        `keep` (where committed cars run express): the cars rules 3-5 drive, modelled as driven
        to their floors throughout, the fallback working around them, as the building runs."""
        if (self._waits[-1] < self.settings.check_wait_s
                and self._oldest_ride(state) < self.settings.check_ride_s):
            return ""
        suspect = self.suspect(state)
        limit = self.wait_bound() - margin_s
        # A trusted policy whose last window passed with room to spare is re-checked every few
        # steps only (waits grow 2 s a step); a suspect one every step.
        if entering and not suspect and self._passed_lately(state, self._last_check):
            return ""
        rates = self.arrival_rates()
        hold = self.settings.suspect_hold_steps if suspect else self.settings.hold_steps
        res = self.forward.check(state, cand, limit, rates, hold_steps=hold, keep=keep, plan=self._window_plan())
        self._last_check = (state.step, limit - res.worst_wait_s)
        if res.ok:
            if entering:
                self._anchor = None
            return ""
        if not entering:
            return f"backup window: this proposal leads to a {res.worst_wait_s:.0f} s wait"
        plain = self._around(state, keep)
        alt = res if cand == plain else self._from_now(state, limit, rates, keep)
        # The window failed: the shield acts. The policy keeps control only while its plan is
        # predicted no worse than the fallback's from now AND the fallback's prospect is no worse
        # than when the window first failed (by switch_gain_s at most): a policy that loses a
        # little each step runs out of that slack (docs/shield.md, "The switch cannot be starved").
        if self._anchor is None:
            self._anchor = alt.worst_wait_s
        if (not alt.ok and res.worst_wait_s <= alt.worst_wait_s
                and alt.worst_wait_s <= self._anchor + self.settings.switch_gain_s):
            return ""
        return (f"backup window: this proposal leads to a {res.worst_wait_s:.0f} s wait, "
                f"nearest-car from now to {alt.worst_wait_s:.0f} s (limit {limit:.0f} s)")

    def _passed_lately(self, state: BuildingState, last: tuple[int, float]) -> bool:
        """A window checked at step `last[0]` with `last[1]` s to spare: not due again yet (it is
        re-checked every `recheck_steps` while it passes with `recheck_slack_s` to spare)."""
        s = self.settings
        return state.step - last[0] < s.recheck_steps and last[1] >= s.recheck_slack_s

    def _from_now(self, state: BuildingState, limit: float, rates,
                  keep: dict[int, tuple[int, bool]] | None) -> ForwardResult:
        """The backup window for the fallback plan from now (`_window_plan`), working around the
        cars in `keep` (the ones rules 3-5 drive, express as flagged)."""
        return self.forward.check(state, [], limit, rates, hold_steps=0, keep=keep, plan=self._window_plan())

    def _drives_help(self, state: BuildingState, keep: dict[int, tuple], ride: dict[int, int]) -> bool:
        """In fallback mode: whether the shield's drives of committed cars (`keep`, express as
        flagged) are to stay: unless nearest-car alone from now (with only the rule-3 drives
        `ride`, car -> floor, plain) is predicted to board everyone sooner, by more than plain_gain_s. The commitments
        exist to repair nearest-car; where the window says they make it worse, the trusted
        fallback runs as it is. Measured at 20 x 5 (docs/shield.md, "Session 20"): nearest-car
        with every drive kept let waits pass 120 s on arrivals nearest-car alone serves within
        it; always dropping them breaks far more. The verdict of the step before (`_verdict`)
        stands unless the other plan is predicted verdict_margin_s better: flipping each step
        turned every car round between floors ("Session 21")."""
        s = self.settings
        last = self._verdict if self._verdict is not None and self._verdict[0] == state.step - 1 else None
        limit = self.wait_bound() - s.guard_margin_s
        rates = self.arrival_rates()
        driven = self._from_now(state, limit, rates, keep).worst_wait_s
        alone = self._from_now(state, limit, rates, {i: (f, False) for i, f in ride.items()} or None).worst_wait_s
        if last is None:
            plain = alone + s.plain_gain_s < driven
            self._verdict_since = state.step
        elif state.step - self._verdict_since < s.verdict_dwell_steps:
            plain = last[1]  # flipped lately: it stands (verdict_dwell_steps)
        else:
            plain = (driven + s.verdict_margin_s >= alone if last[1]
                     else alone + max(s.plain_gain_s, s.verdict_margin_s) < driven)
            if plain != last[1]:
                self._verdict_since = state.step
        self._verdict = (state.step, plain, alone)
        return not plain

    def _switch(self, mode: str, reason: str, state: BuildingState, events: list[Intervention]) -> None:
        events.append(Intervention(MODE, -1, None, -1, f"{self.mode} -> {mode}: {reason}", state.time_s))
        self.mode = mode
        self._mode_since = state.step
        if mode == FALLBACK_MODE:
            self._entries += 1
            self._last_entry = state.step
        self._repairs.clear()
        self._anchor = None
        self._nearest_now = False  # each stay in fallback mode starts on the plan "auto" runs
        self.switches += 1
