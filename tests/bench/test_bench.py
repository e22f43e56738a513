"""scripts/bench.py --quick runs to the end and writes the JSON it promises.

No timing thresholds: the figures are measured, not asserted (targets are reported as
pass/fail inside the JSON). The quick size takes ~30-40 s on 2 shared cores.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

TOP_KEYS = {"size", "size_params", "date", "command", "machine", "torch_threads", "simulator",
            "local_training", "compute_limit", "transport", "whole_runs", "inprocess_round_s",
            "rows", "table", "bench_wall_s"}
MACHINE_KEYS = {"cpu_model", "cores", "python", "torch", "numpy", "git_commit"}
ROW_KEYS = {"figure", "ours", "anchor", "unit", "anchor_name", "ratio", "target", "pass", "note"}
STATS_KEYS = {"n", "median", "q1", "q3", "min", "max", "raw"}


def test_quick_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "scripts/bench.py", "--quick", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "figure" in proc.stdout and "ratio" in proc.stdout     # the table was printed
    data = json.loads(out.read_text())                           # strict JSON
    assert TOP_KEYS <= data.keys()
    assert data["size"] == "quick"
    assert MACHINE_KEYS <= data["machine"].keys()
    assert data["torch_threads"] == 1

    sim = data["simulator"]
    for key in ("steps_per_s", "step_us", "policy_forward_us", "ppo_update_ms"):
        assert STATS_KEYS <= sim[key].keys()
        assert sim[key]["n"] == len(sim[key]["raw"]) >= 2
        assert all(math.isfinite(x) and x > 0 for x in sim[key]["raw"])
    assert sim["num_uavs"] == 10

    lt = data["local_training"]
    for key in ("iteration_ms_c1", "iteration_ms_c10", "per_uav_ms_c10"):
        assert lt[key]["median"] > 0
    sb3 = lt["sb3"]
    assert "skipped" in sb3 or sb3["iteration_ms"]["median"] > 0

    cl = data["compute_limit"]
    assert cl["flops_per_round"] > 0 and cl["matmul_gflops"]["median"] > 0
    assert data["whole_runs"]["inprocess"]["wall_s"] > 0
    rp = data["reproduction"]          # the projection of `scripts/feddpr reproduce`
    import reproduce      # the projection covers exactly the default plan's training runs
    plan = reproduce.validate(reproduce.parse_args([]))[2]
    train = [j for j in plan if j.kind == "train"]
    assert rp["train_runs"] == len(train) and rp["rounds_total"] == sum(
        j.attrs["rounds"] for j in train)
    assert rp["projected_s"] >= rp["rounds_total"] * rp["round_s"]["min"] / rp["workers"] > 0
    assert any(r["figure"].startswith("whole reproduction, projected") for r in data["rows"])

    tr = data["transport"]
    assert {"model_rtt", "graph_a", "graph_b"} <= tr.keys()
    # the sim's own lockstep timing arrives as structured JSON lines, one per episode
    ga = tr["graph_a"]
    if "skipped" not in ga:
        assert ga["timed_episodes"] >= 1
        assert ga["step_latency_ms"]["n"] == ga["timed_episodes"]
        assert all(x > 0 for x in ga["step_period_ms"]["raw"])

    rows = data["rows"]
    assert rows and all(ROW_KEYS <= r.keys() for r in rows)
    compared = 0
    for r in rows:
        assert r["pass"] in (None, True, False)
        if isinstance(r["ours"], (int, float)) and isinstance(r["anchor"], (int, float)) \
                and r["anchor"]:
            # every ratio is the row's own two measurements side by side, not a constant
            assert r["ratio"] == pytest.approx(r["ours"] / r["anchor"], rel=1e-12)
            compared += 1
    assert compared >= 5
