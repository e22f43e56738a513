#!/usr/bin/env python3
"""Before/after: the in-process round of this working tree against another git revision.

    scripts/feddpr bench_compare --base REV [--rounds 12] [--pairs 3] [--methods feddpr,fedavg]

The reproduction runs two in-process runs side by side, one per core, so that is what is
timed: for each pair, two runs of the base revision side by side (one per method), then two
of this tree, the order alternating from pair to pair so that a drift of the shared machine
does not favour either side. A round's time is the median of the run's rounds that are not
evaluation rounds (round 0 and the last round excluded). Each run also reports its final
model hash: when the change is meant to keep results bit for bit (the committed
results/ must stay reproducible), both sides must end on the same hashes.

The base revision is checked out into a temporary git worktree (removed afterwards); both
sides import the ROS-free cores from their own ros2_ws/src, so no build is needed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CORES = ("feddpr_sim", "feddpr_agents", "feddpr_server")

# One run, in a child process: per-round wall times from the progress callback.
CHILD = r"""
import json, sys, tempfile, time
import torch
torch.set_num_threads(1)
from pathlib import Path
from feddpr_sim.config import load_config
from feddpr_server.trainer import run_training
method, rounds, extra = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
cfg = load_config(None, [*extra, f"method.name={method}", f"fl.rounds={rounds}"])
marks = [time.perf_counter()]
rows = []
def progress(p):
    marks.append(time.perf_counter())
    rows.append({"round": p.round, "eval": p.eval_reward is not None,
                 "seconds": marks[-1] - marks[-2]})
with tempfile.TemporaryDirectory() as out:
    summary = run_training(cfg, Path(out), progress=progress)
plain = [r["seconds"] for r in rows if not r["eval"] and 0 < r["round"] < rounds - 1]
print(json.dumps({"method": method, "round_s": sorted(plain)[len(plain) // 2],
                  "final_model_sha256": summary["final_model_sha256"]}))
"""


def tree_env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    paths = [str(tree / "ros2_ws" / "src" / pkg) for pkg in CORES]
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    env["OMP_NUM_THREADS"] = "1"
    return env


def side_by_side(tree: Path, methods: list[str], rounds: int, overrides: list[str]
                 ) -> list[dict]:
    """One run per method, all at once (one per core); their JSON results."""
    env = tree_env(tree)
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, m, str(rounds),
                               json.dumps(overrides)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for m in methods]
    results = []
    for proc in procs:
        out, err = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"run in {tree} failed:\n{err[-2000:]}")
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="git revision to compare against")
    parser.add_argument("--rounds", type=int, default=12, help="rounds per run (>= 4)")
    parser.add_argument("--pairs", type=int, default=3, help="base/this-tree pairs")
    parser.add_argument("--methods", default="feddpr,fedavg",
                        help="runs side by side, comma-separated (one per core)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="config override for both sides (tests)")
    args = parser.parse_args(argv)
    overrides = list(args.overrides)   # KEY=VALUE strings, parsed as load_config parses them
    if args.rounds < 4 or args.pairs < 1:
        parser.error("--rounds must be >= 4 and --pairs >= 1")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    rev = subprocess.run(["git", "rev-parse", "--short", args.base], cwd=REPO, text=True,
                         capture_output=True)
    if rev.returncode != 0:
        parser.error(f"unknown revision {args.base!r}: {rev.stderr.strip()}")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, text=True,
                          capture_output=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "ros2_ws/src"],
                                cwd=REPO, text=True, capture_output=True).stdout.strip())
    print(f"[bench_compare] base {rev.stdout.strip()} vs this tree (HEAD {head}"
          f"{', uncommitted changes in ros2_ws/src' if dirty else ''}); {args.pairs} pairs of "
          f"{len(methods)} runs side by side ({', '.join(methods)}), {args.rounds} rounds each",
          flush=True)
    with tempfile.TemporaryDirectory(prefix="feddpr-base-") as tmp:
        base_tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(base_tree),
                        args.base], cwd=REPO, check=True)
        try:
            pairs = []
            for k in range(args.pairs):
                order = [("base", base_tree), ("this", REPO)]
                if k % 2:
                    order.reverse()
                got = {name: side_by_side(tree, methods, args.rounds, overrides)
                       for name, tree in order}
                base_s = statistics.mean(r["round_s"] for r in got["base"])
                this_s = statistics.mean(r["round_s"] for r in got["this"])
                same = all(a["final_model_sha256"] == b["final_model_sha256"]
                           for a, b in zip(got["base"], got["this"]))
                pairs.append({"base_round_s": base_s, "this_round_s": this_s,
                              "ratio": this_s / base_s, "same_final_hashes": same})
                print(f"  pair {k + 1}: base {base_s:.3f} s, this tree {this_s:.3f} s per round "
                      f"-> {this_s / base_s:.2f}x; final hashes "
                      f"{'identical' if same else 'DIFFER'}", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=REPO)
    ratios = [p["ratio"] for p in pairs]
    print(f"[bench_compare] this tree / base: median {statistics.median(ratios):.2f}x "
          f"(pairs {', '.join(f'{r:.2f}' for r in ratios)}); results "
          f"{'bit-identical' if all(p['same_final_hashes'] for p in pairs) else 'CHANGED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
