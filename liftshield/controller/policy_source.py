"""Where the controller's policies come from: one dispatcher per served building, each with its own
memory (observer, shield), all checked against that building's config.

An ONNX file is loaded (and its metadata checked) once per distinct building config; buildings
sharing a config share the onnxruntime session but never the traffic-context estimate.
"""

from __future__ import annotations

from pathlib import Path

from .manifest import check_manifest
from ..errors import UsageError
from ..policies import make_policy
from ..sim.config import BuildingConfig
from ..sim.dispatch.collective import collective_targets
from ..sim.targets import target_floor
from ..shield.records import Decision

DEFAULT_MODEL = Path("models") / "default.onnx"


def default_model() -> Path | None:
    """models/default.onnx from the working directory, else beside the package (a clone)."""
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        if (base / DEFAULT_MODEL).is_file():
            return base / DEFAULT_MODEL
    return None


class PolicySource:
    def __init__(self, spec: str, shield: bool = True):
        self.spec, self.shield = spec, shield
        self.is_onnx = spec.endswith(".onnx")
        if self.is_onnx and not Path(spec).is_file():
            raise UsageError(f"--policy: no ONNX file at {spec}")
        self.manifest = check_manifest(spec) if self.is_onnx else None
        self._loaded: dict[str, object] = {}  # config json -> OnnxPolicy checked against it
        self.model_id = Path(spec).stem if self.is_onnx else spec

    def check(self, config: BuildingConfig) -> None:
        """Load and check against a config now (startup: refuse a bad model before serving)."""
        self.make(config)

    def make(self, config: BuildingConfig):
        """(policy, shielded dispatcher) for one building; UsageError when the model does not fit."""
        if self.is_onnx:
            from .onnx_policy import OnnxPolicy

            k = config.model_dump_json()
            if k not in self._loaded:
                self._loaded[k] = OnnxPolicy(self.spec, config)
            shared = self._loaded[k]
            self.model_id = getattr(shared, "model_id", self.model_id)
            policy = shared.fresh()  # the session is shared, the memory is not
        else:
            policy = make_policy(self.spec, config)()
        if self.shield:
            from ..shield import ShieldedDispatcher

            return policy, ShieldedDispatcher(policy, config)
        return policy, Unshielded(policy, config)


class Unshielded:
    """`--shield off`: the proposal as it is, or collective control when the policy gave nothing
    usable (the building would refuse it anyway). For comparisons, never for deployment."""

    def __init__(self, dispatcher, config: BuildingConfig):
        self.dispatcher, self.config = dispatcher, config
        self.last_decision: Decision | None = None

    def reset(self, seed: int = 0) -> None:
        self.dispatcher.reset(seed)

    def decide(self, state) -> list[int]:
        return self.decide_with(state, self.dispatcher.decide(state))

    def decide_with(self, state, proposed) -> list[int]:
        nf = self.config.n_floors
        ok = (proposed is not None and len(proposed) == len(state.cars)
              and all(target_floor(t, nf)[0] is not None for t in proposed))  # sim/targets.py
        self.last_decision = Decision([int(t) for t in proposed] if ok else collective_targets(state))
        return self.last_decision.targets

    def stats(self) -> dict:
        return {"interventions": 0, "fallback_steps": 0}
