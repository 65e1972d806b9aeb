"""The model registry (liftshield/deploy/registry.py): add/list/show/alias round trip, aliases per
site and building, concurrent adds, atomic writes, and every bad input refused with one line
(exit 2)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from liftshield.cli import main
from liftshield.deploy import registry as registry_mod
from liftshield.deploy.registry import Registry
from liftshield.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "default.onnx"
pytestmark = pytest.mark.skipif(not SHIPPED.is_file(), reason="models/default.onnx not built (make model)")


def variant(tmp: Path, i: int, note: str = "variant") -> Path:
    """The shipped model with one extra metadata entry: other bytes, same policy."""
    onnx = pytest.importorskip("onnx")
    m = onnx.load(str(SHIPPED))
    m.metadata_props.add(key="liftshield.note", value=f"{note} {i}")
    out = tmp / f"variant{i}.onnx"
    onnx.save(m, str(out))
    return out


def cli(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_add_list_show_alias_round_trip(tmp_path, capsys):
    reg = str(tmp_path / "reg")
    code, out, _ = cli(capsys, "registry", "add", str(SHIPPED), "--registry", reg)
    assert code == 0 and "as version 1" in out
    # The same bytes again: the version they already have, nothing new written.
    code, out, _ = cli(capsys, "registry", "add", str(SHIPPED), "--registry", reg, "--name", "again")
    assert code == 0 and "already version 1" in out
    v2 = variant(tmp_path, 2)
    assert cli(capsys, "registry", "add", str(v2), "--registry", reg, "--name", "v-two")[0] == 0

    r = Registry(reg)
    m = r.manifest(1)
    shipped_manifest = json.loads((SHIPPED.with_name("default.manifest.json")).read_text())
    assert m["sha256"] == shipped_manifest["sha256"] and m["bytes"] == SHIPPED.stat().st_size
    assert m["observation"]["obs_version"] == "2" and m["observation"]["obs_dim"] == "56"
    assert (m["building"]["n_floors"], m["building"]["n_elevators"]) == (10, 3)
    assert m["train_config_digest"] == shipped_manifest["metadata"]["train_config_digest"]
    assert m["training_run"]["export_command"] == shipped_manifest["command"]
    assert m["export_manifest"]["evaluation"] == shipped_manifest["evaluation"]  # its evidence, kept
    assert r.manifest(2)["export_manifest"] is None  # no manifest beside the variant
    # Content-addressed: the blob is named by its sha256 and holds exactly the file's bytes.
    blob = r.model_path(1)
    assert blob.name == f"{m['sha256']}.onnx" and blob.read_bytes() == SHIPPED.read_bytes()

    assert cli(capsys, "registry", "alias", "challenger", "2", "--registry", reg)[0] == 0
    assert cli(capsys, "registry", "alias", "challenger", "v1", "--registry", reg, "--building", "tower-b")[0] == 0
    assert r.resolve("challenger") == 2 and r.resolve("challenger", "tower-b") == 1
    assert r.resolve("challenger", "tower-a") == 2  # no alias of its own: the site's
    code, out, _ = cli(capsys, "registry", "list", "--registry", reg)
    assert code == 0 and "v1" in out and "v2" in out and "challenger (building tower-b)" in out
    code, out, _ = cli(capsys, "registry", "show", "challenger", "--building", "tower-b", "--registry", reg)
    assert code == 0 and out.startswith("version 1: default") and "train" in out and "8a4af1c9654ebced" in out
    code, out, _ = cli(capsys, "registry", "path", "challenger", "--registry", reg)
    assert code == 0 and Path(out.strip()).read_bytes() == v2.read_bytes()
    code, out, _ = cli(capsys, "registry", "show", "2", "--json", "--registry", reg)
    assert code == 0 and json.loads(out)["name"] == "v-two"
    # The audit log: one line per change, in order, each with who and when.
    log = r.audit_log()
    assert [e["action"] for e in log] == ["add", "add", "alias", "alias"]
    assert all(e["user"] and e["time"] for e in log) and log[3]["building"] == "tower-b"


def test_env_var_names_the_default_registry(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LIFTSHIELD_REGISTRY", str(tmp_path / "site"))
    assert cli(capsys, "registry", "add", str(SHIPPED))[0] == 0
    assert (tmp_path / "site" / "registry.json").is_file()


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    reg = str(tmp_path / "reg")
    code, _, err = cli(capsys, "registry", "list", "--registry", reg)
    assert code == 2 and "no registry at" in err
    (tmp_path / "notes.onnx").write_text("not a model")
    foreign = tmp_path / "foreign.onnx"
    shutil.copy(SHIPPED, tmp_path / "model.onnx")
    wrong_sha = json.loads(SHIPPED.with_name("default.manifest.json").read_text())
    (tmp_path / "model.manifest.json").write_text(json.dumps({**wrong_sha, "sha256": "0" * 64}))
    good = json.loads(SHIPPED.with_name("default.manifest.json").read_text())
    shutil.copy(SHIPPED, tmp_path / "liar.onnx")
    (tmp_path / "liar.manifest.json").write_text(json.dumps({**good, "metadata": {**good["metadata"], "n_floors": "20"}}))
    onnx = pytest.importorskip("onnx")
    m = onnx.load(str(SHIPPED))
    del m.metadata_props[:]  # a valid ONNX graph that is not a liftshield policy
    onnx.save(m, str(foreign))
    cases = [
        (["add", str(tmp_path / "missing.onnx")], "no such file"),
        (["add", str(tmp_path / "notes.onnx")], "not a loadable ONNX model"),
        (["add", str(foreign)], "not a liftshield policy"),
        (["add", str(tmp_path / "model.onnx")], "does not match its manifest"),
        (["add", str(tmp_path / "liar.onnx")], "manifest disagrees with the file's metadata on n_floors"),
        (["add", str(SHIPPED), "--manifest", str(tmp_path / "model.manifest.json")], "manifest sha256 does not match"),
        (["add", str(SHIPPED), "--checkpoint", str(tmp_path / "none.pt")], "--checkpoint: no file"),
        (["add", str(SHIPPED), "--name", "../escape"], "--name"),
    ]
    for argv, message in cases:
        code, _, err = cli(capsys, "registry", *argv, "--registry", reg)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not Path(reg, "registry.json").exists()  # nothing registered by a refused add
    assert cli(capsys, "registry", "add", str(SHIPPED), "--registry", reg)[0] == 0
    cases = [
        (["show", "7"], "unknown version 7 (the registry at"),
        (["show", "seven"], "alias 'seven'"),  # not a number: read as an alias, and unknown
        (["show", "Bad Alias!"], "alias 'Bad Alias!'"),
        (["alias", "challenger", "9"], "unknown version 9"),
        (["alias", "champion", "1"], "set by `liftshield promote` only"),
        (["alias", "NOPE", "1"], "lower-case"),
        (["alias", "challenger", "1", "--building", "a/b"], "--building: building id"),
        (["show", "challenger"], "unknown alias 'challenger' for the site"),
    ]
    for argv, message in cases:
        code, _, err = cli(capsys, "registry", *argv, "--registry", reg)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (argv, err)
    # A damaged index or a model file changed under the registry is refused, not guessed.
    r = Registry(reg)
    r.model_path(1).write_bytes(b"swapped")
    with pytest.raises(UsageError, match="the file changed in the registry"):
        r.model_path(1)
    Path(reg, "registry.json").write_text("{ half")
    code, _, err = cli(capsys, "registry", "list", "--registry", reg)
    assert code == 2 and "unreadable registry index" in err


def test_concurrent_adds_get_distinct_versions(tmp_path):
    reg = tmp_path / "reg"
    files = [variant(tmp_path, i) for i in range(6)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    procs = [subprocess.Popen([sys.executable, "-m", "liftshield.cli", "registry", "add", str(f),
                               "--registry", str(reg)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for f in files + files[:2]]  # two files twice: one version each all the same
    try:
        results = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert all(p.returncode == 0 for p in procs), [r[1] for r in results]
    r = Registry(reg)
    versions = r.versions()
    assert [v for v, _ in versions] == list(range(1, 7))
    assert sorted(e["sha256"] for _, e in versions) == sorted(registry_mod.sha256_bytes(f.read_bytes()) for f in files)
    assert all(r.model_path(v).is_file() for v, _ in versions)  # every blob whole (verified by sha256)
    assert sum(e["action"] == "add" for e in r.audit_log()) == 6
    assert not list(reg.rglob("*.tmp"))


def test_a_failed_write_leaves_the_old_index(tmp_path, monkeypatch):
    r = Registry(tmp_path / "reg")
    r.add(SHIPPED)
    before = r.index_path.read_bytes()

    real = os.replace

    def crash(src, dst):  # the disk fills just as the index is renamed into place
        if str(dst).endswith("registry.json"):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(registry_mod.os, "replace", crash)
    with pytest.raises(OSError):
        r.add(variant(tmp_path, 1))
    assert r.index_path.read_bytes() == before  # the old index, whole
    assert not list((tmp_path / "reg").rglob("*.tmp"))  # and no debris


def test_the_lock_is_exclusive(tmp_path):
    r = Registry(tmp_path / "reg")
    with r.lock():
        with pytest.raises(UsageError, match="locked by another process"):
            with Registry(tmp_path / "reg").lock(timeout_s=0.2):
                pass


def test_a_site_without_torch_can_register(tmp_path):
    """deploy imports no torch (a deployed site has none): add and show run without it."""
    code = ("import sys; from liftshield.cli import main; "
            f"assert main(['registry', 'add', {str(SHIPPED)!r}, '--registry', {str(tmp_path)!r}]) == 0; "
            f"assert main(['registry', 'show', '1', '--registry', {str(tmp_path)!r}]) == 0; "
            "import liftshield.deploy.gate; assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120, capture_output=True,
                   env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])})
