"""Atomic checkpoints: round trip, truncation, crash during write."""
import numpy as np
import pytest

import feddpr_server.checkpoint as ckpt
from feddpr_server.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


def _state(round_index=3):
    rng = np.random.default_rng(round_index)
    return {
        "round": round_index,
        "theta_global": rng.normal(size=1000).astype(np.float32),
        "schedule": {"name": "variance_adaptive", "mu_by_round": [5e-3, 4e-3],
                     "spread_ema": None, "reference": 0.25},
        "clients": {0: {"beta": np.float32(1.5), "adam": (np.ones(3), 2)},
                    1: {"beta": np.float32(0.5), "adam": (np.zeros(3), 2)}},
        "rng": {"bit_generator": "PCG64",
                "state": {"state": 2 ** 127 + 12345, "inc": 2 ** 100}},
        "episodes": 9, "metrics": [{"round": 0, "eval_ee": 1.25, "train_ee": None}],
        "blob": b"\x00\x01", "nan": float("nan"), "__weird": 1,
    }


def test_round_trip_preserves_values_and_types(tmp_path):
    path = tmp_path / "ckpt.npz"
    state = _state()
    save_checkpoint(path, state)
    back = load_checkpoint(path)
    assert back["round"] == 3 and back["episodes"] == 9
    assert back["theta_global"].dtype == np.float32
    assert back["theta_global"].tobytes() == state["theta_global"].tobytes()
    assert set(back["clients"]) == {0, 1}                       # int keys kept
    assert isinstance(back["clients"][0]["beta"], np.float32)
    assert isinstance(back["clients"][0]["adam"], tuple)
    assert back["rng"]["state"]["state"] == 2 ** 127 + 12345    # big ints exact
    assert back["schedule"] == state["schedule"]
    assert back["metrics"] == state["metrics"]
    assert back["blob"] == b"\x00\x01" and np.isnan(back["nan"]) and back["__weird"] == 1


def test_truncated_file_raises_clear_error(tmp_path):
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, _state())
    data = path.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 5):
        path.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="truncated or corrupt|integrity"):
            load_checkpoint(path)


def test_flipped_byte_fails_integrity(tmp_path):
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, _state())
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        load_checkpoint(path)


def test_crash_during_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, _state(1))

    def half_write_then_die(fh, **arrays):
        fh.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(ckpt.np, "savez", half_write_then_die)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, _state(2))
    monkeypatch.undo()
    assert load_checkpoint(path)["round"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.npz"]  # temp file cleaned up


def test_unsupported_values_and_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="state.bad: cannot checkpoint"):
        save_checkpoint(tmp_path / "x.npz", {"bad": object()})
    with pytest.raises(CheckpointError, match="object arrays"):
        save_checkpoint(tmp_path / "x.npz", {"bad": np.array([object()])})
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.npz")
    (tmp_path / "other.npz").write_bytes(b"")
    np.savez(tmp_path / "other.npz", x=np.ones(2))
    with pytest.raises(CheckpointError, match="not a feddpr checkpoint"):
        load_checkpoint(tmp_path / "other.npz")


def test_a_version_1_checkpoint_resumes_with_its_rows_named_by_uav_id(tmp_path, monkeypatch):
    """Version 1 named UAVs by 0-based row in its metric rows; they load 1-based."""
    from feddpr_server import checkpoint

    rows = [{"round": 0, "participants": [0, 2], "eval_ee_uav0": 1.5, "eval_reward_uav2": -3.0,
             "eval_ee": 2.0}]
    monkeypatch.setattr(checkpoint, "VERSION", 1)
    checkpoint.save_checkpoint(tmp_path / "v1.npz", {"metrics_rows": rows, "round": 1})
    monkeypatch.undo()
    (row,) = checkpoint.load_checkpoint(tmp_path / "v1.npz")["metrics_rows"]
    assert row == {"round": 0, "participants": [1, 3], "eval_ee_uav1": 1.5,
                   "eval_reward_uav3": -3.0, "eval_ee": 2.0}
    checkpoint.save_checkpoint(tmp_path / "v2.npz", {"metrics_rows": [row]})
    assert checkpoint.load_checkpoint(tmp_path / "v2.npz")["metrics_rows"] == [row]  # as is
