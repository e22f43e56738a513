"""Digests shared by every package: model hashes, upload checksums, config hashes.

They live in ``feddpr_core`` because it is the root of the dependency chain: the clients
(``feddpr_agents``) compute the checksum they upload and the server (``feddpr_server``)
recomputes it, and neither may import the other. Defining the byte encoding once here is
what makes an in-process run and a node-graph run report the same final-model hash.

The encoding of a parameter vector is its flat float32 little-endian bytes, whatever the
machine's byte order or the array's memory layout.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping, Sequence

import numpy as np


def _float32_le_bytes(params: Any) -> bytes:
    flat = np.asarray(params)
    if flat.dtype != np.float32:
        # A float64 vector would hash differently from what goes over the wire; the wire
        # format is float32, so that is what is hashed.
        flat = flat.astype(np.float32)
    return np.ascontiguousarray(flat.reshape(-1), dtype="<f4").tobytes()


def model_hash(params: Any) -> str:
    """SHA-256 hex digest of a flat parameter vector (float32, little-endian)."""
    return hashlib.sha256(_float32_le_bytes(params)).hexdigest()


def param_checksum(params: Any) -> str:
    """Checksum a client attaches to an upload; the server recomputes and compares it.

    Same digest as ``model_hash``, so a client can also verify the global model it received.
    """
    return model_hash(params)


# The sections the sim is configured with, whose hash rides on every fleet observation.
OBSERVATION_SECTIONS = ("env", "fl")


def config_hash(cfg: Any, sections: Sequence[str] | None = None) -> str:
    """SHA-256 hex digest of a configuration's canonical JSON (sorted keys).

    Accepts an ``ExperimentConfig`` or a nested/flat mapping of plain values. Options in
    ``config.HASH_NEUTRAL_DEFAULTS`` are left out while they hold their neutral value.
    ``sections`` hashes those sections only (the sim's env and fl, on its observations).
    """
    from feddpr_core.config import HASH_NEUTRAL_DEFAULTS, to_nested_dict  # config is optional

    if not isinstance(cfg, Mapping):
        cfg = to_nested_dict(cfg)
    cfg = {section: dict(values) if isinstance(values, Mapping) else values
           for section, values in cfg.items() if sections is None or section in sections}
    for dotted, neutral in HASH_NEUTRAL_DEFAULTS.items():   # options newer than the results
        section, key = dotted.split(".")
        if isinstance(cfg.get(section), Mapping) and cfg[section].get(key, neutral) == neutral:
            cfg[section].pop(key, None)
    text = json.dumps(cfg, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
