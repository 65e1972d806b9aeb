"""`liftshield bench controller`: the controller's figures, measured here and now.

1. in-process decision: observation + policy (onnxruntime) + shield, and the same with the wire
   format's decode, checks and encode around it;
2. round trip state -> command over zenoh on loopback: this process runs a lockstep building,
   a separate `liftshield controller` process answers;
3. one controller process driving N building processes at --speed max: missed commands and
   buildings x steps/s;
4. the same while one more building is flooded with garbage at full rate (a separate process):
   the worst p99 round trip of the other buildings, and what the flooded one kept.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..sim.building import Building
from ..sim.config import PATTERNS, BuildingConfig


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "liftshield.cli", *args]


def _kill(procs) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)


def _pcts(seconds: list[float], scale: float = 1e6) -> tuple[float, float]:
    a = np.array(seconds) * scale
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def bench_decision(policy_spec: str, episodes: int) -> dict:
    from ..controller import protocol as P
    from ..controller.policy_source import PolicySource

    config = BuildingConfig()
    source = PolicySource(policy_spec)
    policy, shield = source.make(config)
    decide, full, policy_t, shield_t = [], [], [], []
    dump = config.model_dump(mode="json")
    for k in range(episodes):
        pattern = PATTERNS[k % len(PATTERNS)]
        building = Building(config, pattern)
        state = building.reset(k)
        shield.reset(k)
        for step in range(config.episode_steps):
            raw = json.dumps({"schema_version": 1, "kind": "state", "building_id": "b", "run_id": "r",
                              "seq": step + 1, "episode": k, "seed": k, "deadline_ms": 500.0,
                              "config": dump, "state": P.state_to_payload(state)}).encode()
            t0 = time.perf_counter()
            msg = P.decode_state(raw, "b")
            snap = P.check_state(msg, config)
            t1 = time.perf_counter()
            proposed = policy.decide(snap)
            tp = time.perf_counter()
            targets = shield.decide_with(snap, proposed)
            t2 = time.perf_counter()
            P.encode(P.CommandMsg(building_id="b", run_id="r", seq=msg.seq, targets=targets,
                                  mode=shield.last_decision.mode, model_id=source.model_id))
            t3 = time.perf_counter()
            decide.append(t2 - t1)
            policy_t.append(tp - t1)
            shield_t.append(t2 - tp)
            full.append(t3 - t0)
            building.step(targets)
            state = building.state()
    return {"decisions": len(decide), "decide_us": _pcts(decide), "policy_us": _pcts(policy_t),
            "shield_us": _pcts(shield_t), "with_wire_format_us": _pcts(full)}


def bench_round_trip(policy_spec: str, episodes: int, shield: bool = True) -> dict:
    from ..controller.building_node import BuildingNode, BuildingOptions
    from ..controller.session import free_port, open_session, zenoh_config
    from ..controller.telemetry import make_logger

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    controller = subprocess.Popen(_cli("controller", "--policy", policy_spec, "--connect", endpoint,
                                       "--shield", "on" if shield else "off", "--log-level", "error"),
                                  start_new_session=True)
    try:
        with open_session(zenoh_config(listen=[endpoint])) as session:
            opts = BuildingOptions(building_id="rt", traffic=list(PATTERNS)[:1],
                                   seeds=list(range(episodes)), speed=None, deadline_s=2.0,
                                   wait_controller_s=30.0)
            logger = make_logger("bench", "text", "warning")
            node = BuildingNode(session, BuildingConfig(), opts, logger=logger)
            node.run()
            rts = list(node.round_trips)[BuildingConfig().episode_steps // 10:]  # past warm-up
            missed = sum(node.fallback.values())
    finally:
        _kill([controller])
    return {"round_trips": len(rts), "round_trip_ms": _pcts(rts, 1e3), "missed": missed}


def flood(endpoint: str, key: str, seconds: float) -> None:
    """Garbage on `key` at full rate for `seconds`: half not JSON, half a well-formed state of the
    wrong shape with a sequence number far ahead (it must not push the real state out)."""
    from ..controller import protocol as P
    from ..controller.session import open_session, zenoh_config

    building = Building(BuildingConfig(), "quiet")
    payload = P.state_to_payload(building.reset(0))
    payload["cars"] = payload["cars"][:2]
    shaped = json.dumps({"schema_version": 1, "kind": "state", "building_id": key.split("/")[1],
                         "run_id": "flood", "seq": 10 ** 9, "episode": 0, "seed": 0,
                         "deadline_ms": 500.0, "config": BuildingConfig().model_dump(mode="json"),
                         "state": payload}).encode()
    with open_session(zenoh_config(connect=[endpoint])) as s:
        pub = s.declare_publisher(key)
        until, sent = time.monotonic() + seconds, 0
        while time.monotonic() < until:
            pub.put(b"{garbage" if sent % 2 else shaped)
            sent += 1


def bench_many(policy_spec: str, n: int, steps: int, flooded: bool = False) -> dict:
    from ..controller.session import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tmp = Path(tempfile.mkdtemp(prefix="liftshield-bench-"))
    procs = [subprocess.Popen(_cli("controller", "--policy", policy_spec, "--listen", endpoint,
                                   "--log-level", "error"), start_new_session=True)]
    if flooded:  # building b00 is flooded; the flood outlives the run and is killed after it
        procs.append(subprocess.Popen(
            [sys.executable, "-c", "import sys; from liftshield.bench.controller import flood; "
             "flood(sys.argv[1], 'liftshield/b00/state', 600.0)", endpoint], start_new_session=True))
    try:
        for i in range(n):
            procs.append(subprocess.Popen(
                _cli("building", "--building-id", f"b{i:02d}", "--connect", endpoint, "--speed", "max",
                     "--seed", str(i), "--steps", str(steps), "--traffic", PATTERNS[i % len(PATTERNS)],
                     "--wait-controller", "60", "--quiet", "--log-level", "warning",
                     "--json", str(tmp / f"b{i:02d}.json")),
                start_new_session=True))
        codes = [p.wait(600) for p in procs[2 if flooded else 1:]]
    finally:
        _kill(procs)
    if any(codes):
        raise UsageError(f"bench controller: a building process failed (exit codes {codes})")
    summaries = [json.loads((tmp / f"b{i:02d}.json").read_text())["summary"] for i in range(n)]
    states = sum(s["states"] for s in summaries)
    missed = sum(sum(s["local_fallback"].values()) for s in summaries)
    span = max(s["ended_at"] for s in summaries) - min(s["started_at"] for s in summaries)
    own = [s["states"] / max(s["ended_at"] - s["started_at"], 1e-9) for s in summaries]
    rts = [s["round_trip_ms"]["p99"] for s in summaries]
    out = {"buildings": n, "states": states, "missed": missed, "span_s": span,
           "building_steps_per_s": states / span, "per_building_steps_per_s": float(np.mean(own)),
           "worst_round_trip_p99_ms": max(rts)}
    if flooded:
        others = summaries[1:]
        out |= {"flooded_missed": sum(summaries[0]["local_fallback"].values()),
                "flooded_p99_ms": rts[0],
                "others_missed": sum(sum(s["local_fallback"].values()) for s in others),
                "others_worst_p99_ms": max(rts[1:])}
    return out


def main(argv: list[str]) -> int:
    from ..controller.commands import resolve_policy
    from ..controller.policy_source import default_model

    p = argparse.ArgumentParser(prog="liftshield bench controller", description=__doc__.split("\n")[0])
    p.add_argument("--policy", help="default models/default.onnx (etd when it is absent)")
    p.add_argument("--episodes", type=int, default=4, help="episodes for parts 1 and 2")
    p.add_argument("--buildings", type=int, default=20)
    p.add_argument("--steps", type=int, default=300, help="steps per building in part 3")
    p.add_argument("--json", help="also write the figures to FILE")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.buildings < 1 or args.steps < 1:
        raise UsageError("--episodes, --buildings and --steps must be at least 1")
    spec = args.policy or (str(default_model()) if default_model() else "etd")
    resolve_policy(spec)
    print(f"policy: {spec} under the shield; {os.cpu_count()} CPUs; load average "
          f"{os.getloadavg()[0]:.2f}", flush=True)

    d = bench_decision(spec, args.episodes)
    print(f"in-process decision (observation + policy + shield), {d['decisions']} decisions: "
          f"p50 {d['decide_us'][0]:.0f} us, p99 {d['decide_us'][1]:.0f} us (target p99 < 200 us)")
    print(f"  of which observation + policy: p50 {d['policy_us'][0]:.0f} us, p99 {d['policy_us'][1]:.0f} us;"
          f" shield: p50 {d['shield_us'][0]:.0f} us, p99 {d['shield_us'][1]:.0f} us")
    print(f"  with JSON decode, checks and command encode: p50 {d['with_wire_format_us'][0]:.0f} us, "
          f"p99 {d['with_wire_format_us'][1]:.0f} us", flush=True)

    r = bench_round_trip(spec, args.episodes)
    print(f"round trip state -> command over zenoh loopback (two processes, lockstep), "
          f"{r['round_trips']} steps: p50 {r['round_trip_ms'][0]:.2f} ms, p99 {r['round_trip_ms'][1]:.2f} ms "
          f"(target p99 < 2 ms); missed {r['missed']}", flush=True)

    t = bench_round_trip("scan", args.episodes, shield=False)
    print(f"  the transport alone (scan, shield off: a decision of a few us), {t['round_trips']} steps: "
          f"p50 {t['round_trip_ms'][0]:.2f} ms, p99 {t['round_trip_ms'][1]:.2f} ms; missed {t['missed']}",
          flush=True)

    m = bench_many(spec, args.buildings, args.steps)
    print(f"one controller, {m['buildings']} building processes at --speed max: {m['states']} states, "
          f"{m['missed']} missed commands; {m['buildings']} buildings x "
          f"{m['building_steps_per_s'] / m['buildings']:.1f} steps/s = {m['building_steps_per_s']:.0f} "
          f"building-steps/s over {m['span_s']:.1f} s (worst building p99 round trip "
          f"{m['worst_round_trip_p99_ms']:.1f} ms)")
    if args.buildings < 2:
        f = None
    else:
        f = bench_many(spec, args.buildings, args.steps, flooded=True)
        print(f"the same, building b00 flooded with garbage at full rate: worst p99 round trip of the "
              f"other {f['buildings'] - 1} buildings {f['others_worst_p99_ms']:.1f} ms, their missed "
              f"commands {f['others_missed']}; the flooded building: p99 {f['flooded_p99_ms']:.1f} ms, "
              f"missed {f['flooded_missed']} of {args.steps}")
    if args.json:
        Path(args.json).write_text(json.dumps({"policy": spec, "decision": d, "round_trip": r,
                                               "transport": t, "many": m, "flooded": f},
                                              indent=2) + "\n")
    return 0
