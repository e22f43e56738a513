"""The committed reproduction (results/runs) stays reproducible by the code as it is now.

Each of the five methods' seed-0 runs at the paper's configuration, and the learner preset's
two, is retrained for its first rounds from the config.yaml committed beside it and compared
with the committed metrics.csv. Round r's rollouts depend on the global model after round
r-1, so equal rows mean the same actions, updates and aggregation -- a change to the
trainer, the methods or the world shows up here, long before anyone reruns the 205 runs.

How equal is the numeric contract's (docs/experiments.md, "The numeric contract"): on a
machine of the numeric class the results were recorded in (the ``numerics`` of
the run's summary.json) the rows must match character for character. On another class (another
CPU, other kernel paths) they must agree to ``RTOL``: there the same seed drifts by up to
1e-9 (relative) in round 0 and 4e-8 by round 2 (measured: results recorded on Intel with
MKL's default dispatch, rerun on an AMD EPYC in the strict mode), while a changed seed moves
the rows by more than 1e-3 (``test_tolerance_still_tells_another_seed_apart``) and a dropped
proximal term by more than 0.1.
"""
import csv
import json
import math
import warnings
from pathlib import Path

import pytest

from feddpr_core import numerics
from feddpr_core.config import load_config
from feddpr_server.trainer import run_training

RESULTS = Path(__file__).resolve().parents[2] / "results"
RUNS = RESULTS / "runs"
ROUNDS = 3
RTOL = 1e-5
TRAIN_COLUMNS = ("round", "mu_global", "participants", "bytes_down", "bytes_up", "train_ee",
                 "train_aoi", "train_reward")
EVAL_COLUMNS = ("eval_ee", "eval_aoi", "eval_aoi_all", "eval_reward")


def committed_run(method: str, seed: int = 0) -> Path:
    matches = sorted(RUNS.glob(f"{method}-k10-L300-a0.03-s{seed}-*"))
    assert len(matches) == 1, f"expected one committed {method} seed-{seed} run, got {matches}"
    return matches[0]


def rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def compared_cells(ours: list[dict], committed: list[dict]):
    """Yield (round, column, ours, committed) of every cell the check covers.

    The cells are the training columns of the first rounds and round 0's evaluation of the
    initial model.
    """
    for r in range(ROUNDS):
        for column in TRAIN_COLUMNS:
            yield r, column, ours[r][column], committed[r][column]
    for column in EVAL_COLUMNS:
        yield 0, column, ours[0][column], committed[0][column]


def largest_drift(ours: list[dict], committed: list[dict]) -> tuple[float, str]:
    """Return the largest relative difference over the compared cells, and where it is."""
    worst, where = 0.0, ""
    for r, column, a, b in compared_cells(ours, committed):
        try:
            x, y = float(a), float(b)
        except ValueError:                               # participants: a list of ids
            x, y = (0.0, 0.0) if a == b else (0.0, math.inf)
        drift = abs(x - y) / max(abs(y), 1e-300) if x != y else 0.0
        if math.isnan(x) != math.isnan(y):
            drift = math.inf
        if drift > worst:
            worst, where = drift, f"round {r} {column}: {a} vs committed {b}"
    return worst, where


def recorded_fingerprint(run: Path) -> dict | None:
    summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    return summary.get("numerics")


def rerun(run: Path, tmp_path: Path, **overrides) -> list[dict]:
    cfg = load_config(run / "config.yaml", {"fl.rounds": ROUNDS, **overrides})
    run_training(cfg, tmp_path / "rerun")
    return rows(tmp_path / "rerun" / "metrics.csv")


@pytest.mark.parametrize("method", ["feddpr", "fedavg", "fedprox", "fedkl", "fmarl",
                                    "feddpr-learner", "fedavg-learner"])
def test_first_rounds_of_committed_runs_are_reproduced(method, tmp_path):
    run = committed_run(method)
    ours, committed = rerun(run, tmp_path), rows(run / "metrics.csv")
    if all(a == b for _, _, a, b in compared_cells(ours, committed)):
        return                                           # bit for bit
    differences = numerics.differences(recorded_fingerprint(run), numerics.fingerprint())
    worst, where = largest_drift(ours, committed)
    assert differences, (f"{method}: this machine is of the numeric class the results were "
                         f"recorded in, so bits are promised; first drift at {where}")
    assert worst <= RTOL, (f"{method}: another numeric class ({'; '.join(differences)}), "
                           f"but the rows differ by {worst:.1e} > {RTOL:g} at {where}")
    warnings.warn(f"{method}: not bit-identical on this machine (another numeric class: "
                  f"{'; '.join(differences)}); within the contract's tolerance (largest "
                  f"relative drift {worst:.1e} at {where})")


def test_tolerance_still_tells_another_seed_apart(tmp_path):
    # the tolerance must not be so wide that a changed seed (or a term of that size) passes
    ours = rerun(committed_run("fedavg"), tmp_path, **{"fl.seed": 1})
    worst, _ = largest_drift(ours, rows(committed_run("fedavg") / "metrics.csv"))
    assert worst > 100 * RTOL


def test_every_committed_run_keeps_its_configuration_hash():
    # an option added to the configuration must not change the hash of runs recorded before
    # it (their job ids, resume checks and verification match by it): HASH_NEUTRAL_DEFAULTS
    from feddpr_core.hashing import config_hash

    runs = [p for p in RUNS.iterdir() if (p / "config.yaml").exists()]
    assert len(runs) >= 195
    changed = [p.name for p in runs
               if config_hash(load_config(p / "config.yaml"))
               != json.loads((p / "summary.json").read_text())["config_hash"]]
    assert not changed, f"configuration hashes changed for {len(changed)} runs: {changed[:3]}"
