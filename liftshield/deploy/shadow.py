"""Shadow mode: a challenger decides on every live state beside the model that drives, through
its own copy of the shield, and is compared with it; nothing it decides is ever applied.

Per step: whether every car's target agrees with the command actually sent (and the share of
cars that do), the repairs its own shield made (the interventions it would have caused), and
every `predict_every` steps the shield's forward model (shield/forward.py: the targets held for
`hold_steps`, then nearest-car) run from the live state for both — the worst wait each plan
leads to: its predicted waits against the driving model's, on the same state."""

from __future__ import annotations

from ..shield import ShieldedDispatcher
from ..shield.forward import ForwardModel
from ..sim.config import BuildingConfig
from ..sim.state import BuildingState

PREDICT_EVERY = 10  # steps between forward-model predictions (a few ms each)
HOLD_STEPS = 5


class Shadow:
    def __init__(self, slot, config: BuildingConfig, seed: int, predict_every: int = PREDICT_EVERY):
        self.slot, self.config = slot, config
        self.policy = slot.source.policy(config)
        self.shield = ShieldedDispatcher(self.policy, config)
        self.shield.reset(seed)
        self.forward = ForwardModel(config)
        self.predict_every = predict_every
        self.steps = self.agree = self.cars = self.cars_agree = 0
        self.interventions = self.repaired = self.errors = 0
        self.predictions = 0
        self.counted = 0  # interventions already added to the Prometheus counter
        self.pred_sum = {"challenger": 0.0, "driving": 0.0}
        self.pred_last = {"challenger": None, "driving": None}

    def new_episode(self, seed: int) -> None:
        self.shield.reset(seed)

    def step(self, state: BuildingState, applied: list[int]) -> None:
        try:
            proposed = self.policy.decide(state)
        except Exception:  # noqa: BLE001 - a crashing challenger counts as a missing proposal
            proposed = None
            self.errors += 1
        targets = self.shield.decide_with(state, proposed)
        d = self.shield.last_decision
        n_rep = sum(1 for i in d.interventions if i.car >= 0)
        self.interventions += n_rep
        self.repaired += bool(n_rep) or d.mode == "fallback"
        self.steps += 1
        same = [int(a) == int(b) for a, b in zip(targets, applied)]
        self.agree += all(same)
        self.cars += len(same)
        self.cars_agree += sum(same)
        if self.steps % self.predict_every == 1:
            rates = self.shield.shield.arrival_rates()
            for who, plan in (("challenger", list(targets)), ("driving", [int(t) for t in applied])):
                res = self.forward.check(state, plan, 120.0, rates, hold_steps=HOLD_STEPS)
                self.pred_sum[who] += res.worst_wait_s
                self.pred_last[who] = round(res.worst_wait_s, 1)
            self.predictions += 1

    def summary(self) -> dict:
        n = max(self.steps, 1)
        k = max(self.predictions, 1)
        return {"steps": self.steps, "agreement": self.agree / n,
                "car_agreement": self.cars_agree / max(self.cars, 1),
                "interventions": self.interventions, "repaired_steps": self.repaired / n,
                "fallback_steps": self.shield.shield.fallback_steps, "policy_errors": self.errors,
                "predicted": {"predictions": self.predictions, "hold_steps": HOLD_STEPS,
                              "challenger_worst_wait_mean_s": round(self.pred_sum["challenger"] / k, 2),
                              "driving_worst_wait_mean_s": round(self.pred_sum["driving"] / k, 2),
                              "challenger_worst_wait_last_s": self.pred_last["challenger"],
                              "driving_worst_wait_last_s": self.pred_last["driving"]}}
