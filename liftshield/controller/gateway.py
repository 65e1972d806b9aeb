"""Enforcement at the building: the gateway's own copy of the shield (DESIGN.md, "Where the promise
is kept"). Every received command passes through it and is repaired where the shield would change
it; a step the building serves itself is the shield's trusted fallback under the shield
(`filter(state, None)`: a missing proposal), never plain collective control. It sees every step,
so its memory (commitments, fallback dwell, monitors) follows the building whoever commands it.
A wrong, compromised or absent controller therefore cannot break the promise.

`Deployed` is the same composition in-process (the controller's shielded dispatcher, then the
gateway), so an in-process run and a zenoh run apply the same filters.
"""

from __future__ import annotations

from collections import Counter

from prometheus_client import CollectorRegistry, Counter as PromCounter, Gauge

from ..shield import Shield
from ..shield.records import Decision
from ..sim.config import BuildingConfig
from ..sim.state import BuildingState


class Gateway:
    def __init__(self, config: BuildingConfig, registry: CollectorRegistry | None = None):
        self.shield = Shield(config)
        self.commands = 0  # commands filtered
        self.repaired_commands = 0  # of which the shield changed at least one car
        self.repairs: Counter[str] = Counter()  # cars changed, by rule
        self.local_steps = 0  # steps served with the shield's fallback
        self.mode = self.shield.mode
        self._m = None
        if registry is not None:
            self._m = (
                PromCounter("liftshield_building_gateway_repaired_commands_total",
                            "received commands the gateway shield changed", registry=registry),
                PromCounter("liftshield_building_gateway_repairs_total",
                            "cars whose commanded target the gateway shield changed", ["rule"],
                            registry=registry),
                Gauge("liftshield_building_gateway_fallback_mode",
                      "1 while the gateway shield holds the building in fallback mode",
                      registry=registry))

    def reset(self) -> None:
        self.shield.reset()

    def command(self, state: BuildingState, targets: list[int]) -> Decision:
        """A received command, repaired where the shield would change it."""
        decision = self.shield.filter(state, list(targets))
        self.commands += 1
        changed = [r for r in decision.interventions if r.car >= 0]
        if changed:
            self.repaired_commands += 1
            for r in changed:
                self.repairs[r.rule] += 1
            if self._m:
                self._m[0].inc()
                for r in changed:
                    self._m[1].labels(r.rule).inc()
        self._track_mode()
        return decision

    def local(self, state: BuildingState) -> Decision:
        """No usable command: the shield's trusted fallback, under the shield."""
        decision = self.shield.filter(state, None)
        self.local_steps += 1
        self._track_mode()
        return decision

    def mode_changed(self) -> bool:
        return self.shield.mode != self.mode

    def _track_mode(self) -> None:
        if self._m:
            self._m[2].set(self.shield.mode != "policy")

    def figures(self) -> dict:
        return {"gateway_commands": self.commands, "gateway_repaired_commands": self.repaired_commands,
                "gateway_repairs": sum(self.repairs.values()), "gateway_local_steps": self.local_steps,
                "gateway_mode": self.shield.mode}


class Deployed:
    """In-process, what a building over zenoh applies: `controller` (a shielded dispatcher, as
    the controller runs it) then the gateway's shield. Its stats are the controller's, as the
    building records them from the commands."""

    def __init__(self, controller, config: BuildingConfig):
        self.controller = controller
        self.gateway = Gateway(config)

    def reset(self, seed: int = 0) -> None:
        self.controller.reset(seed)
        self.gateway.reset()

    def decide(self, state: BuildingState) -> list[int]:
        return self.gateway.command(state, self.controller.decide(state)).targets  # express cars kept

    def stats(self) -> dict:
        return self.controller.stats()
