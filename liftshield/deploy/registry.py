"""The model registry: a directory, no server. A site keeps one; every version of its policy sits
in it with its ONNX file (content-addressed by sha256), its manifest and its evidence, and the
aliases say which version serves where (MLflow's convention: `champion`, `challenger`; a
building's alias overrides the site's).

    DIR/registry.json                      the index: versions and aliases (rewritten atomically)
    DIR/blobs/sha256/<hex>.onnx            the model files, named by their content
    DIR/versions/<N>/manifest.json         the version's manifest (shape, layout, training run)
    DIR/versions/<N>/evidence/*.json|.md   gate evidence, one pair per promotion attempt
    DIR/audit.log                          append-only JSON lines: what, when, who, why
    DIR/.lock                              the write lock (flock)

Every write is tmp + fsync + rename, under an exclusive flock on DIR/.lock, so concurrent `add`s
from several processes get distinct versions and a crash leaves the old index, never half of one.
Why not MLflow: docs/deployment.md ("Why a small file registry").
"""

from __future__ import annotations

import fcntl
import getpass
import hashlib
import json
import os
import re
import tempfile
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from ..controller.manifest import check_manifest, manifest_path
from ..controller.onnx_policy import META_PREFIX, OnnxPolicy, _session
from ..controller.protocol import check_building_id
from ..errors import UsageError
from ..sim.config import BuildingConfig, ConfigError, make_config
from .monitors import training_distribution

FORMAT, FORMAT_VERSION = "liftshield-registry", 1
MAX_MODEL_BYTES = 256 * 1024 * 1024  # bounded before any work: a policy here is ~0.3 MB
MAX_CHECKPOINT_BYTES = 1024 * 1024 * 1024
LOCK_TIMEOUT_S = 30.0
ALIAS = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
GATED = "champion"  # only `liftshield promote` (the gate, or its recorded override) sets it
ENV = "LIFTSHIELD_REGISTRY"
DEFAULT_DIR = "registry"


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def user() -> str:
    try:
        return os.environ.get("USER") or getpass.getuser()
    except (KeyError, OSError):  # no passwd entry in some containers
        return f"uid {os.getuid()}"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def atomic_write(path: Path, data: bytes) -> None:
    """Write `path` so that readers see the old bytes or the new ones, never a mix."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a crash
    finally:
        os.close(dir_fd)


def write_json(path: Path, obj) -> None:
    atomic_write(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def parse_version(text: str) -> int:
    """'3' or 'v3' -> 3; anything else is a usage error."""
    m = re.fullmatch(r"v?([0-9]{1,9})", str(text).strip())
    if not m or int(m.group(1)) < 1:
        raise UsageError(f"version {str(text)[:40]!r}: expected a version number such as 3 or v3")
    return int(m.group(1))


def check_alias(name: str) -> str:
    if not ALIAS.match(name):
        raise UsageError(f"alias {name[:40]!r}: 1-32 lower-case letters, digits, '_' or '-', "
                         "starting with a letter")
    return name


def check_building(building: str | None) -> str | None:
    if building is None:
        return None
    try:
        return check_building_id(building)
    except ValueError as err:
        raise UsageError(f"--building: {err}") from None


def inspect_model(data: bytes, path: Path) -> tuple[dict[str, str], BuildingConfig]:
    """The file's liftshield metadata and building config, after the runner has checked it loads
    and fits that building (a non-ONNX or foreign file is one UsageError line)."""
    session = _session(data, path)
    raw = session.get_modelmeta().custom_metadata_map
    meta = {k[len(META_PREFIX):]: v for k, v in raw.items() if k.startswith(META_PREFIX)}
    if "building" not in meta:
        raise UsageError(f"{path}: not a liftshield policy (metadata lacks its building config)")
    try:
        config = make_config(json.loads(meta["building"]))
    except (ValueError, TypeError, ConfigError) as err:
        raise UsageError(f"{path}: building config in the metadata is unreadable "
                         f"({str(err).splitlines()[0][:120]})") from None
    OnnxPolicy(path, config)  # layout, shape, input/output names: refused here, not at the site
    return meta, config


class Registry:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.index_path = self.root / "registry.json"
        self.audit_path = self.root / "audit.log"

    # -- locking and the index -------------------------------------------------------------

    @contextmanager
    def lock(self, timeout_s: float = LOCK_TIMEOUT_S):
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise UsageError(f"{self.root}: registry locked by another process for "
                                         f"{timeout_s:.0f} s") from None
                    time.sleep(0.02)
            yield
        finally:
            os.close(fd)  # closing releases the flock

    def exists(self) -> bool:
        return self.index_path.is_file()

    def load(self) -> dict:
        if not self.exists():
            return {"format": FORMAT, "format_version": FORMAT_VERSION, "versions": {},
                    "aliases": {"site": {}, "buildings": {}}}
        try:
            index = json.loads(self.index_path.read_text())
        except (OSError, ValueError) as err:
            raise UsageError(f"{self.index_path}: unreadable registry index "
                             f"({err.__class__.__name__})") from None
        if not isinstance(index, dict) or index.get("format") != FORMAT:
            raise UsageError(f"{self.index_path}: not a liftshield registry index")
        if index.get("format_version") != FORMAT_VERSION:
            raise UsageError(f"{self.index_path}: registry format {index.get('format_version')}, "
                             f"this build reads {FORMAT_VERSION}")
        return index

    def require(self) -> dict:
        if not self.exists():
            raise UsageError(f"--registry: no registry at {self.root} (create one with "
                             "`liftshield registry add MODEL.onnx`)")
        return self.load()

    def _save(self, index: dict) -> None:
        write_json(self.index_path, index)

    def audit(self, action: str, **fields) -> dict:
        """Append one line to the audit log (call under the lock). Never rewritten."""
        entry = {"time": now(), "user": user(), "action": action, **fields}
        line = (json.dumps(entry, sort_keys=True) + "\n").encode()
        fd = os.open(self.audit_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
        return entry

    def audit_log(self) -> list[dict]:
        if not self.audit_path.is_file():
            return []
        return [json.loads(line) for line in self.audit_path.read_text().splitlines() if line.strip()]

    # -- versions ---------------------------------------------------------------------------

    def entry(self, index: dict, version: int | str) -> dict:
        v = parse_version(version) if isinstance(version, str) else version
        entry = index["versions"].get(str(v))
        if entry is None:
            known = sorted(int(k) for k in index["versions"])
            have = f"versions {known[0]}..{known[-1]}" if known else "no versions"
            raise UsageError(f"unknown version {v} (the registry at {self.root} has {have})")
        return entry

    def version_dir(self, version: int) -> Path:
        return self.root / "versions" / str(version)

    def manifest(self, version: int) -> dict:
        path = self.version_dir(version) / "manifest.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise UsageError(f"{path}: unreadable version manifest ({err.__class__.__name__})") from None

    def model_path(self, version: int, verify: bool = True) -> Path:
        """The version's ONNX file in the registry; with `verify` its bytes are checked against
        the sha256 it is named by (a file changed under the registry is refused)."""
        entry = self.entry(self.require(), version)
        path = self.root / entry["blob"]
        if verify:
            try:
                digest = sha256_bytes(path.read_bytes())
            except OSError as err:
                raise UsageError(f"{path}: cannot read version {version}'s model ({err.strerror})") from None
            if digest != entry["sha256"]:
                raise UsageError(f"{path}: sha256 {digest[:12]} is not version {version}'s "
                                 f"({entry['sha256'][:12]}): the file changed in the registry")
        return path

    def add(self, model: str | Path, name: str | None = None, manifest: str | Path | None = None,
            checkpoint: str | Path | None = None) -> tuple[int, bool]:
        """Register an ONNX file; (version, created). The same bytes again return the version
        they already have (created False)."""
        src = Path(model)
        if not src.is_file():
            raise UsageError(f"{src}: no such file")
        size = src.stat().st_size
        if size > MAX_MODEL_BYTES:
            raise UsageError(f"{src}: {size} bytes, more than the {MAX_MODEL_BYTES} a model may have")
        data = src.read_bytes()
        digest = sha256_bytes(data)
        meta, config = inspect_model(data, src)
        export_manifest = self._export_manifest(src, data, meta, manifest)
        name = name or src.stem
        if not NAME.match(name):
            raise UsageError(f"--name {name[:40]!r}: 1-64 letters, digits, '.', '_' or '-'")
        run = self._training_run(meta, export_manifest, checkpoint)

        with self.lock():
            index = self.load()
            for v, e in index["versions"].items():
                if e["sha256"] == digest:
                    return int(v), False
            version = max((int(v) for v in index["versions"]), default=0) + 1
            blob = Path("blobs") / "sha256" / f"{digest}.onnx"
            if not (self.root / blob).is_file():
                atomic_write(self.root / blob, data)
            record = {
                "format": "liftshield-registry-version", "version": version, "name": name,
                "sha256": digest, "bytes": len(data), "blob": str(blob),
                "added": now(), "added_by": user(), "source": str(src.resolve()),
                "observation": {k: meta.get(k) for k in
                                ("obs_version", "obs_dim", "n_actions", "input", "output", "action_meaning")},
                "building": config.model_dump(),
                "train_config_digest": meta.get("train_config_digest"),
                "train_config": _json_or_none(meta.get("train_config")),
                # the traffic it was trained on, as the context estimator reads traffic: the
                # controller's drift monitor compares live traffic with it (deploy/monitors.py)
                "training_distribution": training_distribution(_json_or_none(meta.get("train_config")), config),
                "training_run": run,
                "export_manifest": export_manifest,
            }
            write_json(self.version_dir(version) / "manifest.json", record)
            index["versions"][str(version)] = {
                "name": name, "sha256": digest, "blob": str(blob), "added": record["added"],
                "shape": f"{config.n_floors}x{config.n_elevators}", "obs_version": meta.get("obs_version"),
                "gate": None,
            }
            self._save(index)
            self.audit("add", version=version, name=name, sha256=digest, source=str(src.resolve()))
        return version, True

    def _export_manifest(self, src: Path, data: bytes, meta: dict, manifest: str | Path | None) -> dict | None:
        """The manifest `liftshield export` wrote, checked against the file's bytes and metadata."""
        if manifest is None:
            if not manifest_path(src).is_file():
                return None
            found = check_manifest(src)  # sha256 and size against the bytes
        else:
            path = Path(manifest)
            if not path.is_file():
                raise UsageError(f"--manifest: no file at {path}")
            try:
                found = json.loads(path.read_text())
            except (OSError, ValueError) as err:
                raise UsageError(f"{path}: unreadable manifest ({err.__class__.__name__})") from None
            if not isinstance(found, dict) or found.get("sha256") != sha256_bytes(data):
                raise UsageError(f"{path}: manifest sha256 does not match {src}")
        theirs = found.get("metadata") or {}
        if not isinstance(theirs, dict):
            raise UsageError(f"{src}: manifest metadata is not a table")
        differ = sorted(k for k in theirs if k in meta and str(theirs[k]) != meta[k])
        if differ:
            raise UsageError(f"{src}: manifest disagrees with the file's metadata on {', '.join(differ)}")
        return found

    def _training_run(self, meta: dict, export_manifest: dict | None, checkpoint) -> dict:
        run = {"episodes": meta.get("episodes"), "env_steps": meta.get("env_steps"),
               "weights": meta.get("weights"), "export_command": None, "training": None,
               "checkpoint": None, "checkpoint_sha256": None}
        if export_manifest:
            run["export_command"] = export_manifest.get("command")
            run["training"] = export_manifest.get("training")
        if checkpoint is not None:
            p = Path(checkpoint)
            if not p.is_file():
                raise UsageError(f"--checkpoint: no file at {p}")
            if p.stat().st_size > MAX_CHECKPOINT_BYTES:
                raise UsageError(f"--checkpoint: {p} is larger than {MAX_CHECKPOINT_BYTES} bytes")
            run["checkpoint"], run["checkpoint_sha256"] = str(p.resolve()), sha256_bytes(p.read_bytes())
        return run

    def versions(self) -> list[tuple[int, dict]]:
        index = self.require()
        return sorted(((int(v), e) for v, e in index["versions"].items()))

    # -- aliases ----------------------------------------------------------------------------

    def set_alias(self, alias: str, version: int, building: str | None = None) -> int | None:
        """Point an alias at a version (by hand: any alias but champion); the previous version."""
        check_alias(alias)
        building = check_building(building)
        if alias == GATED:
            raise UsageError(f"alias {GATED!r} is set by `liftshield promote` only (the gate, or its "
                             "--override --reason), never by hand")
        with self.lock():
            return self.assign(alias, version, building)

    def assign(self, alias: str, version: int, building: str | None, **audit_fields) -> int | None:
        """Set an alias and audit it (call under the lock; the gate calls this for champion)."""
        index = self.require()
        self.entry(index, version)
        scope = index["aliases"]["buildings"].setdefault(building, {}) if building else index["aliases"]["site"]
        previous = scope.get(alias)
        scope[alias] = version
        self._save(index)
        self.audit("alias", alias=alias, version=version, previous=previous, building=building,
                   **audit_fields)
        return previous

    def resolve(self, alias: str, building: str | None = None, index: dict | None = None) -> int | None:
        """The version an alias names for a building (its own alias, else the site's), or None."""
        index = index or self.require()
        aliases = index["aliases"]
        if building and alias in aliases["buildings"].get(building, {}):
            return aliases["buildings"][building][alias]
        return aliases["site"].get(alias)

    def aliases_of(self, version: int, index: dict | None = None) -> list[str]:
        index = index or self.require()
        out = [f"{a} (site)" for a, v in index["aliases"]["site"].items() if v == version]
        for b, scope in sorted(index["aliases"]["buildings"].items()):
            out += [f"{a} (building {b})" for a, v in scope.items() if v == version]
        return out

    # -- evidence ---------------------------------------------------------------------------

    def evidence_dir(self, version: int) -> Path:
        return self.version_dir(version) / "evidence"

    def evidence_files(self, version: int) -> list[Path]:
        d = self.evidence_dir(version)
        return sorted(d.iterdir()) if d.is_dir() else []

    def record_gate(self, version: int, stem: str, evidence: dict, markdown: str) -> tuple[Path, Path]:
        """Keep one promotion attempt's evidence with the version (call under the lock)."""
        d = self.evidence_dir(version)
        json_path, md_path = d / f"{stem}.json", d / f"{stem}.md"
        write_json(json_path, evidence)
        atomic_write(md_path, markdown.encode())
        index = self.require()
        self.entry(index, version)["gate"] = {
            "verdict": evidence["verdict"], "time": evidence["time"],
            "building": evidence.get("building"), "evidence": str(json_path.relative_to(self.root)),
        }
        self._save(index)
        return json_path, md_path


def _json_or_none(text: str | None):
    if text is None:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


def default_root(flag: str | None) -> Path:
    return Path(flag or os.environ.get(ENV) or DEFAULT_DIR)
