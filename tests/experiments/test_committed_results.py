"""The committed reproduction (results/runs) stays reproducible by the code as it is now.

Each of the five methods' seed-0 runs at the paper's configuration is retrained for its first
rounds from the config.yaml committed beside it; the metrics rows must match the committed
metrics.csv character for character (full-precision floats). Round r's rollouts depend on the
global model after round r-1, so equal rows mean the same actions, updates and aggregation --
a change to the trainer, the methods or the world that shifts one bit shows up here, long
before anyone reruns the 195 runs.
"""
import csv
from pathlib import Path

import pytest

from feddpr_sim.config import load_config
from feddpr_server.trainer import run_training

RUNS = Path(__file__).resolve().parents[2] / "results" / "runs"
ROUNDS = 3
TRAIN_COLUMNS = ("round", "mu_global", "participants", "bytes_down", "bytes_up", "train_ee",
                 "train_aoi", "train_reward")
EVAL_COLUMNS = ("eval_ee", "eval_aoi", "eval_aoi_all", "eval_reward")


def committed_run(method: str) -> Path:
    matches = sorted(RUNS.glob(f"{method}-k10-L300-a0.03-s0-*"))
    assert len(matches) == 1, f"expected one committed {method} seed-0 run in {RUNS}, got {matches}"
    return matches[0]


def rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("method", ["feddpr", "fedavg", "fedprox", "fedkl", "fmarl"])
def test_first_rounds_of_committed_runs_are_reproduced_bit_for_bit(method, tmp_path):
    run = committed_run(method)
    cfg = load_config(run / "config.yaml", {"fl.rounds": ROUNDS})
    run_training(cfg, tmp_path / "rerun")
    ours, committed = rows(tmp_path / "rerun" / "metrics.csv"), rows(run / "metrics.csv")
    for r in range(ROUNDS):
        for column in TRAIN_COLUMNS:
            assert ours[r][column] == committed[r][column], (method, r, column)
    for column in EVAL_COLUMNS:   # round 0 evaluates the initial model on held-out layouts
        assert ours[0][column] == committed[0][column], (method, column)
