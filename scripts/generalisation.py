#!/usr/bin/env python3
"""Training layouts against unseen ones: the committed global models and the floors.

    scripts/feddpr generalisation [--results results] [--episodes 10]
                                  [--out results/generalisation]

Every run trains on one UE layout per task area (env.ue_layout: fixed), and the report's
"held-out" evaluation uses that same layout with new starts and no-fly zones. Here each
committed final global model of the paper's point (Fig. 3: every method, every seed), of
FedDPR's critic as the agents train it (experiment critic, fl.learner: target_critic; the
same world and episodes) and every scripted floor is evaluated twice on the episodes
fl.eval_seed + k (k < --episodes):
- on the training layout;
- on unseen layouts (env.ue_layout: per_episode, a fresh layout from each episode's seed).
The output is ``table.md`` and ``table.csv``: the fleet EE, the served-UE AoI and the
reward, means over seeds with their spread.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

LAYOUTS = ("fixed", "per_episode")
METRICS = (("ee", "EE (Kbits/J)"), ("aoi", "AoI (s)"), ("reward", "reward"))


def critic_row(method: str) -> str:
    """Return the table's row label of a method's critic as the agents train it."""
    return f"{method} critic"


def evaluation_config(run_dir: str, layout_mode: str, episodes: int):
    """Return the configuration of ``run_dir`` evaluated on ``episodes`` held-out episodes."""
    from feddpr_core.config import load_config

    return load_config(Path(run_dir) / "config.yaml", {"fl.eval_episodes": episodes,
                                                       "env.ue_layout": layout_mode})


def evaluate_model(run_dir: str, layout_mode: str, episodes: int) -> dict:
    """Evaluate the final global model of ``run_dir`` on the held-out episodes."""
    from feddpr_agents.learners import model_layout
    from feddpr_server.checkpoint import load_model
    from feddpr_server.trainer import RunPaths, evaluate_global

    cfg = evaluation_config(run_dir, layout_mode, episodes)
    params, _ = load_model(RunPaths(Path(run_dir)).global_model())
    held_out = evaluate_global(cfg, model_layout(cfg), params)
    return {key: held_out[key] for key, _ in METRICS}


def evaluate_script(run_dir: str, policy: str, layout_mode: str, episodes: int) -> dict:
    """Evaluate a floor in the configuration of ``run_dir`` (a fig3 run of its seed)."""
    from feddpr_sim.scripted import evaluate_floor

    floor = evaluate_floor(evaluation_config(run_dir, layout_mode, episodes), policy)
    return {key: floor[f"eval_{key}"] for key, _ in METRICS}


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from feddpr_sim.scripted import POLICIES

    parser = argparse.ArgumentParser(prog="scripts/feddpr generalisation",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=SCRIPTS.parent / "results")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=SCRIPTS.parent / "results" / "generalisation")
    args = parser.parse_args(argv)
    manifest = json.loads((args.results / "manifest.json").read_text(encoding="utf-8"))
    fig3 = [job for job in manifest["jobs"]
            if job["kind"] == "train" and "fig3" in job["experiments"]]
    seeds = sorted({job["attrs"]["seed"] for job in fig3})
    critics = [job for job in manifest["jobs"]
               if job["kind"] == "train" and "critic" in job["experiments"]]
    tasks = []   # (row label, seed, layout, callable, args)
    for job in fig3 + critics:
        method = job["attrs"]["method"]
        label = critic_row(method) if job in critics else method
        for mode in LAYOUTS:
            tasks.append((label, job["attrs"]["seed"], mode, evaluate_model,
                          (str(args.results / "runs" / job["id"]), mode, args.episodes)))
    run_of_seed = {job["attrs"]["seed"]: str(args.results / "runs" / job["id"]) for job in fig3}
    for policy in POLICIES:
        for seed in seeds:
            for mode in LAYOUTS:
                tasks.append((f"floor: {policy}", seed, mode, evaluate_script,
                              (run_of_seed[seed], policy, mode, args.episodes)))
    print(f"[generalisation] {len(tasks)} evaluations of {args.episodes} episodes "
          f"({len(fig3) + len(critics)} models, {len(POLICIES)} floors x {len(seeds)} seeds, "
          "2 layouts)",
          flush=True)
    start = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(fn, *fn_args) for *_, fn, fn_args in tasks]
        rows = []
        for k, ((label, seed, mode, _, _), future) in enumerate(zip(tasks, futures), 1):
            rows.append({"row": label, "seed": seed, "layout": mode, **future.result()})
            if k % 10 == 0 or k == len(tasks):
                print(f"[generalisation] {k}/{len(tasks)} ({time.monotonic() - start:.0f} s)",
                      flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    labels = list(dict.fromkeys(row["row"] for row in rows))
    header = ["| | " + " | ".join(f"{name}, {mode.replace('_', ' ')}" for _, name in METRICS
                                  for mode in ("training layout", "unseen layouts")) + " |",
              "|---|" + "---|" * (2 * len(METRICS))]
    lines = header
    for label in labels:
        cells = []
        for key, _ in METRICS:
            for mode in LAYOUTS:
                values = np.array([r[key] for r in rows if r["row"] == label
                                   and r["layout"] == mode])
                cells.append(f"{values.mean():.2f} ± {values.std(ddof=1):.2f}" if len(values) > 1
                             else f"{values.mean():.2f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    note = (f"\nMeans ± standard deviation over seeds {seeds} (a floor's seed only reseeds the "
            f"random floor); {args.episodes} episodes each, fl.eval_seed + k, sampled actions "
            f"for the PPO models; `feddpr critic`: FedDPR's critic as the agents train it "
            f"(fl.learner: target_critic), its greedy choice. Made by `scripts/feddpr "
            f"generalisation` in {time.monotonic() - start:.0f} s.\n")
    (args.out / "table.md").write_text("\n".join(lines) + "\n" + note)
    print(f"[generalisation] -> {args.out / 'table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
