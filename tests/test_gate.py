"""The promotion gate (liftshield/deploy/gate.py, `liftshield promote`): it judges the shipped model
honestly, refuses an adversarial ONNX naming the check that failed, records an explicit override,
compares with the champion, and checks ONNX parity against a checkpoint. Smoke budgets (few seeds,
the `ci` suite profile): the full gate is `liftshield promote VERSION` (docs/deployment.md)."""

from __future__ import annotations

import json
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest

from liftshield.cli import main
from liftshield.deploy import gate
from liftshield.deploy.registry import Registry
from liftshield.sim.config import BuildingConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "default.onnx"
# 8 seeds a pattern: at 5% the quiet interval (±0.47 s) is wider than the margin (0.35 s), so a
# smoke run states a 10% margin; the full gate (50 seeds) keeps the default 5%. The latency budget
# is wall time: on a test machine shared by parallel jobs the p99 is the machine's load, so the
# smoke run allows 100 ms (the default is 20 ms).
SMOKE = ["--budget", "smoke", "--margin-pct", "10", "--latency-p99-ms", "100"]
FALSIFY = find_spec("liftshield.falsify") is not None
pytestmark = pytest.mark.skipif(not SHIPPED.is_file(), reason="models/default.onnx not built (make model)")


def top_floor_onnx(path: Path) -> Path:
    """An adversarial policy as a plain ONNX graph: constant Q-values that send every car to the
    top floor, whatever it sees; the shipped model's metadata, so the runner accepts it."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    shipped = onnx.load(str(SHIPPED))
    n_cars, n_floors, dim = 3, 10, 56
    bias = np.zeros(n_floors, np.float32)
    bias[-1] = 1.0
    graph = helper.make_graph(
        [helper.make_node("ReduceSum", ["obs", "axis"], ["s"], keepdims=1),
         helper.make_node("Mul", ["s", "zero"], ["z"]),
         helper.make_node("Add", ["z", "bias"], ["q_values"])],
        "top_floor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", n_cars, dim])],
        [helper.make_tensor_value_info("q_values", TensorProto.FLOAT, ["batch", n_cars, n_floors])],
        [numpy_helper.from_array(np.array([2], np.int64), "axis"),
         numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
         numpy_helper.from_array(bias, "bias")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="test")
    model.ir_version = 9
    for p in shipped.metadata_props:
        model.metadata_props.add(key=p.key, value=p.value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def promote(capsys, reg, *argv) -> tuple[int, str, str]:
    code = main(["promote", *argv, "--registry", str(reg)])
    out = capsys.readouterr()
    return code, out.out, out.err


def last_evidence(reg: Path, version: int) -> dict:
    files = sorted((reg / "versions" / str(version) / "evidence").glob("*.json"))
    assert files and files[-1].with_suffix(".md").is_file()
    return json.loads(files[-1].read_text())


def test_adversary_refused_then_overridden_then_the_shipped_model_judged(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    reg = Path("reg")  # relative, as an operator types it: the suite runs elsewhere and must still find it
    r = Registry(reg)
    shipped, _ = r.add(SHIPPED)
    bad, _ = r.add(top_floor_onnx(tmp_path / "top_floor.onnx"), name="top-floor")

    # 1. The adversary is refused, and the refusal names the check and its figure.
    quick = [*SMOKE, "--eval-seeds", "4", "--fail-fast"]  # the adversary is far behind: 4 seeds show it
    code, out, _ = promote(capsys, reg, str(bad), *quick)
    assert code == 1 and out.startswith(f"refused v{bad}: paired-evaluation fail:")
    ev = last_evidence(reg, bad)
    assert ev["verdict"] == "refused" and not ev["promoted"] and ev["failed"] == ["paired-evaluation"]
    assert ev["not_run"] == ["safety-suite", "falsifier"]
    rows = next(c for c in ev["checks"] if c["name"] == "paired-evaluation")["detail"]["rows"]
    assert {row["baseline"] for row in rows} == {"etd"}  # no champion yet
    assert all(not row["ok"] for row in rows)  # far behind ETD on every pattern
    assert next(c for c in ev["checks"] if c["name"] == "paired-evaluation")["detail"]["violations_total"] == 0
    assert r.resolve("champion") is None

    # 2. An override is explicit, and recorded in the evidence and the audit log.
    assert promote(capsys, reg, str(bad), *quick, "--override")[0] == 2
    code, out, _ = promote(capsys, reg, str(bad), *quick, "--override",
                           "--reason", "drill: test the rollback")
    assert code == 0 and "OVERRIDE" in out and "paired-evaluation" in out
    ev = last_evidence(reg, bad)
    assert ev["verdict"] == "override" and ev["promoted"] and ev["failed"] == ["paired-evaluation"]
    assert ev["override"]["reason"] == "drill: test the rollback" and ev["override"]["user"]
    assert r.resolve("champion") == bad
    log = r.audit_log()
    promotes = [e for e in log if e["action"] == "promote"]
    assert [(e["verdict"], e["override"]) for e in promotes] == [("refused", False), ("override", True)]
    assert promotes[-1]["reason"] == "drill: test the rollback" and promotes[-1]["user"] and promotes[-1]["time"]
    assert log[-1]["action"] == "alias" and log[-1]["alias"] == "champion" and log[-1]["via"] == "promote"

    # 3. The shipped model, for one building, against that champion and ETD: every check runs.
    code, out, err = promote(capsys, reg, str(shipped), *SMOKE, "--building", "tower-a")
    ev = last_evidence(reg, shipped)
    status = {c["name"]: c["status"] for c in ev["checks"]}
    rows = next(c for c in ev["checks"] if c["name"] == "paired-evaluation")["detail"]["rows"]
    assert {row["baseline"] for row in rows} == {"etd", f"champion v{bad}"}
    assert all(row["ok"] for row in rows if row["baseline"] != "etd")  # far better than the adversary
    assert status["latency"] == "pass" and status["onnx-parity"] == "n/a"
    assert status["paired-evaluation"] == "pass" and status["safety-suite"] == "pass"
    suite = next(c for c in ev["checks"] if c["name"] == "safety-suite")["detail"]
    assert suite["failures"] == [] and suite["passed"] >= 10
    if not FALSIFY:  # never a pass for a check that did not run
        assert status["falsifier"] == "unavailable" and code == 1
        assert f"refused v{shipped}: falsifier unavailable" in out
        assert r.resolve("champion", "tower-a") == bad
    else:
        assert (code == 0) == (status["falsifier"] == "pass")
    assert r.resolve("champion", "tower-a") == (shipped if code == 0 else bad)
    assert r.resolve("champion") == bad  # the site's champion is untouched by a building's gate


def test_usage_errors_exit_2(tmp_path, capsys):
    reg = tmp_path / "reg"
    Registry(reg).add(SHIPPED)
    cases = [
        (["1", "--reason", "why"], "--reason goes with --override"),
        (["1", "--override", "--reason", " "], "--override needs --reason"),
        (["1", "--budget", "huge"], "--budget: expected full or smoke"),
        (["1", "--eval-seed", "0"], "must lie in 100001..999999"),
        (["1", "--eval-seed", "999990", "--eval-seeds", "20"], "must lie in 100001..999999"),
        (["1", "--eval-seeds", "1"], "--eval-seeds must lie in 2..10000"),
        (["1", "--suite-profile", "quick"], "--suite-profile"),
        (["2"], "unknown version 2"),
        (["champion"], "unknown alias 'champion'"),
        (["1", "--building", "../x"], "--building"),
    ]
    for argv, message in cases:
        code, _, err = promote(capsys, reg, *argv)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert Registry(reg).audit_log()[-1]["action"] == "add"  # nothing judged, nothing recorded


def test_parity_with_the_checkpoint(tmp_path):
    pytest.importorskip("torch")
    from liftshield.training import checkpoint
    from liftshield.training.config import TrainConfig
    from liftshield.training.dqn import Trainer
    from liftshield.training.export import export

    trainer = Trainer(TrainConfig(episodes=1, hidden=16, replay_size=1000, validate_every=0), BuildingConfig())
    checkpoint.save(trainer, tmp_path / "checkpoint.pt")
    export(tmp_path / "checkpoint.pt", tmp_path / "model.onnx", which="final")
    r = Registry(tmp_path / "reg")
    v, _ = r.add(tmp_path / "model.onnx", checkpoint=tmp_path / "checkpoint.pt")
    c = gate.Candidate(v, r.model_path(v), r.manifest(v)["sha256"], BuildingConfig(), r.manifest(v))
    budget = gate.BUDGETS["smoke"]
    result = gate.check_parity(c, budget)
    assert result.status == "pass", result.figure
    assert result.detail["argmax_agreement"] == 1.0 and result.detail["observations"] >= budget.parity_states
    # Other weights under the registered name: the sha256 recorded at `add` catches it.
    other = Trainer(TrainConfig(episodes=1, hidden=16, replay_size=1000, validate_every=0, seed=1), BuildingConfig())
    checkpoint.save(other, tmp_path / "other.pt")
    (tmp_path / "checkpoint.pt").write_bytes((tmp_path / "other.pt").read_bytes())
    changed = gate.check_parity(c, budget)
    assert changed.status == "fail" and "changed since it was registered" in changed.figure
    # A checkpoint that is not the model's source (registered honestly): the Q-values differ.
    from liftshield.deploy.registry import sha256_bytes

    run = {**c.manifest["training_run"], "checkpoint": str(tmp_path / "other.pt"),
           "checkpoint_sha256": sha256_bytes((tmp_path / "other.pt").read_bytes())}
    wrong = gate.Candidate(v, c.path, c.sha256, c.config, {**c.manifest, "training_run": run})
    mismatch = gate.check_parity(wrong, budget)
    assert mismatch.status == "fail" and mismatch.detail["max_abs_diff"] > 1e-3


def test_the_suite_check_fails_closed(tmp_path, monkeypatch):
    """A suite that ignores the candidate, or fails, never passes the check."""
    (tmp_path / "conftest.py").write_text("from hypothesis import settings\nsettings.register_profile('ci')\n")
    suite = tmp_path / "test_fake_suite.py"
    monkeypatch.setattr(gate, "SUITE", suite)
    c = gate.Candidate(1, SHIPPED, "0" * 64, BuildingConfig(), {})
    smoke = gate.BUDGETS["smoke"]
    reads = "import os\n\ndef test_candidate_is_the_policy():\n    assert os.environ['LIFTSHIELD_CANDIDATE']\n"
    cases = [
        ("def test_other():\n    pass\n", "fail", "did not run the candidate"),
        (reads + "\ndef test_s2():\n    assert False, 'S2: 130 s'\n", "fail", "test_s2: AssertionError: S2: 130 s"),
        ("", "fail", "ran no test"),
        (reads, "pass", "1 passed, 0 failed"),
    ]
    for text, status, figure in cases:
        suite.write_text(text)
        result = gate.check_suite(c, smoke)
        assert result.status == status and figure in result.figure, (text, result.figure)
