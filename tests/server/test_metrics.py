"""Metrics CSV and summary JSON."""
import json

import numpy as np
import pytest

from feddpr_server.metrics import (SUMMARY_KEYS, MetricsLog, eval_row, metrics_columns,
                                   read_metrics_csv, read_summary, write_summary)


def test_columns_include_per_uav_eval():
    cols = metrics_columns(2)
    assert cols[:5] == ("round", "mu_global", "participants", "bytes_down", "bytes_up")
    for c in ("train_ee", "train_aoi", "train_reward", "eval_ee", "eval_aoi", "eval_aoi_all",
              "eval_reward", "eval_ee_uav1", "eval_ee_uav2", "eval_aoi_uav2",
              "eval_reward_uav1"):
        assert c in cols
    assert "eval_ee_uav0" not in cols and "eval_ee_uav3" not in cols   # UAVs 1 and 2


def test_rows_written_exactly_blank_when_absent(tmp_path):
    log = MetricsLog(tmp_path / "metrics.csv", num_uavs=2)
    ev = {"ee": np.float64(1.1), "aoi": 30.0, "aoi_all": 40.0, "reward": -5.5,
          "ee_per_uav": np.array([1.0, 1.2]), "aoi_per_uav": [29.0, 31.0],
          "reward_per_uav": [-5.0, -6.0]}
    log.append({"round": 0, "mu_global": 5e-3, "participants": (1, 2), "bytes_down": 8,
                "bytes_up": 8, "train_ee": 0.1 + 0.2, "train_aoi": 3.0, "train_reward": -1.0,
                **eval_row(ev)})
    log.append({"round": 1, "mu_global": 4e-3, "participants": [1], "bytes_down": 8,
                "bytes_up": 4, "train_ee": float("nan")})
    log.write()
    rows = read_metrics_csv(tmp_path / "metrics.csv")
    assert len(rows) == 2
    assert float(rows[0]["train_ee"]) == 0.1 + 0.2           # repr round-trips exactly
    assert rows[0]["participants"] == "1 2" and rows[0]["eval_ee_uav2"] == "1.2"
    assert rows[1]["eval_ee"] == "" and rows[1]["train_ee"] == ""
    with pytest.raises(ValueError, match="increasing"):
        log.append({"round": 1})
    with pytest.raises(KeyError, match="unknown"):
        log.append({"round": 2, "bogus": 1})
    restored = MetricsLog(tmp_path / "again.csv", num_uavs=2)
    restored.load_state(log.state())
    restored.write()
    assert (tmp_path / "again.csv").read_bytes() == (tmp_path / "metrics.csv").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.csv", "metrics.csv"]


def test_summary_requires_keys_and_is_plain_json(tmp_path):
    with pytest.raises(KeyError, match="lacks"):
        write_summary(tmp_path / "s.json", {"complete": True})
    summary = {k: None for k in SUMMARY_KEYS}
    summary.update(complete=False, param_count=np.int64(5), final_eval={"ee": np.float32(2)},
                   wall_time_s=float("inf"))
    write_summary(tmp_path / "s.json", summary)
    back = read_summary(tmp_path / "s.json")
    assert back["param_count"] == 5 and back["final_eval"] == {"ee": 2.0}
    assert back["wall_time_s"] is None and back["complete"] is False
    json.loads((tmp_path / "s.json").read_text())  # strict JSON


def test_round_timing_lines_read_back_in_order(tmp_path):
    from feddpr_server.metrics import append_round_timing, read_round_timing

    path = tmp_path / "round_timing.jsonl"
    assert read_round_timing(path) == []                       # no round closed yet
    append_round_timing(path, 0, 100.5, 2.25, (1, 2, 3))
    append_round_timing(path, 1, 103.0, 2.5, [1, 3])
    assert read_round_timing(path) == [
        {"round": 0, "closed_at_unix_s": 100.5, "duration_s": 2.25, "uav_ids": [1, 2, 3]},
        {"round": 1, "closed_at_unix_s": 103.0, "duration_s": 2.5, "uav_ids": [1, 3]}]
