"""`liftshield eval` end to end: tables, determinism, JSON, and bad input -> one line, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from liftshield.cli import main

KEYS = {"policy", "traffic", "shield", "episodes", "seed", "avg_wait_s", "avg_wait_ci95_s",
        "p95_wait_s", "max_wait_s", "time_to_destination_s", "served", "spawned", "energy_floors",
        "utilisation", "starvation", "violations", "interventions", "fallback_steps"}


def test_eval_is_deterministic_and_writes_json(tmp_path, capsys):
    args = ["eval", "--policy", "nearest,etd", "--traffic", "lunch_time,quiet", "--episodes", "3",
            "--json", str(tmp_path / "r.json")]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert main(args) == 0
    assert capsys.readouterr().out == first
    assert "lunch_time (3 episodes, seeds 0..2)" in first and "etd" in first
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
