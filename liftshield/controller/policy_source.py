"""Where the controller's policies come from: one dispatcher per served building, each with its own
memory (observer, shield), all checked against that building's config.

An ONNX file is read once, at construction: its bytes are checked against the manifest (required
unless `allow_unverified`), and one onnxruntime session serves every building; each distinct
building config only re-checks that session's metadata. A file changed on disk afterwards is never
picked up: swapping a model is an explicit, verified restart. Nothing is cached per config, so a
stream of distinct configs costs no memory.
"""

from __future__ import annotations

import hashlib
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
    def __init__(self, spec: str, shield: bool = True, allow_unverified: bool = False,
                 config: BuildingConfig | None = None, sha256: str | None = None,
                 label: str | None = None):
        """`sha256`: the digest a registry verified the file by (deploy/); the bytes loaded are
        checked against it instead of a manifest beside the file. `label`: its name in status
        and events (default the spec)."""
        self.spec, self.shield = spec, shield
        self.label = label or spec
        self.is_onnx = spec.endswith(".onnx")
        self.verified = not self.is_onnx  # a named heuristic is code, not a file
        self._onnx = None  # the one loaded graph (OnnxPolicy), checked against `config`
        self.model_id = spec
        if self.is_onnx:
            from .onnx_policy import OnnxPolicy

            path = Path(spec)
            if not path.is_file():
                raise UsageError(f"--policy: no ONNX file at {spec}")
            try:
                data = path.read_bytes()
            except OSError as err:
                raise UsageError(f"--policy: cannot read the ONNX file {spec} "
                                 f"({err.strerror or err})") from None
            if sha256 is not None:  # the registry's digest, checked on the very bytes served
                digest = hashlib.sha256(data).hexdigest()
                if digest != sha256:
                    raise UsageError(f"{spec}: sha256 {digest[:12]} is not the registry's {sha256[:12]}")
                self.manifest, self.verified = {"sha256": sha256, "bytes": len(data)}, True
            else:
                self.manifest = check_manifest(spec, required=not allow_unverified, data=data)
                self.verified = self.manifest is not None
            self._onnx = OnnxPolicy(path, config or BuildingConfig(), data=data)
            self.model_id = self._onnx.model_id  # sha256 prefix of the bytes actually served
        else:
            self.manifest = None

    def check(self, config: BuildingConfig) -> None:
        """Check against a config now (startup: refuse a bad model before serving)."""
        self.make(config)

    def policy(self, config: BuildingConfig):
        """A fresh policy for one building (its own memory); UsageError when it does not fit."""
        if self._onnx is not None:
            return self._onnx.for_config(config)  # the session is shared, the memory is not
        return make_policy(self.spec, config)()

    def make(self, config: BuildingConfig):
        """(policy, shielded dispatcher) for one building; UsageError when the model does not fit."""
        policy = self.policy(config)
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
