"""`liftshield eval` end to end: tables, determinism, JSON, and bad input -> one line, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from liftshield.cli import main

KEYS = {"policy", "traffic", "shield", "episodes", "seed", "avg_wait_s", "avg_wait_ci95_s",
        "p95_wait_s", "max_wait_s", "time_to_destination_s", "served", "spawned", "energy_floors",
        "utilisation", "starvation", "violations", "interventions", "fallback_steps", "drain_steps",
        "censored", "undelivered", "n_floors", "n_elevators", "config_digest", "config_source",
        "building_config", "traffic_source", "episode_steps"}


def test_eval_is_deterministic_and_writes_json(tmp_path, capsys):
    args = ["eval", "--policy", "nearest,etd", "--traffic", "lunch_time,quiet", "--episodes", "3",
            "--json", str(tmp_path / "r.json")]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert main(args) == 0
    assert capsys.readouterr().out == first
    assert "lunch_time (3 episodes, seeds 0..2): 10 floors x 3 cars, config " in first
    assert "etd" in first
    records = json.loads((tmp_path / "r.json").read_text())
    assert len(records) == 4 and KEYS <= set(records[0])
    assert {(r["policy"], r["traffic"]) for r in records} == {
        (p, t) for p in ("nearest", "etd") for t in ("lunch_time", "quiet")}


def test_eval_json_to_stdout(capsys):
    assert main(["eval", "--policy", "scan", "--traffic", "quiet", "--episodes", "2", "--json", "-"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert records[0]["policy"] == "scan" and records[0]["episodes"] == 2


def test_eval_other_building_shape(capsys):
    assert main(["eval", "--policy", "etd", "--traffic", "morning_rush", "--episodes", "1",
                 "--n-floors", "20", "--n-elevators", "5"]) == 0
    assert "etd" in capsys.readouterr().out


def test_eval_config_file_and_arrival_log(tmp_path, capsys):
    cfg = tmp_path / "b.toml"
    cfg.write_text("n_floors = 6\nn_elevators = 2\ncapacity = 4\n[traffic]\nquiet = 0.3\n")
    log = tmp_path / "log.csv"
    log.write_text("time_s,origin,destination\n0,0,5\n10,3,0\n")
    assert main(["eval", "--policy", "nearest", "--config", str(cfg), "--traffic", "quiet",
                 "--episodes", "1"]) == 0
    assert main(["eval", "--policy", "nearest", "--config", str(cfg), "--arrivals", str(log),
                 "--episodes", "1", "--json", "-"]) == 0
    out = capsys.readouterr().out
    records = json.loads(out[out.index("["):])
    assert records[0]["traffic"] == "replay" and records[0]["spawned"] == 2 and records[0]["served"] == 2


@pytest.mark.parametrize("args,needle", [
    (["--n-floors", "0"], "n_floors"),
    (["--traffic", "rush_hour"], "unknown pattern 'rush_hour'"),
    (["--policy", "genius"], "unknown policy 'genius'"),
    (["--episodes", "0"], "--episodes"),
    (["--shield", "maybe"], "--shield"),
    (["--arrivals", "/nonexistent.csv"], "cannot read arrival log"),
    (["--config", "/nonexistent.toml"], "cannot read config"),
    (["--episodes", "x"], "invalid int"),
    (["--seed", "-5"], "--seed: evaluation seeds must be non-negative, got -5"),
])
def test_bad_input_is_one_line_exit_2(args, needle):
    proc = subprocess.run([sys.executable, "-m", "liftshield.cli", "eval", *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


@pytest.mark.parametrize("toml,needle", [
    ("capacity = 0\n", "capacity"), ("[traffic]\nquiet = -0.1\n", "traffic.quiet"),
    ("n_floors = = 3\n", "malformed TOML"), ("floors = 3\n", "floors"),
])
def test_bad_config_file(tmp_path, toml, needle):
    p = tmp_path / "c.toml"
    p.write_text(toml)
    proc = subprocess.run([sys.executable, "-m", "liftshield.cli", "eval", "--config", str(p)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr


def _log(tmp_path, text: str, name: str = "log.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8"))
    return str(p)


def _eval_json(capsys, *args) -> tuple[list[dict], str]:
    assert main(["eval", *args, "--json", "-"]) == 0
    cap = capsys.readouterr()
    return json.loads(cap.out), cap.err


def test_replay_refuses_rows_past_the_episode_end(tmp_path):
    # Before: all rows after 600 s were dropped and the table showed 0/0 served, 0.0 s: perfect.
    log = _log(tmp_path, "time_s,origin,destination\n610,0,5\n700,3,0\n")
    proc = subprocess.run([sys.executable, "-m", "liftshield.cli", "eval", "--policy", "nearest",
                           "--arrivals", log], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "log.csv:2: time_s 610 lies past the episode's end (600 s" in line and "episode_steps" in line


def test_replay_with_a_longer_episode_covers_the_log_and_says_what_it_replayed(tmp_path, capsys):
    cfg = tmp_path / "long.toml"
    cfg.write_text("episode_steps = 400\n")
    log = _log(tmp_path, "time_s,origin,destination\n610,0,5\n700,3,0\n")
    (r,), err = _eval_json(capsys, "--policy", "nearest", "--arrivals", log, "--config", str(cfg))
    assert (r["spawned"], r["served"], r["episodes"]) == (2, 2, 1)
    assert r["traffic_source"].startswith(f"arrival log {log} (sha256 ") and "2 arrivals" in r["traffic_source"]
    assert r["config_source"] == str(cfg) and "replay (1 episodes, seeds 0..0): 10 floors x 3 cars" in err and "±  n/a" in err


def test_replay_accepts_a_utf8_bom(tmp_path, capsys):
    log = _log(tmp_path, "\ufefftime_s,origin,destination\n0,0,5\n")
    (r,), _ = _eval_json(capsys, "--policy", "nearest", "--arrivals", log)
    assert r["spawned"] == 1


@pytest.mark.parametrize("extra,needle", [
    (["--traffic", "quiet"], "--traffic and --arrivals exclude each other"),
    (["--episodes", "3"], "--episodes 3 with --arrivals: a replayed log is the same passengers"),
])
def test_replay_refuses_flags_it_would_ignore(tmp_path, extra, needle):
    log = _log(tmp_path, "time_s,origin,destination\n0,0,5\n")
    proc = subprocess.run([sys.executable, "-m", "liftshield.cli", "eval", "--policy", "nearest",
                           "--arrivals", log, *extra], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [f"liftshield: error: {needle}"
                                                                         + proc.stderr.split(needle, 1)[1].rstrip()]


def test_day_runs_the_whole_profile_and_says_so(capsys):
    from liftshield.sim.config import BuildingConfig
    from liftshield.sim.traffic import Traffic

    (r,), err = _eval_json(capsys, "--policy", "nearest", "--traffic", "day", "--episodes", "1")
    day = Traffic(BuildingConfig(), "day", 0)
    assert r["episode_steps"] == 450 and r["spawned"] == sum(len(day.arrivals(s)) for s in range(450))
    assert "one full day per episode (450 steps: quiet 60, morning_rush 120" in err


def test_records_say_the_building_and_its_config(capsys):
    (small,), _ = _eval_json(capsys, "--policy", "nearest", "--traffic", "quiet", "--episodes", "1")
    (big,), err = _eval_json(capsys, "--policy", "nearest", "--traffic", "quiet", "--episodes", "1",
                             "--n-floors", "20", "--n-elevators", "5")
    assert (small["n_floors"], small["n_elevators"], big["n_floors"], big["n_elevators"]) == (10, 3, 20, 5)
    assert small["config_digest"] != big["config_digest"] and big["building_config"]["n_floors"] == 20
    assert big["config_source"] == "built-in defaults with --n-floors/--n-elevators"
    assert small["traffic_source"] == "pattern quiet (0.15 arrivals/step)"
    assert "20 floors x 5 cars, config " + big["config_digest"] in err


def test_table_labels_totals_means_and_steps(capsys):
    _, err = _eval_json(capsys, "--policy", "nearest", "--traffic", "quiet", "--episodes", "2")
    header = err.splitlines()[1]
    for label in ("interv/ep", "starv tot", "viol tot", "fallback steps tot"):
        assert label in header
    assert "totals over all episodes: starv" in err and "per-episode means" in err
    assert "waits uncensored" in err


def test_to_destination_does_not_flatter_a_policy_that_delivers_nobody(capsys):
    # Before: unshielded always_top showed a 7 s trip (its few deliveries only).
    (r,), _ = _eval_json(capsys, "--policy", "adversarial:always_top", "--traffic", "morning_rush",
                         "--episodes", "1")
    assert r["served"] < 0.05 * r["spawned"]
    assert r["time_to_destination_s"] >= r["avg_wait_s"] > 120 and r["undelivered_total"] > 0
