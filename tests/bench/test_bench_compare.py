"""scripts/bench_compare.py: a before/after comparison against a git revision.

Compared with HEAD itself, at a tiny size: the tool must report every pair, find the
results bit-identical when the cores are unchanged, and leave no worktree behind.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TINY = ["--set", "env.num_uavs=2", "--set", "fl.min_clients=2", "--set", "env.num_ues=10",
        "--set", "env.episode_steps=10", "--set", "fl.eval_interval=2"]


def worktrees() -> str:
    return subprocess.run(["git", "worktree", "list"], cwd=REPO, capture_output=True,
                          text=True, check=True).stdout


def test_compare_with_head_reports_pairs_and_cleans_up():
    before = worktrees()
    cores_changed = subprocess.run(["git", "status", "--porcelain", "--", "ros2_ws/src"],
                                   cwd=REPO, capture_output=True, text=True).stdout.strip()
    proc = subprocess.run([sys.executable, "scripts/bench_compare.py", "--base", "HEAD",
                           "--rounds", "4", "--pairs", "2", *TINY],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "pair 1:" in proc.stdout and "pair 2:" in proc.stdout
    assert "this tree / base: median" in proc.stdout
    if not cores_changed:   # same sources on both sides: same bits
        assert "results bit-identical" in proc.stdout
    assert worktrees() == before


def test_unknown_revision_is_refused():
    proc = subprocess.run([sys.executable, "scripts/bench_compare.py", "--base", "no-such-rev"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown revision" in proc.stderr
