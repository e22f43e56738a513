#!/usr/bin/env python3
"""Round time across two hosts against packet loss and fleet size (issue 21, point 6).

    scripts/feddpr bench_links [--loss 0 0.05 0.1 0.2] [--uavs 10 50 100] [--rounds 3]
                               [--grid] [--out results/bench/links.json]

The server runs on host a, the sim and every agent on host b: two network namespaces joined
by a veth (scripts/feddpr_netns.py), unicast discovery, the lossy-link profile. The loss is
dropped at random on each side's egress. One run per loss level at the first fleet size,
and one per fleet size at no loss; with --grid, one per (fleet size, loss) pair. Each run
trains --rounds rounds of 20-step episodes with 30 UEs per area. Its round time is the
median of the server's round durations after the first round (the first one includes
discovery). Needs root (ip netns); prints a table and writes a JSON file.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

SMALL = {"env.episode_steps": 20, "env.num_ues": 30, "fl.eval_interval": 1000}


def round_seconds(out: Path) -> list[float]:
    """Return the wall seconds between the server's closed rounds (its round_timing.jsonl)."""
    from feddpr_server.checkpoint import RunPaths
    from feddpr_server.metrics import read_round_timing

    stamps = [t["closed_at_unix_s"] for t in read_round_timing(RunPaths(out).round_timing)]
    return [b - a for a, b in zip(stamps, stamps[1:])]


def measure(num_uavs: int, loss: float, rounds: int, domain_id: int) -> dict:
    import feddpr_netns
    from feddpr_core.config import load_config

    cfg = load_config(overrides={**SMALL, "env.num_uavs": num_uavs,
                                 "fl.min_clients": num_uavs, "fl.rounds": rounds})
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="feddpr-links-") as tmp, \
            feddpr_netns.HostPair(loss=loss) as hosts:
        summary = feddpr_netns.train_across_hosts(hosts, cfg, Path(tmp) / "run",
                                                  domain_id=domain_id, timeout_s=1800.0)
        gaps = round_seconds(Path(tmp) / "run")
    return {"uavs": num_uavs, "loss": loss, "rounds": rounds,
            "round_s": statistics.median(gaps) if gaps else None,
            "wall_s": time.monotonic() - started,
            "bytes_per_round": summary.get("bytes_total", 0) / rounds
            if summary.get("bytes_total") else None,
            "final_model_sha256": summary["final_model_sha256"]}


def main(argv: list[str] | None = None) -> int:
    import random

    import feddpr_netns

    parser = argparse.ArgumentParser(prog="scripts/feddpr bench_links",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    parser.add_argument("--uavs", type=int, nargs="+", default=[10, 50, 100])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--grid", action="store_true",
                        help="every fleet size at every loss level (default: the two axes)")
    parser.add_argument("--out", type=Path,
                        default=SCRIPTS.parent / "results" / "bench" / "links.json")
    args = parser.parse_args(argv)
    # SIGTERM unwinds like Ctrl-C: the hosts are deleted and the nodes stopped
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    reason = feddpr_netns.unavailable()
    if reason is not None:
        print(f"bench_links: cannot make namespaced hosts here: {reason}", file=sys.stderr)
        return 2
    if args.rounds < 2:
        parser.error("--rounds must be >= 2 (the first round includes discovery)")
    domain_id = random.SystemRandom().randint(1, 101)
    if args.grid:
        runs = [(uavs, loss) for uavs in args.uavs for loss in args.loss]
    else:
        runs = [(args.uavs[0], loss) for loss in args.loss]
        runs += [(uavs, 0.0) for uavs in args.uavs[1:]]
    rows = []
    print("| UAVs | loss each way | s per round | wall s |\n|---|---|---|---|", flush=True)
    for uavs, loss in runs:
        row = measure(uavs, loss, args.rounds, domain_id)
        rows.append(row)
        print(f"| {uavs} | {loss:.0%} | {row['round_s']:.2f} | {row['wall_s']:.0f} |",
              flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"runs": rows, "episode_steps": SMALL["env.episode_steps"],
                                    "num_ues": SMALL["env.num_ues"]}, indent=1) + "\n")
    print(f"bench_links -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
