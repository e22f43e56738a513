"""feddpr_core.hashing: the one byte encoding of parameter vectors."""
import hashlib

import numpy as np

from feddpr_core.config import load_config
from feddpr_core.hashing import config_hash, model_hash, param_checksum


def test_model_hash_is_sha256_of_float32_little_endian():
    v = np.array([1.0, -2.5, 3.25], dtype=np.float32)
    assert model_hash(v) == hashlib.sha256(v.astype("<f4").tobytes()).hexdigest()
    assert model_hash(v.astype(">f4")) == model_hash(v)       # byte order of memory irrelevant
    assert model_hash(v.astype(np.float64)) == model_hash(v)  # wire format is float32
    assert model_hash(np.stack([v, v])[:, 0]) == model_hash(np.full(2, 1.0, np.float32))
    assert param_checksum(v) == model_hash(v)
    assert model_hash(v + 1) != model_hash(v)


def test_config_hash_changes_with_any_value():
    a = load_config()
    assert config_hash(a) == config_hash(load_config())
    assert config_hash(a) != config_hash(load_config(overrides=["fl.seed=1"]))
