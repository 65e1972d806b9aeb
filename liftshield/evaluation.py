"""`liftshield eval`: every policy on the same seeds, one table per traffic pattern, optional JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .errors import UsageError
from .policies import make_policy, shielded
from .shield import derive_promise
from .sim.config import PATTERNS, BuildingConfig, load_config
from .sim.evaluate import eval_seeds, evaluate
from .sim.traffic import load_arrival_log

# (header, width, cell): headers of the first two columns align left, the rest right.
COLUMNS = [
    ("policy", 14, lambda r: f"{r['policy']:<14}"),
    ("shield", 6, lambda r: f"{r['shield']:<6}"),
    ("avg wait s", 13, lambda r: f"{r['avg_wait_s']:>6.1f} ± {r['avg_wait_ci95_s']:>4.1f}"),
    ("p95 s", 6, lambda r: f"{r['p95_wait_s']:>6.1f}"),
    ("max s", 6, lambda r: f"{r['max_wait_s']:>6.1f}"),
    ("to dest s", 9, lambda r: f"{r['time_to_destination_s']:>9.1f}"),
    ("served/spawned", 14, lambda r: f"{r['served']:>6.1f}/{r['spawned']:<7.1f}"),
    ("energy", 7, lambda r: f"{r['energy_floors']:>7.1f}"),
    ("util", 5, lambda r: f"{r['utilisation']:>5.2f}"),
    ("starv", 6, lambda r: f"{r['starvation_total']:>6d}"),
    ("viol", 5, lambda r: f"{r['violations_total']:>5d}"),
    ("interv/ep", 9, lambda r: f"{r['interventions']:>9.1f}"),
    ("fallback", 8, lambda r: f"{r['fallback_steps_total']:>8d}"),
]


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate policies on fixed seeds, one table per pattern")
    p.add_argument("--policy", default="random,nearest,scan,etd",
                   help="comma list: random, nearest, scan, etd, adversarial[:NAME], PATH.onnx")
    p.add_argument("--traffic", default="all", help=f"all, day, or a comma list of {', '.join(PATTERNS)}")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed (seeds seed..seed+N-1)")
    p.add_argument("--shield", default="off", help="on, off, or both")
    p.add_argument("--n-floors", type=int)
    p.add_argument("--n-elevators", type=int)
    p.add_argument("--config", help="building config TOML")
    p.add_argument("--arrivals", help="replay an arrival log CSV (time_s,origin,destination)")
    p.add_argument("--json", help="write the records to FILE ('-' for stdout)")
    p.set_defaults(run=run)


def building_config(args) -> BuildingConfig:
    config = load_config(args.config) if args.config else BuildingConfig()
    if args.n_floors is not None or args.n_elevators is not None:
        config = config.with_shape(args.n_floors, args.n_elevators)
    return config


def parse_traffic(value: str) -> list[str]:
    if value == "all":
        return list(PATTERNS)
    names = [v.strip() for v in value.split(",") if v.strip()]
    for n in names:
        if n not in PATTERNS and n != "day":
            raise UsageError(f"--traffic: unknown pattern {n!r} (known: all, day, {', '.join(PATTERNS)})")
    if not names:
        raise UsageError("--traffic: no pattern given")
    return names


def parse_shield(value: str) -> list[bool]:
    options = {"on": [True], "off": [False], "both": [False, True]}
    if value not in options:
        raise UsageError(f"--shield: expected on, off or both, got {value!r}")
    return options[value]


def run_eval(config: BuildingConfig, policies: list[str], traffic: list[str], seeds: list[int],
             shields: list[bool], log: dict | None = None, progress=None) -> list[dict]:
    factories = {name: make_policy(name, config) for name in policies}  # fail fast on a bad name
    records = []
    for pattern in traffic:
        for name, factory in factories.items():
            for on in shields:
                make = shielded(factory, config) if on else factory
                agg = evaluate(config, pattern, seeds, make, log)
                record = {"policy": name, "traffic": pattern, "shield": "on" if on else "off",
                          "seed": seeds[0], **agg}
                records.append(record)
                if progress:
                    progress(record)
    return records


def format_table(records: list[dict], pattern: str) -> str:
    rows = [r for r in records if r["traffic"] == pattern]
    if not rows:
        return ""
    head = [h.ljust(w) if i < 2 else h.rjust(w) for i, (h, w, _) in enumerate(COLUMNS)]
    lines = [f"{pattern} ({rows[0]['episodes']} episodes, seeds {rows[0]['seed']}.."
             f"{rows[0]['seed'] + rows[0]['episodes'] - 1})", "  ".join(head)]
    lines += ["  ".join(cell(r) for _, _, cell in COLUMNS) for r in rows]
    return "\n".join(lines)


def run(args) -> int:
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    config = building_config(args)
    policies = [p.strip() for p in args.policy.split(",") if p.strip()]
    if not policies:
        raise UsageError("--policy: no policy given")
    traffic = parse_traffic(args.traffic)
    shields = parse_shield(args.shield)
    log = load_arrival_log(args.arrivals, config) if args.arrivals else None
    if log is not None:
        traffic = ["replay"]  # a replayed log is its own traffic; the pattern name is a label
    try:
        seeds = eval_seeds(args.seed, args.episodes)
    except ValueError as err:
        raise UsageError(f"--seed: {err}") from None
    records = run_eval(config, policies, traffic, seeds, shields, log)
    out = sys.stderr if args.json == "-" else sys.stdout
    if True in shields:  # the shield's promise for this building (liftshield promise --help)
        print(derive_promise(config).summary(), end="\n\n", file=out)
    for pattern in traffic:
        print(format_table(records, pattern), end="\n\n", file=out)
    if args.json:
        text = json.dumps(records, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    return 0
