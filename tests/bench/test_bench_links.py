"""scripts/bench_links.py trains across namespaced hosts and reports what it measured."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts"))
import feddpr_netns  # noqa: E402

REASON = feddpr_netns.unavailable()


@pytest.mark.skipif(REASON is not None, reason=f"no namespaced hosts here: {REASON}")
def test_bench_links_trains_the_in_process_model_and_reports_its_round_times(tmp_path):
    from feddpr_server.trainer import run_training
    from feddpr_core.config import load_config

    out = tmp_path / "links.json"
    proc = subprocess.run([sys.executable, "scripts/bench_links.py", "--loss", "0", "0.05",
                           "--uavs", "2", "--rounds", "2", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    runs = json.loads(out.read_text())["runs"]
    assert [(r["uavs"], r["loss"]) for r in runs] == [(2, 0.0), (2, 0.05)]
    for row in runs:
        assert 0 < row["round_s"] < row["wall_s"]
        assert f"| 2 | {row['loss']:.0%} | {row['round_s']:.2f} |" in proc.stdout
    cfg = load_config(overrides={"env.episode_steps": 20, "env.num_ues": 30,
                                 "fl.eval_interval": 1000, "env.num_uavs": 2,
                                 "fl.min_clients": 2, "fl.rounds": 2})
    expected = run_training(cfg, tmp_path / "in_process", resume=False)["final_model_sha256"]
    assert {r["final_model_sha256"] for r in runs} == {expected}   # loss changes time only
