"""`liftshield eval`: every policy on the same seeds, one table per traffic pattern, optional JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .errors import UsageError
from .policies import make_policy, shielded
from .shield import derive_promise
from .shield.promise import judge_waits
from .sim.config import PATTERNS, BuildingConfig, config_digest, load_config
from .sim.evaluate import MAX_DRAIN_S, eval_seeds, evaluate
from .sim.faults import DEFAULT_RANDOM, FaultSchedule, fault_setup
from .sim.traffic import arrival_log_source, load_arrival_log


def _ci(r: dict) -> str:
    return f"{r['avg_wait_ci95_s']:>4.1f}" if r["episodes"] > 1 else " n/a"  # no interval from one


# (header, width, cell): headers of the first two columns align left, the rest right. LEGEND says
# which figures are per-episode means, which the worst episode's and which totals.
COLUMNS = [
    ("policy", 14, lambda r: f"{r['policy']:<14}"),
    ("shield", 6, lambda r: f"{r['shield']:<6}"),
    ("avg wait s", 13, lambda r: f"{r['avg_wait_s']:>6.1f} ± {_ci(r)}"),
    ("p95 s", 6, lambda r: f"{r['p95_wait_s']:>6.1f}"),
    ("max s", 6, lambda r: f"{r['max_wait_s']:>6.1f}"),
    ("to dest s", 9, lambda r: f"{r['time_to_destination_s']:>9.1f}"),
    ("served/spawned", 14, lambda r: f"{r['served']:>6.1f}/{r['spawned']:<7.1f}"),
    ("energy", 7, lambda r: f"{r['energy_floors']:>7.1f}"),
    ("util", 5, lambda r: f"{r['utilisation']:>5.2f}"),
    ("interv/ep", 9, lambda r: f"{r['interventions']:>9.1f}"),
    ("starv tot", 9, lambda r: f"{r['starvation_total']:>9d}"),
    ("viol tot", 8, lambda r: f"{r['violations_total']:>8d}"),
    ("fallback steps tot", 18, lambda r: f"{r['fallback_steps_total']:>18d}"),
]
# With faults (--faults, or random fault rates in the config): the ledger's fates and the
# promise as it stood (shield/promise.py judge_waits), shown, never folded into the other figures.
FAULT_COLUMNS = [
    ("down s/ep", 9, lambda r: f"{r['car_down_s']:>9.1f}"),
    ("recall s/ep", 11, lambda r: f"{r['recall_s']:>11.1f}"),
    ("refused tot", 11, lambda r: f"{r['refused_total']:>11d}"),
    ("evac tot", 8, lambda r: f"{r['evacuated_total']:>8d}"),
    ("over promise tot", 16, lambda r: f"{r['over_promise_total']:>16d}"),
    ("suspended tot", 13, lambda r: f"{r['suspended_total']:>13d}"),
]
FAULT_LEGEND = ("faults: down (car-seconds not in normal service) and recall (seconds of fire recall) per\n"
                "  episode; totals: refused (hall calls a recall cancelled), evac (riders put out at a floor\n"
                "  not theirs), over promise (waits beyond the bound standing during them: 'liftshield\n"
                "  promise', k of n cars in service), suspended (waits that overlapped a fire recall or no\n"
                "  car in service: not judged)")
LEGEND = ("per-episode means: avg wait (± 95% CI over episodes), p95, to dest (arrival to alighting,\n"
          "  every passenger), served (delivered by the episode's end)/spawned, energy (floors), util,\n"
          "  interv/ep; worst episode: max; totals over all episodes: starv (waits > 60 s), viol (> 120 s),\n"
          "  fallback steps")


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate policies on fixed seeds, one table per pattern")
    p.add_argument("--policy", default="random,nearest,scan,etd",
                   help="comma list: random, nearest, scan, etd, adversarial[:NAME], PATH.onnx")
    p.add_argument("--traffic", help=f"all (default), day (one full day profile per episode), "
                                     f"or a comma list of {', '.join(PATTERNS)}")
    p.add_argument("--episodes", type=int, help="episodes per policy (default 50; a replay runs 1)")
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed (seeds seed..seed+N-1)")
    p.add_argument("--shield", default="off", help="on, off, or both")
    p.add_argument("--n-floors", type=int)
    p.add_argument("--n-elevators", type=int)
    p.add_argument("--config", help="building config TOML")
    p.add_argument("--arrivals", help="replay an arrival log CSV (time_s,origin,destination) instead "
                                      "of a pattern; every row must lie inside the episode")
    p.add_argument("--json", help="write the records to FILE ('-' for stdout)")
    p.add_argument("--censored", action="store_true",
                   help="no drain: waits cut at the episode end (as the building node measures them)")
    p.add_argument("--faults", help="car faults: a scenario JSON file (docs/model.md, 'Service modes "
                   "and faults') or 'random' (the config's [faults] rates, else "
                   f"{DEFAULT_RANDOM.per_car_hour:g} failures per car-hour, repaired in "
                   f"{DEFAULT_RANDOM.mean_repair_s:g} s on average)")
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


def day_steps(config: BuildingConfig) -> int:
    return sum(phase.steps for phase in config.traffic.day)


def traffic_source(config: BuildingConfig, pattern: str) -> str:
    if pattern == "day":
        phases = ", ".join(f"{p.pattern} {p.steps}" for p in config.traffic.day)
        return f"day profile, one full day per episode ({day_steps(config)} steps: {phases})"
    return f"pattern {pattern} ({config.traffic.rate(pattern):g} arrivals/step)"


# Keys an eval record has beyond the aggregate figures (the building node's records lack them).
RECORD_META = ("n_floors", "n_elevators", "config_digest", "config_source", "building_config",
               "traffic_source", "episode_steps", "uncensored")


def provenance(config: BuildingConfig, config_source: str = "built-in defaults") -> dict:
    """What every record says about where it came from: shape, config (digest and all) and source."""
    return {"n_floors": config.n_floors, "n_elevators": config.n_elevators,
            "config_digest": config_digest(config), "config_source": config_source,
            "building_config": config.model_dump(mode="json")}


def run_eval(config: BuildingConfig, policies: list[str], traffic: list[str], seeds: list[int],
             shields: list[bool], log: dict | None = None, progress=None,
             drain: bool = True, config_source: str = "built-in defaults",
             log_source: str | None = None, faults: FaultSchedule | None = None,
             faults_source: str = "") -> list[dict]:
    """One record per (pattern, policy, shield). `drain=False` cuts waits at the episode end, to
    compare with a loop that cannot drain (the building node over zenoh). A `day` episode runs
    one full day profile, whatever episode_steps says."""
    factories = {name: make_policy(name, config) for name in policies}  # fail fast on a bad name
    meta = provenance(config, config_source)
    faulted = faults is not None or config.faults.per_car_hour > 0
    promise = derive_promise(config)
    judge = (lambda b: judge_waits(b, promise)) if faulted else None
    records = []
    for pattern in traffic:
        steps = day_steps(config) if pattern == "day" and log is None else config.episode_steps
        source = (log_source or "arrival log") if log is not None else traffic_source(config, pattern)
        for name, factory in factories.items():
            for on in shields:
                make = shielded(factory, config) if on else factory
                agg = evaluate(config, pattern, seeds, make, log, drain, steps, faults, judge)
                record = {"policy": name, "traffic": pattern, "shield": "on" if on else "off",
                          "seed": seeds[0], **meta, "traffic_source": source,
                          "episode_steps": steps, **agg}
                if faulted:
                    record["faults"] = faults_source or "random (config)"
                records.append(record)
                if progress:
                    progress(record)
    return records


def format_table(records: list[dict], pattern: str) -> str:
    rows = [r for r in records if r["traffic"] == pattern]
    if not rows:
        return ""
    r0 = rows[0]
    # The first line keeps its old prefix (scripts read it); what ran follows it.
    title = f"{pattern} ({r0['episodes']} episodes, seeds {r0['seed']}..{r0['seed'] + r0['episodes'] - 1})"
    if "n_floors" in r0:
        title += (f": {r0['n_floors']} floors x {r0['n_elevators']} cars, config {r0['config_digest']} "
                  f"({r0['config_source']})")
    if "traffic_source" in r0:
        title += f"; traffic: {r0['traffic_source']}"
    faulted = bool(r0.get("faults"))
    if faulted:
        title += f"; faults: {r0['faults']}"
    pw = max(14, *(len(r["policy"]) for r in rows))  # a long name (a path, an adversary) fits
    columns = [("policy", pw, lambda r: f"{r['policy']:<{pw}}"), *COLUMNS[1:],
               *(FAULT_COLUMNS if faulted else [])]
    head = [h.ljust(w) if i < 2 else h.rjust(w) for i, (h, w, _) in enumerate(columns)]
    lines = [title, "  ".join(head)]
    lines += ["  ".join(cell(r) for _, _, cell in columns) for r in rows]
    lines += [LEGEND, *([FAULT_LEGEND] if faulted else []), drain_note(rows)]
    return "\n".join(lines)


def drain_note(rows: list[dict]) -> str:
    """The line that says whether the waits are complete (or how many are not)."""
    if not all("censored_total" in r for r in rows):
        return "waits as recorded (these records carry no drain information)"
    censored = sum(r["censored_total"] for r in rows)
    undelivered = sum(r.get("undelivered_total", 0) for r in rows)
    if not all(r.get("uncensored") for r in rows):
        return (f"waits censored at the episode end: {censored} passengers still waiting count with "
                f"their wait so far, {undelivered} not delivered with their time so far")
    longest = max(r["drain_steps_max"] for r in rows)
    note = (f"waits uncensored: each episode ran on past its end, no new arrivals, until all its "
            f"passengers were delivered (longest drain {longest} steps)")
    if undelivered:
        note += (f"; at the {MAX_DRAIN_S:.0f} s drain bound {censored} passengers were still waiting "
                 f"and {undelivered} not delivered: they count with their time so far (violations "
                 "exact, max/p95/avg/to dest lower bounds)")
    return note


def run(args) -> int:
    config = building_config(args)
    policies = [p.strip() for p in args.policy.split(",") if p.strip()]
    if not policies:
        raise UsageError("--policy: no policy given")
    shields = parse_shield(args.shield)
    log, log_source = None, None
    if args.arrivals:
        if args.traffic is not None:
            raise UsageError("--traffic and --arrivals exclude each other: a replayed log is its own "
                             "traffic")
        if args.episodes is not None and args.episodes != 1:
            raise UsageError(f"--episodes {args.episodes} with --arrivals: a replayed log is the same "
                             "passengers every time, so a replay is one episode")
        log = load_arrival_log(args.arrivals, config)
        log_source = arrival_log_source(args.arrivals, log, config)
        traffic, episodes = ["replay"], 1
    else:
        traffic, episodes = parse_traffic(args.traffic or "all"), 50 if args.episodes is None else args.episodes
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    try:
        seeds = eval_seeds(args.seed, episodes)
    except ValueError as err:
        raise UsageError(f"--seed: {err}") from None
    config, faults, faults_source = fault_setup(args.faults, config)
    config_source = args.config or "built-in defaults"
    if args.n_floors is not None or args.n_elevators is not None:
        config_source += " with --n-floors/--n-elevators"
    records = run_eval(config, policies, traffic, seeds, shields, log, drain=not args.censored,
                       config_source=config_source, log_source=log_source, faults=faults,
                       faults_source=faults_source)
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
