"""Model manifests: `models/NAME.manifest.json` beside `NAME.onnx` records the file's sha256 and
size. A controller refuses a model whose bytes do not match its manifest (a truncated copy, a
file swapped under a running site) before it serves a single building. (It lives here, not in
deploy/, because the controller must not import deploy: the layers flow one way.)"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..errors import UsageError


def manifest_path(model: str | Path) -> Path:
    p = Path(model)
    return p.with_name(p.stem + ".manifest.json")


def check_manifest(model: str | Path, required: bool = False, data: bytes | None = None) -> dict | None:
    """The manifest when present and matching `data` (the model's bytes, read once by the caller;
    else read here); None when absent and not `required` (UsageError when required)."""
    path = manifest_path(model)
    if not path.is_file():
        if required:
            raise UsageError(f"{model}: no manifest at {path} (a controller serves only a verified "
                             f"model; --allow-unverified to run it anyway)")
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"{path}: unreadable manifest ({err.__class__.__name__})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("sha256"), str):
        raise UsageError(f"{path}: manifest has no sha256")
    if data is None:
        data = Path(model).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest["sha256"]:
        raise UsageError(f"{model}: sha256 {digest[:12]} does not match its manifest "
                         f"({manifest['sha256'][:12]})")
    if "bytes" in manifest and manifest["bytes"] != len(data):
        raise UsageError(f"{model}: {len(data)} bytes, its manifest says {manifest['bytes']}")
    return manifest
