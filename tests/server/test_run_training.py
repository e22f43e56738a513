"""In-process Algorithm 1: determinism, resume bit for bit, outputs, every method."""
import json

import numpy as np
import pytest

from feddpr_server.checkpoint import load_checkpoint, load_model
from feddpr_server.metrics import SUMMARY_KEYS, metrics_columns, read_metrics_csv
from feddpr_server.trainer import Progress, StopTraining, TrainingError, run_training
from feddpr_core.config import load_config
from feddpr_core.hashing import model_hash

TINY = [
    "env.num_uavs=2", "fl.min_clients=2", "env.num_ues=10", "env.episode_steps=20",
    "env.obstacles_min=2", "env.obstacles_max=4", "fl.rounds=3", "fl.local_iterations=2",
    "fl.eval_interval=2", "ppo.policy_hidden=[16,8]", "ppo.value_hidden=[16]",
    "ppo.batch_size=16", "ppo.epochs=2",
]


def tiny(*extra):
    return load_config(overrides=[*TINY, *extra])


def test_same_seed_same_model_and_outputs_valid(tmp_path):
    cfg = tiny()
    seen = []
    a = run_training(cfg, tmp_path / "a", progress=seen.append)
    b = run_training(cfg, tmp_path / "b")
    assert a["complete"] and b["complete"]
    assert a["final_model_sha256"] == b["final_model_sha256"]
    assert (tmp_path / "a/metrics.csv").read_bytes() == (tmp_path / "b/metrics.csv").read_bytes()

    run = tmp_path / "a"
    for name in ("config.yaml", "metrics.csv", "summary.json", "checkpoint.npz",
                 "models/global.npz", "models/uav1.npz", "models/uav2.npz"):
        assert (run / name).is_file(), name
    summary = json.loads((run / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(summary) and summary["rounds_completed"] == 3
    assert load_config(run / "config.yaml") == cfg
    params, info = load_model(run / "models/global.npz")
    assert model_hash(params) == summary["final_model_sha256"] == info["sha256"]
    assert params.size == summary["param_count"] == len(params)
    copy = 4 * summary["param_count"]
    assert summary["bytes_down"] == summary["bytes_up"] == 3 * 2 * copy

    rows = read_metrics_csv(run / "metrics.csv")
    assert list(rows[0]) == list(metrics_columns(2))
    assert [int(r["round"]) for r in rows] == [0, 1, 2, 3]
    evals = [r["round"] for r in rows if r["eval_reward"] != ""]
    assert evals == ["0", "2", "3"]                        # round 0, every 2, the end
    assert rows[3]["train_reward"] == "" and rows[1]["eval_ee_uav2"] == ""
    assert rows[0]["participants"] == "1 2" and int(rows[0]["bytes_up"]) == 2 * copy
    assert float(rows[0]["mu_global"]) == pytest.approx(5e-3)
    assert all(np.isfinite(float(rows[r]["train_reward"])) for r in range(3))
    assert summary["final_eval"]["reward"] == pytest.approx(float(rows[3]["eval_reward"]))

    assert [p.round for p in seen] == [0, 1, 2]
    assert isinstance(seen[0], Progress) and seen[0].eval_reward is not None
    assert seen[1].eval_reward is None and seen[-1].eta_s == 0.0


def test_resume_after_round_1_is_bit_identical(tmp_path):
    cfg = tiny("method.mu_global_schedule=variance_adaptive")
    full = run_training(cfg, tmp_path / "full")

    def stop_after_round_1(p):
        if p.round == 1:
            raise StopTraining

    partial = run_training(cfg, tmp_path / "resumed", progress=stop_after_round_1)
    assert not partial["complete"] and partial["rounds_completed"] == 2
    on_disk = json.loads((tmp_path / "resumed/summary.json").read_text())
    assert on_disk["complete"] is False
    assert load_checkpoint(tmp_path / "resumed/checkpoint.npz")["next_round"] == 2
    assert not (tmp_path / "resumed/models").exists()

    resumed = run_training(cfg, tmp_path / "resumed")
    assert resumed["complete"]
    assert resumed["final_model_sha256"] == full["final_model_sha256"]
    assert resumed["uav_model_sha256"] == full["uav_model_sha256"]
    assert resumed["bytes_total"] == full["bytes_total"]
    assert ((tmp_path / "resumed/metrics.csv").read_bytes()
            == (tmp_path / "full/metrics.csv").read_bytes())
    # a finished run is returned as is; a different config is refused
    assert run_training(cfg, tmp_path / "resumed")["wall_time_s"] == resumed["wall_time_s"]
    with pytest.raises(TrainingError, match="different configuration"):
        run_training(tiny("fl.seed=1"), tmp_path / "resumed")
    restarted = run_training(tiny("fl.seed=1"), tmp_path / "resumed", resume=False)
    assert restarted["complete"] and restarted["final_model_sha256"] != full["final_model_sha256"]


@pytest.mark.parametrize("method", ["fedavg", "fedprox", "fedkl", "fmarl"])
def test_every_method_runs(tmp_path, method):
    cfg = tiny(f"method.name={method}", "fl.rounds=2")
    summary = run_training(cfg, tmp_path / method)
    assert summary["complete"] and summary["method"] == method
    params, _ = load_model(tmp_path / method / "models/global.npz")
    assert np.all(np.isfinite(params))


def test_different_seed_different_model(tmp_path):
    a = run_training(tiny("fl.rounds=1"), tmp_path / "a")
    b = run_training(tiny("fl.rounds=1", "fl.seed=7"), tmp_path / "b")
    assert a["final_model_sha256"] != b["final_model_sha256"]


@pytest.mark.parametrize("interval_s", [0.0, 1e9])
def test_crash_mid_round_resumes_bit_identical(tmp_path, monkeypatch, interval_s):
    # interval 0: files after every round, the crash in round 2 keeps rounds 0-1; an interval
    # longer than the run: no files between rounds, the crashed run starts over -- both end
    # on the uninterrupted run's bits, and the directory says incomplete meanwhile
    from feddpr_agents.client import LocalTrainer

    cfg = tiny()
    full = run_training(cfg, tmp_path / "full")
    real_update = LocalTrainer.update
    calls = {"n": 0}

    def crashing_update(self):
        calls["n"] += 1
        result = real_update(self)   # the clients' state has moved on when the crash comes
        if calls["n"] == 2 * cfg.fl.local_iterations + 1:   # round 2, first iteration
            raise RuntimeError("power cut")
        return result

    monkeypatch.setattr(LocalTrainer, "update", crashing_update)
    with pytest.raises(RuntimeError, match="power cut"):
        run_training(cfg, tmp_path / "crashed", checkpoint_interval_s=interval_s)
    monkeypatch.undo()
    assert json.loads((tmp_path / "crashed/summary.json").read_text())["complete"] is False
    if interval_s == 0.0:
        assert len(read_metrics_csv(tmp_path / "crashed/metrics.csv")) == 2
    else:
        assert not (tmp_path / "crashed/checkpoint.npz").exists()
    resumed = run_training(cfg, tmp_path / "crashed", checkpoint_interval_s=interval_s)
    assert resumed["final_model_sha256"] == full["final_model_sha256"]
    assert ((tmp_path / "crashed/metrics.csv").read_bytes()
            == (tmp_path / "full/metrics.csv").read_bytes())


def _poison_uav1(monkeypatch):
    from feddpr_agents.client import LocalTrainer

    real = LocalTrainer.local_params

    def poisoned(self):
        params = real(self)
        params[1, 0] = np.nan
        return params

    monkeypatch.setattr(LocalTrainer, "local_params", poisoned)


def test_refused_upload_closes_partial_round_or_fails_below_min_clients(tmp_path, monkeypatch):
    _poison_uav1(monkeypatch)
    summary = run_training(tiny("fl.min_clients=1", "fl.rounds=2"), tmp_path / "partial")
    assert summary["complete"]
    # row 1 is UAV 2: refusals name UAVs 1-based, as the topics do
    assert [(f["round"], f["uav"]) for f in summary["refused_uploads"]] == [(0, 2), (1, 2)]
    assert all(f["reason"].startswith("non_finite") for f in summary["refused_uploads"])
    rows = read_metrics_csv(tmp_path / "partial/metrics.csv")
    assert rows[0]["participants"] == "1"
    assert summary["bytes_up"] == 2 * 4 * summary["param_count"]   # one upload per round
    with pytest.raises(TrainingError, match="fl.min_clients is 2"):
        run_training(tiny("fl.rounds=2"), tmp_path / "strict")


def test_cli_runs(tmp_path, capsys):
    from feddpr_server.trainer import main

    args = ["--out", str(tmp_path / "cli")]
    for item in TINY + ["fl.rounds=1"]:
        args += ["--set", item]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "round 1/1" in out and "complete: final model" in out


def test_drift_columns_show_a_binding_proximal_term(tmp_path):
    # mu = 10 at lr 0.02 pulls 1 - 0.8^8 = 83 % of the drift back per round (8 local steps;
    # the gradient clip takes part of it): local_drift must show it, and the paper's mu =
    # 1e-3 (0.02 %) must not. Round 0 compares like with like: every run starts from theta0.
    def drift(out, *overrides):
        run_training(tiny(*overrides), tmp_path / out)
        rows = read_metrics_csv(tmp_path / out / "metrics.csv")[:3]
        return np.array([[r["local_drift"], r["global_step"]] for r in rows], dtype=float)

    fedavg = drift("fedavg", "method.name=fedavg")
    paper = drift("paper", "method.name=fedprox", "method.fedprox_mu=0.001")
    bound = drift("bound", "method.name=fedprox", "method.fedprox_mu=10.0")
    assert np.all(fedavg > 0) and np.all(np.isfinite(fedavg))
    assert np.all(fedavg[:, 1] <= fedavg[:, 0] + 1e-12)   # the mean of 2 moves no further
    np.testing.assert_allclose(paper[0, 0], fedavg[0, 0], rtol=0.01)
    assert bound[0, 0] < 0.7 * fedavg[0, 0]


def test_proximal_sweep_spans_three_decades_and_predicts_the_sgd_pull():
    import sys
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2] / "scripts"))
    import proximal_sweep

    labels = [label for label, _ in proximal_sweep.grid()]
    mus = [o["method.fedprox_mu"] for _, o in proximal_sweep.grid() if "method.fedprox_mu" in o]
    assert max(mus) / min(mus) >= 1e3 and any(label.startswith("fedavg") for label in labels)
    locals_ = [o["method.mu_local"] for _, o in proximal_sweep.grid() if "method.mu_local" in o]
    assert max(locals_) / 1e-3 >= 1e3            # from the paper's 1e-3
    cfg = load_config()                          # 45 local steps of SGD at lr 0.02
    assert proximal_sweep.predicted_pull(cfg, 1e-3) == pytest.approx(1 - (1 - 2e-5) ** 45)
    assert proximal_sweep.predicted_pull(cfg, 1e-3) == pytest.approx(9.0e-4, rel=0.01)


def test_a_server_without_out_dir_writes_under_ros_home_not_the_working_directory(tmp_path):
    from feddpr_server.trainer import default_run_dir
    assert default_run_dir({"ROS_HOME": str(tmp_path / "rh")}) == tmp_path / "rh/feddpr/runs/graph"
    assert default_run_dir({"HOME": str(tmp_path)}) == tmp_path / ".ros/feddpr/runs/graph"


def test_one_progress_line_in_process_and_over_the_graph():
    """The in-process run and the graph's launcher print the same line for the same round."""
    import math
    import sys
    import time
    from pathlib import Path
    from types import SimpleNamespace

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    import feddpr_graph

    p = Progress(round=2, rounds_total=10, mu_global=4.9e-3, ee=21.5, aoi=1.25, reward=396.2,
                 eval_ee=None, eval_aoi=None, eval_reward=None, elapsed_s=12.0, eta_s=28.0)
    assert p.line() == ("round 3/10 mu_global 4.90e-03 | train EE 21.500 Kbit/J AoI 1.25 s "
                        "reward 396.2 | 12 s, ETA 28 s")
    evaluated = Progress(**{**p.__dict__, "eval_ee": 14.3, "eval_aoi": 0.16,
                            "eval_reward": 401.0, "eta_s": math.nan})
    assert evaluated.line().endswith("| eval EE 14.300 Kbit/J AoI 0.16 s reward 401.0 | 12 s")
    status = SimpleNamespace(round=3, total_rounds=10, mu_global=4.9e-3,
                             train_energy_efficiency=21.5, train_average_aoi=1.25,
                             train_cumulative_reward=396.2)
    line = feddpr_graph.format_progress(status, started_at=time.monotonic() - 12.0,
                                        rounds_at_start=0)
    assert line.startswith(p.line().split(" | 12 s")[0])
