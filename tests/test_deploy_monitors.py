"""The deployment monitors against the simulator's own ledger (deploy/monitors.py,
deploy/arrivals.py): call waits and recorded arrivals equal what the passengers did, the red
flags fire on what they name and not on the shipped heuristics, drift fires on traffic a model
was not trained on and not on the traffic it was, and `liftshield train --arrivals` learns from a
recorded log."""

from __future__ import annotations

from collections import Counter

import pytest

from liftshield.deploy.arrivals import ArrivalRecorder
from liftshield.deploy.monitors import (CallWaits, Drift, RedFlags, RedFlagSettings, training_distribution)
from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, BuildingConfig
from liftshield.sim.context import ContextEstimator
from liftshield.sim.state import BuildingState, CarState
from liftshield.sim.traffic import load_arrival_log

CFG = BuildingConfig()


def episode(pattern: str, seed: int, policy: str = "etd", steps: int | None = None):
    """States of one shielded episode, and the building with its ledger."""
    b = Building(CFG, pattern)
    state = b.reset(seed)
    d = ShieldedDispatcher(make_policy(policy, CFG)(), CFG)
    d.reset(seed)
    states = [state]
    for _ in range(steps or CFG.episode_steps):
        b.step(d.decide(state))
        state = b.state()
        states.append(state)
    return states, b


@pytest.mark.parametrize("pattern", ["morning_rush", "quiet"])
def test_call_waits_are_the_ledgers_oldest_boarders(pattern):
    states, b = episode(pattern, 1_000_321)
    cw = CallWaits()
    got = sorted(w for s in states for w in cw.update(s))
    # The ledger: at each floor, direction and boarding step, the oldest boarder (seen waiting by
    # at least one state, i.e. arrived before that step) completes one call wait.
    groups: dict = {}
    for p in b.passengers:
        if 0 <= p.board < len(states) - 1 and p.arrival < p.board:
            key = (p.origin, p.dest > p.origin, p.board)
            groups[key] = min(groups.get(key, p.board), p.arrival)
    want = sorted((board - arrival) * CFG.step_s for (_, _, board), arrival in groups.items())
    assert got == want and len(got) > 20


def test_red_flags_fire_on_what_they_name():
    s = RedFlagSettings()
    st = episode("quiet", 1_000_400, steps=5)[0][-1]
    flags = RedFlags(s)
    raised = [flags.update(st, repaired=True, pattern="quiet") for _ in range(s.window_steps + s.grace_steps)]
    assert all(not r for r in raised[:-1]) and [f[0] for f in raised[-1]] == ["intervention_rate"]
    # a good policy never trips it: ETD and the shipped heuristics repair nothing here
    for policy in ("etd", "nearest"):
        states, _ = episode("morning_rush", 1_000_401, policy)
        f = RedFlags(s)
        assert not [x for st in states for x in f.update(st, repaired=False, pattern="morning_rush")]
    # all three cars at the top while the lobby waits 30 s: clustering after cluster_steps
    n = CFG.n_floors
    top = CarState(float(n - 1), 0, False, 0, (False,) * n)
    waits = [30.0] + [0.0] * (n - 1)
    f = RedFlags(s)
    out = []
    for step in range(s.cluster_steps):
        st = BuildingState(step, step * 2.0, 2.0, n, 8, (top,) * 3, (True,) + (False,) * (n - 1),
                           (False,) * n, tuple(waits), (0.0,) * n, (1,) + (0,) * (n - 1), (1,) + (0,) * (n - 1),
                           (0,) * n)
        out.append(f.update(st, repaired=False, pattern="quiet"))
    assert not any(out[:-1]) and [x[0] for x in out[-1]] == ["clustering"]
    # a wait over 120 s flags at once
    late = BuildingState(0, 0.0, 2.0, n, 8, (top,) * 3, (True,) + (False,) * (n - 1), (False,) * n,
                         (121.0,) + (0.0,) * (n - 1), (0.0,) * n, (1,) + (0,) * (n - 1), (1,) + (0,) * (n - 1),
                         (0,) * n)
    assert "max_wait" in [x[0] for x in RedFlags(s).update(late, False, "quiet")]


def test_p95_flag_against_the_champions_prediction():
    states, _ = episode("morning_rush", 1_000_402, "scan")  # collective control: slow at rush hour
    low = RedFlags(RedFlagSettings(), {"morning_rush": 5.0})  # a champion predicting 5 s
    fair = RedFlags(RedFlagSettings(), {"morning_rush": 60.0})
    assert any(x[0] == "wait_p95" for st in states for x in low.update(st, False, "morning_rush"))
    assert not any(x[0] == "wait_p95" for st in states for x in fair.update(st, False, "morning_rush"))
    assert not any(x[0] == "wait_p95" for st in states  # no reference: the monitor stays silent
                   for x in RedFlags(RedFlagSettings(), {}).update(st, False, "morning_rush"))


def drift_events(distribution, pattern: str, seed: int) -> list[str]:
    states, _ = episode(pattern, seed, steps=600)
    drift = Drift(distribution)
    ctx = ContextEstimator(CFG, drift.s.window_steps)
    out = []
    for st in states:
        ctx.update(st)
        if (e := drift.update(ctx.window())) is not None:
            out.append(e)
    return out


def test_drift_fires_on_untrained_traffic_only():
    quiet_only = training_distribution({"traffic": "quiet"}, CFG)
    mix = training_distribution({"traffic": "mix"}, CFG)
    assert [d["pattern"] for d in mix] == list(PATTERNS)
    for pattern in ("morning_rush", "evening_rush", "lunch_time"):
        assert drift_events(quiet_only, pattern, 1_000_500) == ["raised"], pattern
    for pattern in PATTERNS:  # trained on every pattern: none of them is drift
        for seed in (1_000_501, 1_000_502):
            assert drift_events(mix, pattern, seed) == [], (pattern, seed)


def test_recorded_arrivals_are_the_ledgers_and_train_can_start_from_them(tmp_path, capsys):
    states, b = episode("morning_rush", 1_000_600)
    rec = ArrivalRecorder(tmp_path, "lobby-a", "run0123456789")
    rec.new_episode(0, 1_000_600)
    for st in states:
        rec.update(st)
    rec.close()
    log = load_arrival_log(rec.path, CFG)
    got = Counter((step, o, d > o) for step, rows in log.items() for o, d in rows)
    # every arrival the last state can know of (those of the last step join after it)
    want = Counter((p.arrival, p.origin, p.dest > p.origin) for p in b.passengers
                   if p.arrival < len(states) - 1)
    assert got == want and sum(want.values()) > 100
    assert rec.rows == sum(want.values()) and rec.dropped == 0
    # bounded: past max_rows, rows are counted as dropped, never silently lost
    small = ArrivalRecorder(tmp_path / "small", "x", "run", max_rows=10)
    small.new_episode(0, 0)
    for st in states:
        small.update(st)
    assert small.rows == 10 and small.dropped == sum(want.values()) - 10
    # `liftshield train --arrivals` learns from the recorded log, and records which one
    pytest.importorskip("torch")
    from liftshield.cli import main
    from liftshield.training import checkpoint

    assert main(["train", "--preset", "seed", "--episodes", "1", "--arrivals", str(rec.path),
                 "--set", "hidden=16", "--set", "replay_size=1000", "--set", "learn_starts=64",
                 "--set", "batch_size=16", "--set", "validate_every=0", "--set", "checkpoint_every=0",
                 "--out", str(tmp_path / "run")]) == 0
    cfg = checkpoint.load(tmp_path / "run" / "checkpoint.pt")["train_config"]
    assert cfg.arrivals == str(rec.path.resolve()) and len(cfg.arrivals_sha256) == 64
    dist = training_distribution(cfg.to_dict(), CFG)
    assert dist[0]["pattern"] == "arrival log" and dist[0]["lobby_share"] > 0.5  # morning rush
    from liftshield.training.dqn import Trainer

    env = Trainer(cfg, CFG).env("quiet")  # whatever the pattern's name, the log's passengers
    env.reset(1_000_000)
    assert env.building.traffic.arrivals(0) == log.get(0, []) and env.building.traffic.arrivals(7) == log.get(7, [])
    capsys.readouterr()
    assert main(["train", "--arrivals", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "r2")]) == 2
    assert "missing.csv" in capsys.readouterr().err
