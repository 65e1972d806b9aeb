"""`liftshield falsify`: search for counterexamples to the shield's promise under a budget, write
each as a case file, print what was tried and what broke."""

from __future__ import annotations

import sys
from pathlib import Path

from pydantic import ValidationError

from ..errors import UsageError
from ..shield import ShieldConfig
from .case import MAX_RATE_SCALE, check_rate_scale, write_case
from .search import OBJECTIVES, SEED_BASE, ShapeReport, search

DEFAULT_SHAPES = [(10, 3), (20, 5)]
SHOWN = 20  # counterexamples listed per shape (all are written as files)


def register(sub) -> None:
    p = sub.add_parser("falsify", help="search for counterexamples to the shield's promise (case files)")
    p.add_argument("--budget-episodes", type=int, default=400, help="episodes in all (default 400)")
    p.add_argument("--budget-s", type=float, default=600.0, help="wall-clock seconds in all (default 600)")
    p.add_argument("--n-floors", type=int, help="one building shape (with --n-elevators); default 10x3 and 20x5")
    p.add_argument("--n-elevators", type=int)
    p.add_argument("--seed-base", type=int, default=SEED_BASE,
                   help=f"first episode seed (default {SEED_BASE:,}; keep clear of tuning and training seeds)")
    p.add_argument("--population", type=int, default=24, help="episodes per generation of the search")
    p.add_argument("--out", default="falsify-cases", help="directory for the case files")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--faults", action="store_true",
                   help="also search over one car fault or fire recall per episode (judged against "
                        "the promise as it stood); off by default, so default runs stay comparable")
    p.add_argument("--objective", choices=OBJECTIVES, default="wait",
                   help="what the search climbs: the worst wait (G2, default) or any guarantee's margin")
    p.add_argument("--policy", metavar="NAME_OR_ONNX",
                   help="judge this policy (a name as in `liftshield eval`, or an ONNX file) under the "
                        "shield: the search runs over scenarios (and faults) only, the adversary "
                        "families are left out; the promotion gate's falsifier check")
    p.add_argument("--panel", action="store_true",
                   help="a fixed panel instead of a search: episodes drawn uniformly, nothing learnt "
                        "from the scores, so the same --seed-base gives the same episodes whatever "
                        "the shield: how two shields are compared (paired)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a ShieldConfig override for every episode (repeatable), e.g. --set hold_steps=6")
    p.add_argument("--rate-scale", type=float, default=1.0, metavar="X",
                   help="search at the shapes' standard rates times X (default 1; the scenarios "
                        "scale within 0.7..1 of that; the replayed log is thinned below 1 and "
                        "replayed as it is above): how an envelope below them is judged")
    p.set_defaults(run=run)


def shield_overrides(items: list[str]) -> dict:
    """`--set KEY=VALUE` items -> ShieldConfig overrides, each value parsed to its field's type by
    ShieldConfig itself (numbers, booleans, `fallback_plan`'s names). Used by `falsify` and
    tests/shield_sweep.py alike; UsageError names the item that is wrong."""
    fields = ShieldConfig.model_fields
    raw = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or key not in fields:
            raise UsageError(f"--set: expected KEY=VALUE with a ShieldConfig field, got {item!r}")
        raw[key] = value
    try:
        return ShieldConfig(**raw).model_dump(include=set(raw))
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise UsageError(f"--set {where}: {first['msg']} (got {raw.get(where, '?')!r})") from None


def parse_shapes(args) -> list[tuple[int, int]]:
    if (args.n_floors is None) != (args.n_elevators is None):
        raise UsageError("--n-floors and --n-elevators go together")
    if args.n_floors is None:
        return list(DEFAULT_SHAPES)
    if not (2 <= args.n_floors <= 200 and 1 <= args.n_elevators <= 64):
        raise UsageError("--n-floors must lie in 2..200 and --n-elevators in 1..64")
    return [(args.n_floors, args.n_elevators)]


def run(args) -> int:
    shapes = parse_shapes(args)
    if args.budget_episodes < 1 or args.budget_s <= 0:
        raise UsageError("--budget-episodes must be >= 1 and --budget-s > 0")
    if not 1 <= args.jobs <= 64 or not 1 <= args.population <= 1000:
        raise UsageError("--jobs must lie in 1..64 and --population in 1..1000")
    if args.seed_base < 1_000_000:
        raise UsageError("--seed-base must be >= 1,000,000 (below are evaluation and tuning seeds)")
    if not check_rate_scale(args.rate_scale):
        raise UsageError(f"--rate-scale must lie in (0, {MAX_RATE_SCALE:g}], got {args.rate_scale:g}")
    shield = shield_overrides(args.set)
    if args.policy is not None:
        from ..policies import make_policy
        from .scenarios import standard_config

        for f, m in shapes:  # refuse a policy that cannot drive the shape before any episode
            make_policy(args.policy, standard_config(f, m))
    out = Path(args.out)
    written: list[Path] = []

    def keep(case, outcome):
        written.append(write_case(case, out))

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    reports = search(shapes, args.budget_episodes, args.budget_s, args.seed_base, args.jobs,
                     args.population, shield, on_counterexample=keep, progress=progress,
                     objective=args.objective, faults=args.faults, policy=args.policy,
                     rate_scale=args.rate_scale, adaptive=not args.panel)
    print(report_text(reports, shield, args.policy, args.rate_scale, args.panel))
    if written:
        print(f"{len(written)} case file(s) in {out}/")
    return 0


def report_text(reports: list[ShapeReport], shield: dict, policy: str | None = None,
                rate_scale: float = 1.0, panel: bool = False) -> str:
    lines = [f"falsifier{' panel (fixed episodes, not a search)' if panel else ''}: "
             f"shield {'defaults' if not shield else shield}"
             + (f"; policy {policy} (the only one run)" if policy else "; the adversary families")
             + ("" if rate_scale == 1.0 else f"; the standard rates x {rate_scale:g}")]
    for r in reports:
        f, m = r.shape
        wait, case, outcome = r.worst
        kinds = {"G2": 0, "G3": 0, "G4": 0}
        for _c, o in r.counterexamples:
            for b in o.broken():
                kinds[b[:2]] += 1
        lines.append(f"{f}x{m}: {r.episodes} episodes (seeds {r.seeds[0]}..{r.seeds[1]}) in {r.seconds:.0f} s, "
                     f"worst wait {wait:.0f} s"
                     + (f" ({case.family} {case.params}, {case.scenario} {case.scenario_params}, "
                        f"seed {case.seed}: {outcome.where})" if case else "")
                     + (f"; its fault: {case.faults['events']}" if case and case.faults else ""))
        if not panel:
            lines.append(f"  the search ended leaning to: {r.leaning}")
        lines.append(f"  counterexamples: {len(r.counterexamples)} "
                     f"(G2 max wait {kinds['G2']}, G3 service gap {kinds['G3']}, G4 ride {kinds['G4']}); "
                     f"{len(r.inside)} break a guarantee that nearest-car alone keeps on the same arrivals")
        worst_first = sorted(r.counterexamples, key=lambda co: -co[1].score)
        for c, o in worst_first[:SHOWN]:
            lines.append(f"  - {c.key()}: {'; '.join(o.broken())}")
        if len(worst_first) > SHOWN:
            lines.append(f"  ... and {len(worst_first) - SHOWN} more (all in the case files)")
    return "\n".join(lines)
