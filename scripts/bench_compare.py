#!/usr/bin/env python3
"""Before/after: the in-process round of this working tree against another git revision.

    scripts/feddpr bench_compare --base REV [--rounds 12] [--pairs 3] [--methods feddpr,fedavg]
    scripts/feddpr bench_compare --base HEAD --env MKL_CBWR=COMPATIBLE   # a numeric mode's cost

The reproduction runs two in-process runs side by side, one per core, so that is what is
timed: for each pair, two runs of the base revision side by side (one per method), then two
of this tree, the order alternating from pair to pair so that a drift of the shared machine
does not favour either side. A round's time is the median of the run's rounds that are not
evaluation rounds (round 0 and the last round excluded). Each run also reports its final
model hash: when the change is meant to keep results bit for bit (the committed
results/ must stay reproducible), both sides must end on the same hashes.

The base revision is checked out into a temporary git worktree (removed afterwards); both
sides run bench.py's in-process child (``inprocess_run``) with the ROS-free cores of their
own ros2_ws/src, so no build is needed, and read their rounds as bench.py does
(``plain_round_s``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
REPO = SCRIPTS.parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

from bench import inprocess_run, plain_round_s  # noqa: E402


def tree_env(tree: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, **(extra or {})}
    # the tree's own packages, whatever it has (an older commit may lack feddpr_core)
    paths = [str(p.parent) for p in sorted((tree / "ros2_ws" / "src").glob("*/setup.py"))]
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    return env


def side_by_side(tree: Path, methods: list[str], rounds: int, overrides: list[str],
                 scratch: Path, extra_env: dict[str, str] | None = None) -> list[dict]:
    """Run one in-process run per method with ``tree``'s cores, all at once.

    One per core, as the reproduction's workers run: {"round_s": median plain round,
    "final_model_sha256"}.
    """
    env = tree_env(tree, extra_env)
    results: list = [None] * len(methods)
    errors: list[BaseException] = []

    def one(k: int) -> None:
        try:
            run = inprocess_run([*overrides, f"method.name={methods[k]}", f"fl.rounds={rounds}"],
                                Path(tempfile.mkdtemp(dir=scratch)), env)
            results[k] = {"round_s": statistics.median(plain_round_s(run["round_times"])),
                          "final_model_sha256": run["final_model_sha256"]}
        except BaseException as exc:   # noqa: BLE001 -- re-raised in the caller's thread
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(len(methods))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise RuntimeError(f"a run with the cores of {tree} failed: {errors[0]}") from errors[0]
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
    parser.add_argument("--env", dest="env", action="append", default=[], metavar="KEY=VALUE",
                        help="environment variable for this tree's runs only, e.g. a numeric "
                             "mode (MKL_CBWR=COMPATIBLE, ATEN_CPU_CAPABILITY=avx2)")
    args = parser.parse_args(argv)
    if any("=" not in item for item in args.env):
        parser.error("--env takes KEY=VALUE")
    this_env = dict(item.split("=", 1) for item in args.env)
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
          f"{len(methods)} runs side by side ({', '.join(methods)}), {args.rounds} rounds each"
          + (f"; this tree with {' '.join(args.env)}" if args.env else ""), flush=True)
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
                got = {name: side_by_side(tree, methods, args.rounds, overrides, Path(tmp),
                                          this_env if name == "this" else None)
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
