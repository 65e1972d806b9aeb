"""Issue 10 item 3, attacked against the real services on loopback: floods, oversized payloads,
huge counts, forged building ids, config churn. Each test shows the attack fail and prints its
figure (`ATTACK ...`, see tests/attack_harness.py)."""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import time

import pytest

from liftshield.controller.session import free_port
from liftshield.sim.config import BuildingConfig

from tests.attack_harness import (grant, MODEL, BuildingThread, attacker, controller, crowded, metric,
                                  missed, report, rss_mb, run_building, session, state_payload,
                                  status)


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_port()}"


def test_a_garbage_flood_does_not_push_real_states_out(endpoint):
    """A running building (60 steps at 10x real time), then garbage on its state key at full rate
    from another process: main lost 30 of 60 steps to it."""
    port = free_port()
    with controller(endpoint, "--policy", str(MODEL), "--metrics-port", str(port),
                    "--log-level", "warning") as proc:
        t = BuildingThread(endpoint, "b1", 60, speed=10.0)
        t.start()
        time.sleep(1.0)
        with attacker(endpoint, "flood", "liftshield/b1/state", 30.0):
            t.join(60)
            with session(endpoint) as s:
                st = status(s, "b1", timeout=10.0).get("b1", {})
            rejected = metric(port, "liftshield_controller_rejected_total")
            suppressed = metric(port, "liftshield_controller_suppressed_total")
        assert proc.poll() is None
        lines = proc.log.read_text().count("state rejected")
    summary = t.summary
    lost = missed(summary)
    report("garbage_flood", real_steps=summary["states"], lost=lost,
           rejected=st.get("rejected"), superseded=st.get("superseded"), log_lines=lines,
           prometheus_rejected=rejected, prometheus_suppressed=suppressed)
    assert summary["states"] == 60 and summary["commands_applied"] + lost == 60
    assert lost <= 6, summary["local_fallback"]  # bounded even on a loaded 2-core machine
    assert sum(st["rejected"].values()) > 100  # the flood reached the controller and was counted
    assert rejected >= sum(st["rejected"].values()) and suppressed > 0.9 * rejected
    assert lines < 100  # rate-limited: a few lines a second per reason, not one per message


def test_oversized_payloads_are_refused_before_parsing(endpoint):
    with controller(endpoint, "--policy", str(MODEL)) as proc:
        with session(endpoint) as s:  # let it load the model and settle
            time.sleep(1.0)
        base = rss_mb(proc.pid)
        peak = base
        with attacker(endpoint, "flood", "liftshield/b1/state", 30.0, "big"):
            time.sleep(1.0)
            t = BuildingThread(endpoint, "b1", 20, speed=10.0)  # 4 s of real time
            t.start()
            while t.is_alive():
                peak = max(peak, rss_mb(proc.pid))
                time.sleep(0.05)
        after = rss_mb(proc.pid)
        with session(endpoint) as s:
            st = status(s, "b1")["b1"]
    report("oversized_8MB", rss_base_mb=round(base), rss_peak_mb=round(peak),
           rss_after_mb=round(after), oversized=st["rejected"].get("oversized", 0),
           real_lost=missed(t.summary))
    assert st["rejected"].get("oversized", 0) > 10
    assert after - base < 100, (base, peak, after)
    assert missed(t.summary) <= 2


HUGE = {
    "waiting_300k": crowded(10, 300_000),
    "step_10e400": dict(step=10 ** 400),
}


def test_huge_counts_are_refused_and_stall_nobody(endpoint):
    """One valid-looking state per attack on a third building id, while two real buildings run."""
    big = BuildingConfig().model_dump(mode="json") | {"capacity": 10 ** 8}
    with controller(endpoint, "--policy", str(MODEL)) as proc:
        # 40 steps at 10x real time (8 s): running before, during and after the attack
        a, b = (BuildingThread(endpoint, f"real{i}", 40, speed=10.0) for i in (1, 2))
        a.start(), b.start()
        with session(endpoint) as s:
            time.sleep(1.5)
            base = rss_mb(proc.pid)
            pub = s.declare_publisher("liftshield/x9/state")
            time.sleep(0.3)
            seq = 0
            payloads = [state_payload("x9", seq=(seq := seq + 1), **v) for v in HUGE.values()]
            raw = json.loads(state_payload("x9", seq=len(payloads) + 1))
            raw["config"] = big
            raw["state"]["capacity"] = 10 ** 8
            raw["state"]["cars"][0]["load"] = 10 ** 8
            if not os.environ.get("LIFTSHIELD_ATTACK_NO_OOM"):  # main: 24 GB and the OOM killer
                payloads.append(json.dumps(raw).encode())
            for p in payloads:
                pub.put(p)
                time.sleep(0.2)
            a.join(60), b.join(60)
            after = rss_mb(proc.pid)
            st = status(s, timeout=30.0).get("real1", {})  # an older build may still be stalled
    counts = st.get("rejected_all_buildings", {})
    report("huge_counts", real_lost=[missed(a.summary), missed(b.summary)],
           rss_growth_mb=round(after - base), out_of_range=counts.get("out_of_range", 0),
           internal_errors=st.get("internal_errors"))
    assert counts.get("out_of_range", 0) == len(payloads) and st["internal_errors"] == 0
    assert missed(a.summary) <= 2 and missed(b.summary) <= 2
    assert after - base < 50


def _at_the_bounds(state, config, k: int):
    from liftshield.sim import limits as L

    nf = config.n_floors
    cars = tuple(dataclasses.replace(c, load=config.capacity, car_calls=(True,) * nf)
                 for c in state.cars)
    reg = tuple(L.MAX_ARRIVALS_PER_FLOOR_STEP * k for _ in range(nf))
    return dataclasses.replace(
        state, step=state.step + k, time_s=(state.step + k) * config.step_s, cars=cars,
        waiting=(L.MAX_WAITING_PER_FLOOR,) * nf, hall_up=(True,) * (nf - 1) + (False,),
        hall_down=(False,) + (True,) * (nf - 1), wait_up=(100.0,) * nf, wait_down=(100.0,) * nf,
        registered_up=reg, registered_down=reg)


def test_a_decision_at_the_bounds_costs_what_the_shape_allows():
    """Every count at its bound, every car full, arrivals at the fastest rate: the decision of the
    default building stays well inside its 500 ms deadline (it was 9.2 s at 300,000 waiting)."""
    from liftshield.controller.policy_source import PolicySource
    from liftshield.sim.building import Building

    config = BuildingConfig()
    policy, shield = PolicySource(str(MODEL), config=config).make(config)
    b = Building(config, "morning_rush")
    s = b.reset(1)
    for _ in range(5):
        b.step(shield.decide_with(s, policy.decide(s)))
        s = b.state()
    worst = worst_wall = 0.0
    for k in range(70):  # long enough for the shield's rate window to fill
        st = _at_the_bounds(s, config, k)
        gc.collect()  # the collector's pass over earlier tests' garbage is not the state's cost
        gc.disable()
        try:
            t0, c0 = time.perf_counter(), time.thread_time()
            shield.decide_with(st, policy.decide(st))
            worst = max(worst, time.thread_time() - c0)  # CPU: what the state costs, not the machine
            worst_wall = max(worst_wall, time.perf_counter() - t0)
        finally:
            gc.enable()
    report("decision_at_bounds", building="10x3", worst_cpu_ms=round(worst * 1e3, 1),
           worst_wall_ms=round(worst_wall * 1e3, 1))
    assert worst < 0.3


def test_forged_building_ids_give_their_slots_back(endpoint):
    with controller(endpoint, "--policy", str(MODEL), "--max-buildings", "8",
                    "--building-idle-s", "1"):
        with session(endpoint) as s:
            time.sleep(1.5)
            for i in range(8):  # one valid state each: every slot taken
                s.put(f"liftshield/forged{i}/state", state_payload(f"forged{i}"))
            time.sleep(0.5)
            taken = len(status(s))
            time.sleep(2.0)  # they fall silent
            summary = run_building(endpoint, "real", 30)
            left = sorted(status(s))
    report("forged_ids", slots=8, forged_served=taken, real_steps=summary["states"],
           real_lost=missed(summary), served_after=left)
    assert taken == 8 and missed(summary) <= 2 and left == ["real"]


def test_distinct_configs_cost_no_memory_that_stays(endpoint):
    """200 valid configs, one after the other: memory does not grow by a session per config
    (0.8 MB each on main, never freed), and a forgotten building frees its own."""
    configs = [BuildingConfig(capacity=1 + i % 100, traffic={"quiet": 0.1 + 0.01 * (i // 100)})
               for i in range(200)]
    with controller(endpoint, "--policy", str(MODEL), "--building-idle-s", "1") as proc:
        with session(endpoint) as s:
            time.sleep(1.5)
            s.put("liftshield/c0/state", state_payload("c0", config=configs[0]))
            time.sleep(1.0)
            base = rss_mb(proc.pid)
            for i, c in enumerate(configs):  # each a new run, named by the building's lease
                grant(s, "c0", f"r{i}", i + 2, i + 1)
                s.put("liftshield/c0/state", state_payload("c0", seq=i + 2, run_id=f"r{i}", config=c))
                time.sleep(0.01)
            served, until = 0, time.monotonic() + 10.0  # bounded: a busy controller answers late
            while served < 150 and time.monotonic() < until:
                time.sleep(0.5)
                served = status(s).get("c0", {}).get("commands", 0)
            grown = rss_mb(proc.pid)
            time.sleep(2.5)  # c0 falls silent and is forgotten
            gone = "c0" not in status(s)
            after = rss_mb(proc.pid)
    report("config_churn", configs=200, commands=served, rss_growth_mb=round(grown - base, 1),
           rss_after_forget_mb=round(after - base, 1), forgotten=gone)
    assert served >= 150 and grown - base < 40 and gone


def test_oversized_commands_do_not_grow_the_building(endpoint, tmp_path):
    """8 MB payloads on a building's command key: refused unread, its inbox bounded in bytes."""
    import subprocess

    from tests.attack_harness import cli, kill

    out, own = tmp_path / "b1.json", f"tcp/127.0.0.1:{free_port()}"  # the attacker reaches the building
    with controller(endpoint, "--policy", str(MODEL)):
        proc = subprocess.Popen(cli("building", "--building-id", "b1", "--connect", endpoint,
                                    "--listen", own,
                                    "--speed", "10", "--steps", "20", "--quiet", "--json",
                                    str(out), "--log-level", "error"), start_new_session=True)
        try:
            time.sleep(1.0)
            base = peak = rss_mb(proc.pid)
            with attacker(own, "flood", "liftshield/b1/command", 30.0, "big"):
                while proc.poll() is None:
                    peak = max(peak, rss_mb(proc.pid))
                    time.sleep(0.05)
        finally:
            kill(proc)
    summary = json.loads(out.read_text())["summary"]
    report("oversized_commands_8MB", building_rss_base_mb=round(base), building_rss_peak_mb=round(peak),
           oversized=summary["rejected"].get("oversized", 0), lost=missed(summary))
    assert summary["rejected"].get("oversized", 0) > 10 and missed(summary) <= 2
    assert peak - base < 100, (base, peak)
