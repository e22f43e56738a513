"""Atomic, self-verifying checkpoints of a run: one ``.npz`` file per checkpoint.

``save_checkpoint(path, state)`` takes a nested state (dicts, lists, tuples, numpy arrays and
scalars, Python scalars, strings, bytes, None) and writes it so that a crash at any moment
leaves either the previous checkpoint or the new one, never a mixture:

1. the file is written to a temporary name in the same directory (same filesystem),
2. flushed and fsync'ed,
3. ``os.replace``'d over the old one (atomic on POSIX), then the directory is fsync'ed.

File layout (a zip written by ``np.savez``, read with ``allow_pickle=False``):
- ``a0``, ``a1``, ... : the arrays of the state, in encounter order;
- ``__meta__`` : uint8 JSON with ``format``, ``version``, ``tree`` (the state with every array
  replaced by a reference) and ``digest``, the SHA-256 over the tree JSON and every array's
  name, dtype, shape and bytes.

``load_checkpoint`` refuses anything it cannot fully verify (truncated zip, missing member,
digest mismatch) with ``CheckpointError``, so a half-written file is never taken as valid.

Version 2 names UAVs by their 1-based ids in the metric rows it holds (``participants``,
``eval_<metric>_uav<j>``), as ``metrics.csv`` does; a version-1 checkpoint named them by
0-based row and is read as if written by version 2, so an older run resumes.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import re

import numpy as np

from feddpr_core.run_identity import is_run_id, new_run_id

FORMAT = "feddpr-checkpoint"
VERSION = 2
_PER_UAV_COLUMN = re.compile(r"^(eval_\w+_uav)(\d+)$")
_META = "__meta__"


class CheckpointError(RuntimeError):
    """A checkpoint cannot be written (unsupported value) or read (corrupt, truncated)."""


def _encode(value: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise CheckpointError(f"{where}: object arrays cannot be checkpointed")
        key = f"a{len(arrays)}"
        arrays[key] = np.ascontiguousarray(value)
        return {"__ndarray__": key}
    if isinstance(value, np.generic):
        # A 0-d array keeps the exact dtype (np.float32 stays np.float32).
        key = f"a{len(arrays)}"
        arrays[key] = np.asarray(value)
        return {"__ndarray__": key, "scalar": True}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, bytes):
        return {"__bytes__": value.hex()}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if all(isinstance(k, str) and not k.startswith("__") for k in value):
            return {k: _encode(v, arrays, f"{where}.{k}") for k, v in value.items()}
        # Non-string keys (e.g. UAV ids) would become strings in plain JSON: keep them typed.
        return {"__dict__": [[_encode(k, arrays, f"{where}<key>"),
                              _encode(v, arrays, f"{where}[{k!r}]")] for k, v in value.items()]}
    raise CheckpointError(f"{where}: cannot checkpoint a value of type {type(value).__name__} "
                          "(convert it to numpy arrays / plain Python values)")


def _decode(node: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(node, list):
        return [_decode(v, arrays) for v in node]
    if not isinstance(node, dict):
        return node
    if "__ndarray__" in node:
        array = arrays[node["__ndarray__"]]
        return array[()] if node.get("scalar") else array
    if "__bytes__" in node:
        return bytes.fromhex(node["__bytes__"])
    if "__tuple__" in node:
        return tuple(_decode(v, arrays) for v in node["__tuple__"])
    if "__dict__" in node:
        return {_freeze(_decode(k, arrays)): _decode(v, arrays) for k, v in node["__dict__"]}
    return {k: _decode(v, arrays) for k, v in node.items()}


def _freeze(key: Any) -> Any:
    return tuple(_freeze(k) for k in key) if isinstance(key, (list, tuple)) else key


def _digest(tree_json: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(tree_json.encode("utf-8"))
    for name in sorted(arrays):
        array = arrays[name]
        h.update(f"|{name}|{array.dtype.str}|{array.shape}|".encode("utf-8"))
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # not supported on this platform/filesystem; the rename is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, write: Any) -> None:
    """Call ``write(fileobj)`` on a temp file beside ``path``, fsync, then rename over ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(target.parent)


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Atomically write ``state`` to ``path`` (conventionally ``*.npz``)."""
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint state must be a dict, got {type(state).__name__}")
    arrays: dict[str, np.ndarray] = {}
    tree = _encode(state, arrays, "state")
    tree_json = json.dumps(tree, sort_keys=True)
    meta = {"format": FORMAT, "version": VERSION, "tree": tree_json,
            "digest": _digest(tree_json, arrays)}
    meta_bytes = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    atomic_write_bytes(path, lambda fh: np.savez(fh, **arrays, **{_META: meta_bytes}))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and verify a checkpoint; raise ``CheckpointError`` unless it is complete and intact."""
    source = Path(path)
    if not source.exists():
        raise FileNotFoundError(f"no checkpoint at {source}")
    try:
        with np.load(source, allow_pickle=False) as archive:
            if _META not in archive.files:
                raise CheckpointError(f"{source} is not a feddpr checkpoint (no {_META})")
            meta = json.loads(archive[_META].tobytes().decode("utf-8"))
            arrays = {name: archive[name] for name in archive.files if name != _META}
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError,
            UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"checkpoint {source} is truncated or corrupt: {exc}") from exc
    if meta.get("format") != FORMAT or meta.get("version") not in (1, VERSION):
        raise CheckpointError(f"{source} has format {meta.get('format')!r} version "
                              f"{meta.get('version')!r}; expected {FORMAT!r} v{VERSION}")
    tree_json = meta["tree"]
    if _digest(tree_json, arrays) != meta.get("digest"):
        raise CheckpointError(f"checkpoint {source} failed its integrity check (digest "
                              "mismatch): it is corrupt")
    try:
        state = _decode(json.loads(tree_json), arrays)
    except KeyError as exc:
        raise CheckpointError(f"checkpoint {source} references a missing array {exc}") from exc
    return _from_version_1(state) if meta["version"] == 1 else state


def _from_version_1(state: Any) -> Any:
    """Rename a version-1 state's metric rows to 1-based UAV ids (see the module's doc)."""
    if not isinstance(state, dict) or "metrics_rows" not in state:
        return state

    def one_based(row: dict) -> dict:
        renamed = {}
        for key, value in row.items():
            match = _PER_UAV_COLUMN.match(key)
            renamed[f"{match[1]}{int(match[2]) + 1}" if match else key] = value
        if renamed.get("participants") is not None:
            renamed["participants"] = [int(u) + 1 for u in renamed["participants"]]
        return renamed

    return {**state, "metrics_rows": [one_based(row) for row in state["metrics_rows"]]}


# ---- model files ---------------------------------------------------------------------------
def save_model(path: str | Path, params: np.ndarray, layout: Any, **meta: Any) -> None:
    """Atomically write one flat model with its layout as ``.npz`` (no pickle needed to read).

    Members: ``params`` (P,) float32, ``names`` (str array), ``shapes`` / ``offsets`` (JSON
    in uint8), ``meta`` (JSON in uint8: sha256, obs_dim, action_dim, policy_size and ``meta``).
    """
    from feddpr_core.hashing import model_hash

    flat = np.ascontiguousarray(params, dtype=np.float32).reshape(-1)
    if flat.size != layout.total_size:
        raise CheckpointError(f"model has {flat.size} parameters, layout needs "
                              f"{layout.total_size}")
    info = {"sha256": model_hash(flat), "obs_dim": layout.obs_dim,
            "action_dim": layout.action_dim, "policy_size": layout.policy_size,
            "policy_hidden": list(layout.policy_hidden), "value_hidden": list(layout.value_hidden),
            **meta}

    def as_json(value: Any) -> np.ndarray:
        return np.frombuffer(json.dumps(value).encode("utf-8"), dtype=np.uint8)

    arrays = {"params": flat, "names": np.array(layout.names, dtype=str),
              "shapes": as_json([list(s) for s in layout.shapes]),
              "offsets": as_json(list(layout.offsets)), "meta": as_json(info)}
    atomic_write_bytes(path, lambda fh: np.savez(fh, **arrays))


def load_model(path: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """(params (P,) float32, info) from ``save_model``; info has names, shapes, offsets, meta."""
    from feddpr_core.hashing import model_hash

    try:
        with np.load(path, allow_pickle=False) as archive:
            params = archive["params"]
            info = json.loads(archive["meta"].tobytes().decode("utf-8"))
            info["names"] = [str(n) for n in archive["names"]]
            info["shapes"] = [tuple(s) for s in json.loads(archive["shapes"].tobytes())]
            info["offsets"] = json.loads(archive["offsets"].tobytes())
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as exc:
        raise CheckpointError(f"model file {path} is truncated or corrupt: {exc}") from exc
    if model_hash(params) != info.get("sha256"):
        raise CheckpointError(f"model file {path} failed its SHA-256 check")
    return params, info


@dataclass(frozen=True)
class RunPaths:
    """The files of one run directory (numpy only: launch files and tools read it too)."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoint.npz"

    @property
    def round_timing(self) -> Path:
        """JSON lines, one per closed round of the graph's server: when, how long, who.

        Wall-clock times are kept out of metrics.csv (it is byte-identical between runs of
        the same numbers); this is where a tool finds them instead of the server's log.
        """
        return self.root / "round_timing.jsonl"

    @property
    def models(self) -> Path:
        return self.root / "models"

    @property
    def run_id(self) -> Path:
        return self.root / "run_id"

    def run_identity(self, keep: bool, given: str = "") -> str:
        """Return this run's id: ``given``, else the saved one (``keep``), else a new one.

        ``keep`` is a resumed run. A random 16-hex-digit id (run_identity.py), written to
        ``<run>/run_id``. The server sends it with every model and status and refuses uploads
        made for another run (``foreign_run``); signed uploads cover it, so a signature
        cannot be replayed into another run.
        """
        saved = self.saved_run_id() if keep and not given else ""
        if saved:
            return saved
        identity = given or new_run_id()
        self.run_id.write_text(identity + "\n", encoding="utf-8")
        return identity

    def saved_run_id(self) -> str:
        """Return the run id on file, or '' (no run here yet)."""
        try:
            text = self.run_id.read_text(encoding="utf-8").strip()
        except OSError:
            return ""
        return text if is_run_id(text) else ""

    def global_model(self) -> Path:
        return self.models / "global.npz"

    def uav_model(self, uav: int) -> Path:
        return self.models / f"uav{uav}.npz"

    @classmethod
    def of_model(cls, model: str | Path) -> "RunPaths":
        """Return the paths of the run a model file (``<run>/models/*.npz``) belongs to."""
        return cls(Path(model).parent.parent)
