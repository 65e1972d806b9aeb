"""A dispatcher wrapped in the shield: the form evaluation, training and the controller use."""

from __future__ import annotations

from collections import Counter

from ..sim.config import BuildingConfig
from ..sim.state import BuildingState
from ..sim.targets import Command
from .config import ShieldConfig
from .records import Decision
from .shield import Shield


class ShieldedDispatcher:
    def __init__(self, dispatcher, config: BuildingConfig, shield_config: ShieldConfig | None = None):
        self.dispatcher = dispatcher
        self.shield = Shield(config, shield_config)
        self.last_decision: Decision | None = None
        self.last_error: str = ""
        self.interventions = 0
        self.by_rule: Counter[str] = Counter()  # the interventions, by the rule that made them

    def reset(self, seed: int = 0) -> None:
        self.dispatcher.reset(seed)
        self.shield.reset()
        self.last_decision = None
        self.last_error = ""
        self.interventions = 0
        self.by_rule.clear()

    def decide(self, state: BuildingState) -> list[int]:
        try:
            proposed = self.dispatcher.decide(state)
        except Exception as err:  # noqa: BLE001 - a crashing policy counts as a missing proposal
            self.last_error = f"{type(err).__name__}: {err}"
            proposed = None
        return self.decide_with(state, proposed)

    def decide_with(self, state: BuildingState, proposed) -> list[int]:
        """Filter a proposal obtained elsewhere (None when it was missing or late)."""
        decision = self.shield.filter(state, proposed)
        self.last_decision = decision
        cars = [r.rule for r in decision.interventions if r.car >= 0]
        self.interventions += len(cars)
        self.by_rule.update(cars)
        t = decision.targets
        return Command(t, t.express, t.deliver, t.ways)  # a copy, express cars kept

    def stats(self) -> dict[str, int]:
        # plain_steps: fallback steps the fallback plan ran alone, the shield's drives of committed cars
        # dropped where the window predicted them worse (20 x 5, `Shield._drives_help`).
        return {"interventions": self.interventions, "fallback_steps": self.shield.fallback_steps,
                "plain_steps": self.shield.plain_steps}
