"""`liftshield demo`: a building and a controller as two OS processes over embedded peer-mode zenoh
on loopback, every traffic pattern in lockstep, then the metrics table beside the same seeds run
in-process under ETD and nearest-car. Needs only the runtime install (no torch, no pytest)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..errors import UsageError
from ..evaluation import format_table, run_eval
from ..sim.config import BuildingConfig
from ..sim.evaluate import eval_seeds
from .commands import parse_speed, parse_traffic, sigterm_as_interrupt
from .policy_source import default_model
from .session import free_port

BUILDING_ID = "demo"
BASELINES = ["etd", "nearest"]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "liftshield.cli", *args]


def _stop(proc: subprocess.Popen | None, timeout: float = 5.0) -> None:
    """SIGTERM the child's process group, SIGKILL it if it lingers."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout)
    except ProcessLookupError:
        pass


def run(args) -> int:
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if not 0 <= args.linger <= 86_400:
        raise UsageError(f"--linger must lie in 0..86400 seconds, got {args.linger}")
    if args.dashboard_port is not None and not 0 < args.dashboard_port < 65536:
        raise UsageError(f"--dashboard-port must lie in 1..65535, got {args.dashboard_port}")
    traffic = parse_traffic(args.traffic, args.scenario)
    parse_speed(args.speed)
    try:
        seeds = eval_seeds(args.seed, args.episodes)
    except ValueError as err:
        raise UsageError(f"--seed: {err}") from None
    policy = args.policy
    if policy is None:
        model = default_model()
        policy = str(model) if model else "etd"
        if model is None:
            print("note: no models/default.onnx in this checkout; the controller runs ETD under the shield")
    config = BuildingConfig()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    tmp = Path(tempfile.mkdtemp(prefix="liftshield-demo-"))
    out = tmp / "building.json"
    print(f"controller: {policy} under the shield, building '{BUILDING_ID}', zenoh peer {endpoint}")
    print(f"traffic: {', '.join(traffic)}; {len(seeds)} episodes each (seeds {seeds[0]}..{seeds[-1]}), "
          f"speed {args.speed}\n", flush=True)
    controller = building = dashboard = None
    started = time.monotonic()
    try:
        # SIGTERM raises KeyboardInterrupt so that `finally` stops the children.
        with sigterm_as_interrupt(), open(tmp / "controller.log", "w") as clog, \
                open(tmp / "dashboard.log", "w") as dlog:
            if args.dashboard:  # read-only: it subscribes and asks for status, never publishes
                dport = args.dashboard_port or free_port()
                dashboard = subprocess.Popen(
                    _cli("dashboard", "--connect", endpoint, "--port", str(dport),
                         "--log-level", "warning"),
                    stdout=dlog, stderr=dlog, start_new_session=True)
                print(f"dashboard: http://127.0.0.1:{dport}/ (the live page, while the demo "
                      f"runs; 'Try it' races policies in-process)\n", flush=True)
            # The building listens and the controller connects: a restarted controller simply
            # connects again (docs/operations.md).
            building = subprocess.Popen(
                _cli("building", "--building-id", BUILDING_ID, "--listen", endpoint,
                     "--traffic", ",".join(traffic), "--episodes", str(len(seeds)),
                     "--seed", str(seeds[0]), "--speed", args.speed,
                     "--wait-controller", "30", "--deadline-ms", "2000",
                     "--progress-every", "100", "--no-table", "--log-level", "warning",
                     "--json", str(out)),
                stdout=subprocess.PIPE, text=True, start_new_session=True)
            controller = subprocess.Popen(
                _cli("controller", "--policy", policy, "--buildings", BUILDING_ID,
                     "--connect", endpoint, "--log-level", "warning"),
                stdout=clog, stderr=clog, start_new_session=True)
            for line in building.stdout:  # live progress from the building process
                print("  " + line, end="", flush=True)
            rc = building.wait()
            if dashboard is not None and args.linger > 0:
                print(f"\nthe dashboard stays up {args.linger:g} s more (Ctrl-C to stop)", flush=True)
                time.sleep(args.linger)
        over_wire = time.monotonic() - started
        if controller.poll() is not None:
            print(f"the controller exited early (code {controller.returncode}):\n"
                  f"{(tmp / 'controller.log').read_text()[-2000:]}", file=sys.stderr)
            return 1
    finally:
        _stop(building)
        _stop(controller)
        _stop(dashboard)
    if rc != 0 or not out.is_file():
        print(f"the building exited with code {rc}; logs in {tmp}", file=sys.stderr)
        return 1
    result = json.loads(out.read_text())
    records, summary = result["records"], result["summary"]
    for r in records:  # the model id is a hash: name the row by the file, as the in-process one
        r["policy"] = f"zenoh:{Path(policy).stem}"
    t0 = time.monotonic()
    # The same composition in-process (the controller's shield, then the building gateway's: the
    # wire must change nothing), censored as the building's run is, then the baselines.
    same = deployed_in_process(config, policy, traffic, seeds)
    baselines = same + run_eval(config, BASELINES, traffic, seeds, [False], drain=False)
    in_process = time.monotonic() - t0
    print()
    for pattern in traffic:
        print(format_table(records + baselines, pattern), end="\n\n")
    rt = summary["round_trip_ms"]
    local = sum(summary["local_fallback"].values())
    conserved = all(r["conserved"] for r in records)
    print(f"over zenoh: {summary['commands_applied']}/{summary['states']} commands applied, "
          f"{local} steps under local control, {sum(summary['rejected'].values())} rejected; "
          f"round trip p50 {rt['p50']:.2f} ms, p99 {rt['p99']:.2f} ms; {over_wire:.1f} s "
          f"(baselines in-process {in_process:.1f} s)")
    gw = summary.get("gateway", {})
    equal = all(_same(z, p) for z, p in zip(records, same))
    print(f"gateway shield at the building: {gw.get('gateway_repaired_commands', 0)} of "
          f"{gw.get('gateway_commands', 0)} commands repaired, {gw.get('gateway_local_steps', 0)} "
          f"steps served by its fallback")
    print(f"zenoh run == in-process run (controller shield, then the gateway's): {equal}")
    print(f"every passenger accounted for (spawned = waiting + riding + delivered): {conserved}")
    return 0 if conserved and equal else 1


def deployed_in_process(config: BuildingConfig, policy: str, traffic: list[str],
                        seeds: list[int]) -> list[dict]:
    """What the building applies over zenoh, in one process: the policy under the controller's
    shield, then the gateway's shield (gateway.Deployed)."""
    from ..policies import make_policy
    from ..shield import ShieldedDispatcher
    from ..sim.evaluate import evaluate
    from .gateway import Deployed

    factory = make_policy(policy, config)
    make = lambda: Deployed(ShieldedDispatcher(factory(), config), config)  # noqa: E731
    return [{"policy": f"proc:{Path(policy).stem}", "traffic": pattern, "shield": "on",
             "seed": seeds[0], **evaluate(config, pattern, seeds, make, drain=False)}
            for pattern in traffic]


def _same(zenoh_record: dict, in_process: dict) -> bool:
    """Every figure the in-process record holds, equal over the wire (names aside)."""
    return all(zenoh_record.get(k) == v for k, v in in_process.items() if k != "policy")
