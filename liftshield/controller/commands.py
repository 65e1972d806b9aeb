"""`liftshield building`, `liftshield controller`, `liftshield status` and `liftshield demo`."""

from __future__ import annotations

import json
import logging
import signal
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import UsageError
from ..sim.config import PATTERNS, BuildingConfig, load_config
from ..sim.evaluate import eval_seeds
from ..sim.faults import fault_setup
from ..sim.traffic import load_arrival_log
from .protocol import check_building_id, check_controller_id

# zenoh, prometheus-client and onnxruntime load only when a command of this module runs.


def register(sub) -> None:
    b = sub.add_parser("building", help="run the simulated building as a zenoh peer")
    b.add_argument("--building-id", default="b1")
    b.add_argument("--traffic", default="morning_rush",
                   help=f"all, or a comma list of {', '.join(PATTERNS)}, day")
    b.add_argument("--scenario", choices=["day"], help="the day profile (same as --traffic day)")
    b.add_argument("--seed", type=int, default=0, help="first seed (episodes use seed..seed+N-1)")
    b.add_argument("--episodes", type=int, default=1, help="episodes per traffic pattern")
    b.add_argument("--steps", type=int, help="steps per episode (default: the config's, 300)")
    b.add_argument("--speed", default="1", help="times real time (2 s a step at 1), or 'max' (lockstep)")
    b.add_argument("--deadline-ms", type=float,
                   help="wait this long for each command (default 500, or 80%% of the step period)")
    b.add_argument("--wait-controller", type=float, default=10.0, metavar="S",
                   help="the first state waits this long for a controller (0: do not wait)")
    b.add_argument("--config", help="building config TOML")
    b.add_argument("--arrivals", help="replay an arrival log CSV (time_s,origin,destination)")
    b.add_argument("--faults", help="car faults: a scenario JSON file, or 'random' (as `eval --faults`)")
    b.add_argument("--progress-every", type=int, default=50, metavar="STEPS")
    b.add_argument("--quiet", action="store_true", help="no progress lines on stdout")
    b.add_argument("--no-table", action="store_true", help="no metrics table at the end")
    b.add_argument("--json", help="write the per-pattern records (as `eval --json`) to FILE")
    b.add_argument("--drain", action="store_true",
                   help="after each episode, keep serving (no new arrivals, lockstep) until its "
                        "passengers are delivered: uncensored waits, as `liftshield eval`")
    _common(b)
    b.set_defaults(run=run_building)

    c = sub.add_parser("controller", help="serve buildings over zenoh: policy + shield")
    c.add_argument("--policy", help="PATH.onnx (default models/default.onnx), or etd, nearest, scan")
    c.add_argument("--shield", default="on", choices=["on", "off"])
    c.add_argument("--buildings", default="*",
                   help="comma list of building ids to serve, or '*' for any that appears")
    c.add_argument("--config", help="building config TOML the model is checked against at start")
    c.add_argument("--allow-unverified", action="store_true",
                   help="serve an ONNX model that has no manifest (never for a deployment)")
    c.add_argument("--max-buildings", type=int, default=256)
    c.add_argument("--building-idle-s", type=float, default=30.0, metavar="S",
                   help="forget a building (free its slot, memory and token) after S s without "
                        "a valid state")
    c.add_argument("--controller-id", help="this controller's name in the building's lease "
                                           "(default HOST-PID)")
    c.add_argument("--standby", action="store_true",
                   help="expect another controller to hold the buildings: stand by without "
                        "warnings, take over when its lease ends (any second controller does)")
    c.add_argument("--run-for", type=float, metavar="S", help="exit after S seconds (tests)")
    _common(c)
    c.set_defaults(run=run_controller)

    s = sub.add_parser("status", help="ask the controller of running buildings for its status")
    s.add_argument("--building", default="*", help="building id, or '*' for every one served")
    s.add_argument("--timeout", type=float, default=2.0, metavar="S")
    _endpoints(s)
    s.set_defaults(run=run_status)

    d = sub.add_parser("demo", help="building + controller as two processes over zenoh, then "
                                    "the comparison table")
    d.add_argument("--policy", help="what the controller runs (default models/default.onnx)")
    d.add_argument("--traffic", default="all", help=f"all, or a comma list of {', '.join(PATTERNS)}")
    d.add_argument("--scenario", choices=["day"], help="run the day profile instead")
    d.add_argument("--episodes", type=int, default=5, help="episodes per pattern")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--speed", default="max")
    d.add_argument("--no-dashboard", dest="dashboard", action="store_false",
                   help="do not start the dashboard beside the two services")
    d.add_argument("--dashboard-port", type=int, help="the dashboard's port (default: a free one)")
    d.add_argument("--linger", type=float, default=0.0, metavar="S",
                   help="keep the dashboard up S seconds after the run (the page stays readable)")
    d.set_defaults(run=run_demo)


def _endpoints(p) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 config, e.g. liftshield/deploy/zenoh/site-client.json5")


def _common(p) -> None:
    _endpoints(p)
    p.add_argument("--metrics-port", type=int, help="serve Prometheus metrics on PORT")
    p.add_argument("--metrics-addr", default="127.0.0.1",
                   help="address the metrics server binds (0.0.0.0 for a scraper on another host)")
    p.add_argument("--log-format", default="text", choices=["text", "json"])
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def parse_speed(value: str) -> float | None:
    if value == "max":
        return None
    try:
        speed = float(value)
    except ValueError:
        raise UsageError(f"--speed: expected a number or 'max', got {value!r}") from None
    if not speed > 0 or speed == float("inf"):
        raise UsageError(f"--speed must be a positive number or 'max', got {value!r}")
    return speed


def parse_traffic(value: str, scenario: str | None) -> list[str]:
    from ..evaluation import parse_traffic as parse_patterns  # one rule for every command

    return [scenario] if scenario else parse_patterns(value)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


@contextmanager
def sigterm_as_interrupt():
    """SIGTERM stops like Ctrl-C: sessions close, tokens vanish at once, not at lease expiry.
    The previous handler comes back afterwards (the CLI also runs inside tests)."""
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_building(args) -> int:
    from . import session as zs
    from .building_node import BuildingNode, BuildingOptions
    from .telemetry import BuildingMetrics, log, make_logger, serve

    config = load_config(args.config) if args.config else BuildingConfig()
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be at least 1, got {args.steps}")
    if args.deadline_ms is not None and not args.deadline_ms > 0:
        raise UsageError(f"--deadline-ms must be positive, got {args.deadline_ms}")
    if args.wait_controller < 0:
        raise UsageError(f"--wait-controller must be 0 or more, got {args.wait_controller}")
    if args.progress_every < 1:
        raise UsageError(f"--progress-every must be at least 1, got {args.progress_every}")
    try:
        seeds = eval_seeds(args.seed, args.episodes)
        building_id = check_building_id(args.building_id)
    except ValueError as err:
        raise UsageError(str(err)) from None
    arrivals = load_arrival_log(args.arrivals, config) if args.arrivals else None
    config, faults, _ = fault_setup(getattr(args, "faults", None), config)
    traffic = ["morning_rush"] if arrivals else parse_traffic(args.traffic, args.scenario)
    opts = BuildingOptions(building_id=building_id, traffic=traffic, seeds=seeds, steps=args.steps,
                           speed=parse_speed(args.speed),
                           deadline_s=None if args.deadline_ms is None else args.deadline_ms / 1e3,
                           wait_controller_s=args.wait_controller,
                           progress_every=args.progress_every, log=arrivals, drain=args.drain)
    logger = make_logger("building", args.log_format, args.log_level)
    metrics = BuildingMetrics()
    conf = zs.from_args(args)
    serve(metrics.registry, args.metrics_port, args.metrics_addr)
    progress = None if args.quiet else _print_progress
    with sigterm_as_interrupt(), zs.open_session(conf, logger) as session:
        node = BuildingNode(session, config, opts, metrics, logger, progress, faults)
        try:
            records = node.run()
        finally:
            summary = node.summary()
            log(logger, logging.INFO, "building done", **summary)
    if arrivals:  # the log replaced the pattern's arrivals (as `liftshield eval --arrivals`)
        traffic = ["replay"]
        for r in records:
            r["traffic"] = "replay"
    if args.json:
        Path(args.json).write_text(json.dumps({"records": records, "summary": summary}, indent=2) + "\n")
    if not (args.quiet or args.no_table):
        from ..evaluation import format_table

        for pattern in traffic:
            print(format_table(records, pattern), end="\n\n", flush=True)
    return 0


def _print_progress(msg, steps: int) -> None:
    f = msg.figures
    if msg.final:
        e = f["episode"]
        print(f"[{msg.building_id}] {msg.traffic:<12} seed {msg.seed:<3} done: avg wait "
              f"{e['avg_wait_s']:5.1f} s  max {e['max_wait_s']:5.1f} s  served {e['served']}/"
              f"{e['spawned']}  interventions {e['interventions']}  commands {f['commands_applied']}"
              f"  local steps {f['local_fallback_steps']}", flush=True)
    else:
        print(f"[{msg.building_id}] {msg.traffic:<12} seed {msg.seed:<3} step {msg.step:>4}/{steps}"
              f"  waiting {f['waiting']:>3}  served {f['served']:>4}/{f['spawned']:<4} wait avg "
              f"{f['avg_wait_s']:5.1f} p95 {f['p95_wait_s']:5.1f} max {f['max_wait_s']:5.1f} s",
              flush=True)


def resolve_policy(spec: str | None) -> str:
    from .policy_source import default_model

    if spec:
        return spec
    model = default_model()
    if model is None:
        raise UsageError("no model at models/default.onnx: pass --policy PATH.onnx "
                         "(or etd, nearest, scan)")
    return str(model)


def run_controller(args, attach=None) -> int:
    """`attach(node, source, logger)`, when given (deploy/commands.py: `--registry`), is called
    once the node exists and returns an object with close(), called on the way out."""
    from . import session as zs
    from .controller_node import ControllerNode
    from .policy_source import PolicySource
    from .telemetry import ControllerMetrics, log, make_logger, serve

    config = load_config(args.config) if args.config else BuildingConfig()
    source = PolicySource(resolve_policy(args.policy), shield=args.shield == "on",
                          allow_unverified=args.allow_unverified, config=config)
    source.check(config)  # a missing, corrupt, unverified or mismatched model: refuse now, in one line
    ids = None if args.buildings.strip() == "*" else [b.strip() for b in args.buildings.split(",")
                                                       if b.strip()]
    try:
        for b in ids or []:
            check_building_id(b)
    except ValueError as err:
        raise UsageError(f"--buildings: {err}") from None
    if args.max_buildings < 1:
        raise UsageError(f"--max-buildings must be at least 1, got {args.max_buildings}")
    if not 0 < args.building_idle_s <= 86_400:
        raise UsageError(f"--building-idle-s must lie in (0, 86400], got {args.building_idle_s}")
    if args.controller_id is not None:
        try:
            check_controller_id(args.controller_id)
        except ValueError as err:
            raise UsageError(f"--controller-id: {err}") from None
    logger = make_logger("controller", args.log_format, args.log_level)
    metrics = ControllerMetrics()
    conf = zs.from_args(args)
    serve(metrics.registry, args.metrics_port, args.metrics_addr)
    with sigterm_as_interrupt(), zs.open_session(conf, logger) as session:
        node = ControllerNode(session, source, ids, metrics, logger, args.max_buildings,
                              idle_s=args.building_idle_s, controller_id=args.controller_id,
                              standby=args.standby)
        attached = attach(node, source, logger) if attach is not None else None
        log(logger, logging.INFO if source.verified else logging.WARNING, "controller ready",
            model_id=source.model_id, policy=source.spec, verified=source.verified,
            shield=source.shield, buildings=args.buildings, controller_id=node.id,
            standby=args.standby)
        try:
            node.serve(None if args.run_for is None else time.monotonic() + args.run_for)
        except KeyboardInterrupt:
            pass
        finally:
            if attached is not None:
                attached.close()
        log(logger, logging.INFO, "controller stopping", buildings=len(node.buildings),
            rejected=dict(node.rejected), dropped=node.dropped)
    return 0


def run_status(args) -> int:
    """One JSON line per building a controller answers for; exit 1 when none answers."""
    import sys

    from . import protocol as P
    from . import session as zs

    if args.building != "*":
        try:
            check_building_id(args.building)
        except ValueError as err:
            raise UsageError(f"--building: {err}") from None
    if not 0 < args.timeout <= 60:
        raise UsageError(f"--timeout must lie in (0, 60] seconds, got {args.timeout}")
    if not (args.connect or args.zenoh_config):
        raise UsageError("status: pass --connect ENDPOINT (or --zenoh-config FILE)")
    # A client, whatever mode the file names: a peer does not forward another peer's query
    # (peer_to_peer routing), so in the documented peer setup (the building listens, the
    # controller connects) a peer `status` on the building's endpoint never reached the
    # controller; a peer routes for its clients.
    with zs.open_session(zs.from_args(args, mode="client")) as session:
        time.sleep(min(0.2, args.timeout / 4))  # let the link and its declarations settle
        replies = session.get(P.key(args.building, P.STATUS), timeout=args.timeout)
        answered = 0
        for reply in replies:
            if reply.ok is not None:
                print(reply.ok.payload.to_bytes().decode(), flush=True)
                answered += 1
    if not answered:
        print(f"liftshield: no controller answered for building {args.building!r}", file=sys.stderr)
        return 1
    return 0


def run_demo(args) -> int:
    from .demo import run

    return run(args)
