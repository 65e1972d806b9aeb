"""Issue 10 items 3 and 5, measured against the real controller: one building flooding it with
slow (valid, every count at its bound) states delays no other building; a hung peer subscribed
to everything stalls nobody; every lost or skipped state is counted. Figures: `ATTACK ...`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from liftshield.controller.session import free_port

from tests.attack_harness import (MODEL, ROOT, attacker, controller, missed, report, run_building,
                                  session, status)


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_port()}"


def test_a_building_of_slow_decisions_delays_no_other(endpoint):
    with controller(endpoint, "--policy", str(MODEL)):
        alone = run_building(endpoint, "b1", 100)
        with attacker(endpoint, "flood", "liftshield/hog/state", 60.0, "heavy"):
            time.sleep(1.0)
            beside = run_building(endpoint, "b2", 100)
            with session(endpoint) as s:
                hog = status(s, "hog").get("hog", {})
    p99 = (alone["round_trip_ms"]["p99"], beside["round_trip_ms"]["p99"])
    report("slow_neighbour", p99_alone_ms=round(p99[0], 2), p99_beside_hog_ms=round(p99[1], 2),
           missed=missed(beside), hog_decisions=hog.get("commands"),
           hog_decision_ms=round(hog.get("last_decision_us", 0) / 1e3, 1),
           superseded=hog.get("superseded"))
    assert hog.get("commands", 0) > 5  # the hog was really being served, slowly
    # Bounded, on a shared 2-core machine: every step answered or served locally and counted,
    # nearly all answered, the p99 inside the 250 ms deadline.
    assert beside["commands_applied"] + missed(beside) == 100
    assert missed(beside) <= 10 and p99[1] < 250, beside


_OBSERVER = """
import sys, time
from liftshield.controller.session import open_session, zenoh_config
with open_session(zenoh_config(connect=[sys.argv[1]])) as s:
    sub = s.declare_subscriber("liftshield/**", lambda sample: None)
    print("ready", flush=True)
    time.sleep(600)
"""


def test_a_hung_peer_subscribed_to_everything_stalls_nobody(endpoint):
    with controller(endpoint, "--policy", str(MODEL)):
        peer = subprocess.Popen([sys.executable, "-c", _OBSERVER, endpoint], cwd=ROOT,
                                stdout=subprocess.PIPE, text=True, start_new_session=True)
        try:
            assert peer.stdout.readline().strip() == "ready"
            os.kill(peer.pid, signal.SIGSTOP)  # hung: its queues fill, its lease runs out
            summary = run_building(endpoint, "b1", 1500)
        finally:
            os.killpg(peer.pid, signal.SIGKILL)
            peer.wait(10)
    rt = summary["round_trip_ms"]
    report("hung_peer", steps=summary["states"], missed=missed(summary),
           p50_ms=round(rt["p50"], 2), p99_ms=round(rt["p99"], 2))
    assert summary["commands_applied"] + missed(summary) == 1500
    assert missed(summary) <= 5 and rt["p99"] < 50, summary
