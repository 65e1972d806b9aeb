"""The search: the cross-entropy method over (family, its parameters, scenario, its parameters).

Each building shape gets its own search (a score is comparable only within one building). A
search holds a categorical distribution over the families and over the scenarios, and per family
and per scenario a Gaussian over its parameters in the unit cube. Each generation draws a
population, runs every member on a fresh seed, keeps the elite (the highest scores: worst wait,
ride or service gap relative to its limit) and moves the distributions toward it, smoothed, with
floors on the probabilities and the spreads so the search never stops exploring. Every episode
that breaks the promise is a counterexample, whatever its generation.

Seeds are seed_base + the episode's index: far from every tuning range (docs/shield.md).

With `faults=True` (`liftshield falsify --faults`) each member also draws one fault (its kind, car,
start and duration: FAULT_SPACE, a Gaussian of its own in the unit cube, searched like the rest);
the judge then holds the run to the promise as it stood (judge.py). Off by default, and then no
random number is drawn for it, so a default search is the same search as before.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from ..shield.adversaries import ADVERSARIES, FAMILIES
from ..sim.faults import CAR_FAULTS, FIRE_RECALL
from .case import BASELINES, CANDIDATE, FIXED, Case, file_sha256
from .judge import Outcome, run_case
from .scenarios import SCENARIOS

OBJECTIVES = ("wait", "any")
SEED_BASE = 500_000_000  # disjoint from tuning (0..49, 500.., 1000.., ..., 7000..) and training (1e6 + 1e6 * seed)
# The fixed adversaries and the baselines join as two families whose one parameter is a name.
NAMED = {FIXED: list(ADVERSARIES), "baseline": list(BASELINES)}
SPACE: dict[str, dict[str, tuple[float, float, str]]] = {
    **{k: cls.PARAMS for k, cls in FAMILIES.items()},
    **{k: {"name": (0, len(v) - 1, "int")} for k, v in NAMED.items()},
    CANDIDATE: {},  # no parameter: the policy is given (search(..., policy=...))
}


# One drawn fault per episode: kind (the car faults, then a fire recall at the lobby), which car
# (a fraction of the shape's cars), start and duration in seconds (within a 600 s episode).
FAULT_KINDS = (*CAR_FAULTS, FIRE_RECALL)
FAULT_SPACE: dict[str, tuple[float, float, str]] = {
    "kind": (0, len(FAULT_KINDS) - 1, "int"), "car": (0.0, 0.999, "float"),
    "start_s": (0, 540, "int"), "duration_s": (10, 300, "int")}


def fault_events(w: np.ndarray, n_elevators: int, step_s: float = 2.0) -> dict:
    """A unit-cube point -> one fault scenario as JSON (a Case's `faults`)."""
    p = decode(FAULT_SPACE, w)
    kind = FAULT_KINDS[p["kind"]]
    event = {"kind": kind, "start_s": float(p["start_s"] // step_s * step_s),
             "duration_s": float(p["duration_s"])}
    if kind != FIRE_RECALL:
        event["car"] = int(p["car"] * n_elevators)
    return {"events": [event]}


def decode(spec: dict[str, tuple[float, float, str]], u: np.ndarray) -> dict:
    """Unit-cube point -> parameter values (ints rounded, inside their range)."""
    out = {}
    for (name, (lo, hi, kind)), x in zip(spec.items(), np.clip(u, 0.0, 1.0)):
        v = lo + float(x) * (hi - lo)
        out[name] = int(min(hi, max(lo, round(v)))) if kind == "int" else round(v, 3)
    return out


class _Gaussian:
    def __init__(self, dim: int, rng: np.random.Generator):
        self.mean, self.std, self.rng = np.full(dim, 0.5), np.full(dim, 0.3), rng

    def draw(self) -> np.ndarray:
        return np.clip(self.mean + self.std * self.rng.standard_normal(self.mean.size), 0.0, 1.0)

    def update(self, elite: list[np.ndarray], alpha: float, min_std: float) -> None:
        if not elite:
            return
        x = np.array(elite)
        self.mean = (1 - alpha) * self.mean + alpha * x.mean(axis=0)
        self.std = np.maximum(min_std, (1 - alpha) * self.std + alpha * x.std(axis=0))


class _Categorical:
    def __init__(self, names: list[str], rng: np.random.Generator):
        self.names, self.rng = names, rng
        self.p = np.full(len(names), 1.0 / len(names))

    def draw(self) -> str:
        return self.names[int(self.rng.choice(len(self.names), p=self.p))]

    def update(self, elite: list[str], alpha: float, floor: float) -> None:
        if not elite:
            return
        freq = np.array([elite.count(n) for n in self.names], dtype=float) / len(elite)
        p = np.maximum(floor, (1 - alpha) * self.p + alpha * freq)
        self.p = p / p.sum()


@dataclass
class Member:
    family: str
    u: np.ndarray
    scenario: str
    v: np.ndarray
    w: np.ndarray | None = None  # the drawn fault (FAULT_SPACE), when faults are searched

    def case(self, seed: int, shape: tuple[int, int], shield: dict, candidate: dict | None = None,
             rate_scale: float = 1.0) -> Case:
        params = decode(SPACE[self.family], self.u)
        if self.family in NAMED:
            params = {"name": NAMED[self.family][params["name"]]}
        if self.family == CANDIDATE:
            params = dict(candidate)
        faults = fault_events(self.w, shape[1]) if self.w is not None else {}
        return Case(self.family, params, self.scenario, decode(SCENARIOS[self.scenario], self.v),
                    seed, shape, dict(shield), faults=faults, rate_scale=rate_scale)


class CrossEntropy:
    """The search state of one shape: draw a population, tell it the scores, repeat."""

    def __init__(self, rng: np.random.Generator, families: list[str] | None = None,
                 scenarios: list[str] | None = None, elite_frac: float = 0.25, alpha: float = 0.6,
                 faults: bool = False):
        self.families = _Categorical(families or [f for f in SPACE if f != CANDIDATE], rng)
        self.scenarios = _Categorical(scenarios or list(SCENARIOS), rng)
        self.params = {f: _Gaussian(len(SPACE[f]), rng) for f in self.families.names}
        self.sparams = {s: _Gaussian(len(SCENARIOS[s]), rng) for s in self.scenarios.names}
        self.elite_frac, self.alpha = elite_frac, alpha
        self.fparams = _Gaussian(len(FAULT_SPACE), rng) if faults else None

    def draw(self, n: int) -> list[Member]:
        out = []
        for _ in range(n):
            f, s = self.families.draw(), self.scenarios.draw()
            out.append(Member(f, self.params[f].draw(), s, self.sparams[s].draw(),
                              self.fparams.draw() if self.fparams is not None else None))
        return out

    def leaning(self, k: int = 3) -> str:
        def top(cat):
            order = np.argsort(cat.p)[::-1][:k]
            return ", ".join(f"{cat.names[i]} {cat.p[i]:.2f}" for i in order)

        return f"families {top(self.families)}; scenarios {top(self.scenarios)}"

    def tell(self, members: list[Member], scores: list[float]) -> None:
        k = max(1, int(round(self.elite_frac * len(members))))
        elite = [members[i] for i in np.argsort(scores)[::-1][:k]]
        a = self.alpha
        self.families.update([m.family for m in elite], a, floor=0.03)
        self.scenarios.update([m.scenario for m in elite], a, floor=0.03)
        for f, g in self.params.items():
            g.update([m.u for m in elite if m.family == f], a, min_std=0.05)
        for s, g in self.sparams.items():
            g.update([m.v for m in elite if m.scenario == s], a, min_std=0.05)
        if self.fparams is not None:
            self.fparams.update([m.w for m in elite], a, min_std=0.05)


@dataclass
class ShapeReport:
    shape: tuple[int, int]
    episodes: int = 0
    worst: tuple[float, Case | None, Outcome | None] = (0.0, None, None)  # (wait, case, outcome)
    counterexamples: list[tuple[Case, Outcome]] = field(default_factory=list)
    # those breaking a guarantee that nearest-car alone keeps on the same arrivals: the shield's own
    inside: list[tuple[Case, Outcome]] = field(default_factory=list)
    seconds: float = 0.0
    best_score: list[float] = field(default_factory=list)  # per generation: the climb
    seeds: tuple[int, int] = (0, -1)  # first and last episode seed
    leaning: str = ""  # where the search ended up: its most likely families and scenarios
    drawn: list[str] = field(default_factory=list)  # every episode tried: family, parameters, scenario, seed


def fallback_alone(case: Case) -> Case:
    """The same arrivals (scenario, seed, shape) served by nearest-car, the shield's trusted
    fallback, with no shield: the reference that says whether the building could keep the
    promise on these arrivals at all."""
    return replace(case, family="baseline", params={"name": "nearest"}, found={}, note="")


def _run(case: Case) -> tuple[Case, Outcome, Outcome | None]:
    out = run_case(case)
    return case, out, None if out.ok else run_case(fallback_alone(case), shielded=False)


def search(shapes: list[tuple[int, int]], budget_episodes: int, budget_s: float,
           seed_base: int = SEED_BASE, jobs: int = 1, population: int = 24, shield: dict | None = None,
           on_counterexample: Callable[[Case, Outcome], None] | None = None,
           progress: Callable[[str], None] | None = None, objective: str = "wait",
           faults: bool = False, policy: str | None = None, rate_scale: float = 1.0,
           adaptive: bool = True) -> list[ShapeReport]:
    """Search each shape in turn with an equal share of the budget (episodes and seconds),
    climbing `objective` (Outcome.objective); every broken guarantee is a counterexample.
    With `policy` (a policy name or an ONNX path) that policy is the only one run, shielded, and
    the search is over the arrival scenarios (and faults): the promotion gate's question.
    `rate_scale` multiplies the shapes' standard rates (the scenarios' own scales apply on top):
    how an envelope below the standard rates is searched.
    With `adaptive` False it is a fixed panel: every generation is the first one's distribution
    (uniform over families, scenarios and parameters) and nothing is learnt from the scores, so
    the same seed base draws the same episodes whatever the shield does: two shields are judged
    on identical cases, which the adaptive search, following its own finds, cannot do."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    shield = shield or {}
    candidate = None
    if policy is not None:
        candidate = {"policy": policy, "sha256": file_sha256(policy) if policy.endswith(".onnx") else ""}
    reports = []
    pool = ProcessPoolExecutor(jobs) if jobs > 1 else None
    try:
        next_seed = seed_base
        for k, shape in enumerate(shapes):
            left = len(shapes) - k
            done = sum(r.episodes for r in reports)
            ep_budget = (budget_episodes - done) // left
            s_budget = (budget_s - sum(r.seconds for r in reports)) / left
            rep = ShapeReport(shape)
            first_seed = next_seed
            cem = CrossEntropy(np.random.default_rng([seed_base, *shape]), faults=faults,
                               families=[CANDIDATE] if candidate else None)
            t0 = time.monotonic()
            while rep.episodes < ep_budget and time.monotonic() - t0 < s_budget:
                members = cem.draw(min(population, ep_budget - rep.episodes))
                cases = [m.case(next_seed + i, shape, shield, candidate, rate_scale) for i, m in enumerate(members)]
                next_seed += len(cases)
                results = list(pool.map(_run, cases)) if pool else [_run(c) for c in cases]
                for case, out, ref in results:
                    rep.drawn.append(f"{case.key()} {case.params} {case.scenario_params}")
                    case.found = out.figures()
                    if out.max_wait_s > rep.worst[0] or rep.worst[1] is None:
                        rep.worst = (out.max_wait_s, case, out)
                    if not out.ok:
                        beyond = [b[:2] for b in ref.broken()]
                        case.found["fallback_alone"] = {"max_wait_s": ref.max_wait_s, "max_gap_s": ref.max_gap_s,
                                                        "max_ride_s": ref.max_ride_s, "broken": beyond}
                        inside = [b for b in out.broken() if b[:2] not in beyond]
                        case.note = "; ".join(out.broken()) + (
                            f" (nearest-car alone on the same arrivals breaks {', '.join(beyond)} too)" if beyond else
                            " (nearest-car alone on the same arrivals keeps the promise)")
                        rep.counterexamples.append((case, out))
                        if inside:
                            rep.inside.append((case, out))
                        if on_counterexample:
                            on_counterexample(case, out)
                scores = [out.objective(objective) for _c, out, _r in results]
                if adaptive:
                    cem.tell(members, scores)
                rep.episodes += len(results)
                rep.best_score.append(max(scores))
                if progress:
                    progress(f"{shape[0]}x{shape[1]}: {rep.episodes} episodes, generation best "
                             f"{max(scores):.3f}, worst wait so far {rep.worst[0]:.0f} s, "
                             f"{len(rep.counterexamples)} counterexample(s)")
            rep.seconds = time.monotonic() - t0
            rep.seeds = (first_seed, next_seed - 1)
            rep.leaning = cem.leaning()
            reports.append(rep)
    finally:
        if pool:
            pool.shutdown()
    return reports
