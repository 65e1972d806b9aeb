"""The ONNX policy runner: onnxruntime on one CPU thread, no torch (a deployed controller installs
without it). The file's metadata must match the building and name an observation layout this
build encodes (the runner then builds exactly that layout); a mismatch is refused with one line,
never guessed. The graph itself is held to its metadata at load: its declared input and output
shapes, and one probe run on a zero observation, so a file whose real input size disagrees with
what it claims is refused at startup, not on every decision after it.

The file is read once: `OnnxPolicy(path, config, data=...)` builds from bytes already read (and
checked against the manifest), and `for_config` re-checks the same session against another
building config, so nothing on disk is ever read again behind the operator's back."""

from __future__ import annotations

import copy
import hashlib
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..sim.config import BuildingConfig
from ..sim.observation import OBS_VERSIONS, Observer, obs_dim
from ..sim.state import BuildingState

INPUT, OUTPUT = "obs", "q_values"
META_PREFIX = "liftshield."
REQUIRED = ("obs_version", "n_floors", "n_elevators", "obs_dim")


def _session(data: bytes, path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3  # errors only: a bad file is reported by us, in one line
    try:
        return ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own Fail/InvalidGraph/... kinds
        first = str(err).strip().splitlines()[0][:160] if str(err).strip() else type(err).__name__
        raise UsageError(f"{path}: not a loadable ONNX model ({first})") from None


class OnnxPolicy:
    """A dispatcher backed by an exported Q-network: each car goes to its argmax floor."""

    def __init__(self, path: str | Path, config: BuildingConfig, data: bytes | None = None):
        self.path = Path(path)
        if data is None:
            try:
                data = self.path.read_bytes()
            except OSError as err:
                raise UsageError(f"{self.path}: cannot read ONNX file ({err.strerror})") from None
        self.model_id = hashlib.sha256(data).hexdigest()[:12]
        self.session = _session(data, self.path)
        raw = self.session.get_modelmeta().custom_metadata_map
        self.metadata = {k[len(META_PREFIX):]: v for k, v in raw.items() if k.startswith(META_PREFIX)}
        self.version = self._check(config)
        self._check_graph(config)
        self.config = config
        self.observer = Observer(config, self.version)

    def for_config(self, config: BuildingConfig) -> "OnnxPolicy":
        """The same loaded graph checked against another building config (no file read)."""
        if config == self.config:
            return self.fresh()
        version = self._check(config)
        twin = copy.copy(self)
        twin.config, twin.version, twin.observer = config, version, Observer(config, version)
        return twin

    def _check(self, config: BuildingConfig) -> int:
        missing = [k for k in REQUIRED if k not in self.metadata]
        if missing:
            raise UsageError(f"{self.path}: not a liftshield policy (metadata lacks {', '.join(missing)})")
        try:
            have = {k: int(self.metadata[k]) for k in REQUIRED}
        except ValueError:
            raise UsageError(f"{self.path}: malformed liftshield metadata") from None
        version = have["obs_version"]
        if version not in OBS_VERSIONS:
            raise UsageError(f"{self.path}: model uses observation layout v{version}, this build encodes "
                             + " or ".join(f"v{v}" for v in OBS_VERSIONS))
        want = {"obs_version": version, "n_floors": config.n_floors, "n_elevators": config.n_elevators,
                "obs_dim": obs_dim(config.n_floors, config.n_elevators, version)}
        bad = [f"{k} {have[k]} (building/build: {want[k]})" for k in REQUIRED if have[k] != want[k]]
        if bad:
            raise UsageError(f"{self.path}: model does not match the building: {'; '.join(bad)}")
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in inputs] != [INPUT] or [o.name for o in outputs] != [OUTPUT]:
            raise UsageError(f"{self.path}: expected one input {INPUT!r} and one output {OUTPUT!r}")
        return version

    def _check_graph(self, config: BuildingConfig) -> None:
        """The graph's own shapes, declared and real, against its metadata (and so the building)."""
        n, d, nf = config.n_elevators, int(self.metadata["obs_dim"]), config.n_floors
        for what, arg, want in (("input", self.session.get_inputs()[0], (n, d)),
                                ("output", self.session.get_outputs()[0], (n, nf))):
            shape = list(arg.shape)
            # Only the batch axis may be symbolic; a fixed axis must say what the metadata says.
            fixed = [s if isinstance(s, int) else None for s in shape[1:]]
            if len(shape) != 3 or any(s is not None and s != w for s, w in zip(fixed, want)):
                raise UsageError(f"{self.path}: graph {what} {arg.name!r} has shape {shape}, its "
                                 f"metadata says [batch, {want[0]}, {want[1]}]")
            if arg.type != "tensor(float)":
                raise UsageError(f"{self.path}: graph {what} {arg.name!r} is {arg.type}, not float32")
        try:  # the real sizes: one zero observation through the graph
            q = self.session.run([OUTPUT], {INPUT: np.zeros((1, n, d), np.float32)})[0]
        except Exception as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
            raise UsageError(f"{self.path}: graph refuses an input of its metadata's shape "
                             f"[1, {n}, {d}] ({first})") from None
        if np.shape(q) != (1, n, nf):
            raise UsageError(f"{self.path}: graph output has shape {list(np.shape(q))} for one "
                             f"observation, its metadata says [1, {n}, {nf}]")

    def fresh(self) -> "OnnxPolicy":
        """The same session with its own memory (one per building served)."""
        twin = copy.copy(self)
        twin.observer = Observer(self.config, self.version)
        return twin

    def reset(self, seed: int = 0) -> None:
        self.observer.reset()

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values for (batch, n_elevators, obs_dim) or one (n_elevators, obs_dim) observation."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 2
        if single:
            x = x[None]
        n, d = self.config.n_elevators, self.observer.dim
        if x.ndim != 3 or x.shape[1:] != (n, d):
            raise UsageError(f"q_values: expected observations of shape (batch, {n}, {d}), got {obs.shape}")
        q = self.session.run([OUTPUT], {INPUT: np.ascontiguousarray(x)})[0]
        return q[0] if single else q

    def decide(self, state: BuildingState) -> list[int]:
        return [int(a) for a in self.q_values(self.observer.observe(state)).argmax(axis=1)]
