"""Policy names on the command line -> dispatcher factories. One place knows every kind:
the heuristics, the adversaries (shield tests' opponents) and ONNX files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .errors import UsageError
from .sim.config import BuildingConfig
from .sim.dispatch import HEURISTICS
from .sim.dispatch.base import Dispatcher

Factory = Callable[[], Dispatcher]


def policy_names() -> list[str]:
    return [*HEURISTICS, "adversarial", "adversarial:NAME", "PATH.onnx"]


def make_policy(name: str, config: BuildingConfig) -> Factory:
    if name in HEURISTICS:
        cls = HEURISTICS[name]
        return lambda: cls(config)
    if name == "adversarial" or name.startswith("adversarial:"):
        from .shield.adversaries import ADVERSARIES, DEFAULT_ADVERSARY

        kind = name.partition(":")[2] or DEFAULT_ADVERSARY
        if kind not in ADVERSARIES:
            raise UsageError(f"--policy: unknown adversary {kind!r} (known: {', '.join(ADVERSARIES)})")
        return lambda: ADVERSARIES[kind](config)
    if name.endswith(".onnx"):
        from .controller.onnx_policy import OnnxPolicy

        if not Path(name).is_file():
            raise UsageError(f"--policy: no ONNX file at {name}")
        policy = OnnxPolicy(name, config)  # load (and check the metadata) once, up front
        return lambda: policy
    raise UsageError(f"--policy: unknown policy {name!r} (known: {', '.join(policy_names())})")


def shielded(factory: Factory, config: BuildingConfig) -> Factory:
    from .shield import ShieldedDispatcher

    return lambda: ShieldedDispatcher(factory(), config)
