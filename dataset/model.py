"""The exact simulation model a demo was recorded with, stored inside the demo file.

`MjSpec.to_xml()` alone is not enough to re-simulate a recording: it prints quaternions at 6 digits
(enough to make a replay diverge by metres once contacts differ) and names meshes by absolute paths on
the recording machine. So every recording carries a `StoredModel`:

- `mjb`: the compiled model as MuJoCo's binary (`mj_saveModel`), which holds the compiled meshes,
  textures and every number bit for bit; `load_model` turns it back into the very same `MjModel` on
  any machine with a compatible MuJoCo, with no file access;
- `mjcf`: the source MJCF (for people and for robomimic's `model_file` convention);
- `assets`: SHA-256 of every file the MJCF refers to (meshes), keyed by file name;
- `versions`: the packages that produced it (mujoco, gymnasium-robotics, cobalt).

`sha256` of the MJB names the model: one file stores each distinct model once (`models/<sha256>`),
and each demo refers to it by its `model_hash` attribute.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

MODELS_GROUP = "models"  # top-level HDF5 group (robomimic reads only data/ and mask/)
_FILE_ATTR = re.compile(r'\bfile="([^"]+)"')
_PACKAGES = ("mujoco", "gymnasium-robotics", "cobalt-teleop")


class ModelMissingError(LookupError):
    """A demo refers to a model that its file does not contain."""


@dataclass(frozen=True)
class StoredModel:
    mjb: bytes
    mjcf: str = ""
    assets: dict[str, str] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    @functools.cached_property
    def sha256(self) -> str:
        """Once per instance: every demo written names its model by it (a 3 MB hash each time)."""
        return hashlib.sha256(self.mjb).hexdigest()

    def meta_json(self) -> str:
        return json.dumps({"mjcf": self.mjcf, "assets": self.assets, "versions": self.versions})

    @classmethod
    def from_parts(cls, mjb: bytes, meta_json: str) -> StoredModel:
        meta = json.loads(meta_json) if meta_json else {}
        return cls(mjb, meta.get("mjcf", ""), meta.get("assets", {}), meta.get("versions", {}))


def package_versions() -> dict[str, str]:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = ""
    return out


def asset_hashes(mjcf: str) -> dict[str, str]:
    """SHA-256 of each file an MJCF names (`file="..."`), by base name; missing files are skipped."""
    out = {}
    for name in sorted(set(_FILE_ATTR.findall(mjcf))):
        path = Path(name)
        if path.is_file():
            out[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def store_model(model: Any, mjcf: str = "") -> StoredModel:
    """A `StoredModel` of a compiled `mujoco.MjModel` (and the MJCF it came from)."""
    import mujoco

    buf = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return StoredModel(buf.tobytes(), mjcf, asset_hashes(mjcf), package_versions())


def load_model(mjb: bytes) -> Any:
    """The `mujoco.MjModel` of MJB bytes, through MuJoCo's in-memory file system (no disk access)."""
    import mujoco

    return mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": bytes(mjb)})


def write_model(root: Any, model: StoredModel) -> str:
    """Store `model` once under `models/<sha256>` of an open h5py file; returns its hash."""
    key = model.sha256
    group = root.require_group(MODELS_GROUP)
    if key not in group:
        # gzip halves the MJB (3.0 -> 1.4 MB for lift); it is read once per replay or render.
        ds = group.create_dataset(key, data=np.frombuffer(model.mjb, dtype=np.uint8), compression="gzip")
        ds.attrs["meta"] = model.meta_json()
    return key


def read_model(root: Any, key: str) -> StoredModel:
    """The model `key` of an open h5py file (`ModelMissingError` when absent)."""
    group = root.get(MODELS_GROUP)
    if not key or group is None or key not in group:
        raise ModelMissingError(f"model {key or '(none)'} is not stored in {root.file.filename}")
    ds = group[key]
    meta = ds.attrs.get("meta", "")
    return StoredModel.from_parts(ds[()].tobytes(), meta.decode() if isinstance(meta, bytes) else meta)
