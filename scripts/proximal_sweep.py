#!/usr/bin/env python3
"""Can the proximal terms act? FedProx's mu and FedDPR's mu_global and mu_local over decades.

    scripts/feddpr proximal_sweep [--rounds 100] [--seeds 0] [--jobs 2] [--out results/proximal]

Each configuration trains in process (FedAvg as the mu = 0 reference), and is then
evaluated with its final global model on the held-out layouts fl.eval_seed + k
(k < --eval-episodes). The output is ``sweep.csv`` and ``sweep.md`` in --out.
Per run they hold:
- the pull per round that SGD arithmetic predicts, 1 - (1 - lr mu)^S for S local steps;
- the measured mean ``local_drift`` ||theta_j - theta^(r)|| over the second half of the
  rounds, and its ratio to FedAvg's;
- the last-window training EE and reward, and the held-out EE and reward.
A term binds when its drift ratio falls clearly below 1; docs/learning.md, "Can the proximal
terms act?", reads the committed table.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

PAPER_MU_GLOBAL = (5e-3, 1e-4)      # mu_global_init, mu_global_final of paper.yaml


def grid() -> list[tuple[str, dict]]:
    """(label, overrides): one decade step at a time from the paper's values."""
    runs = [("fedavg (mu = 0)", {"method.name": "fedavg"})]
    for mu in (1e-3, 1e-2, 1e-1, 1.0):
        runs.append((f"fedprox mu={mu:g}", {"method.name": "fedprox", "method.fedprox_mu": mu}))
    for scale in (1, 10, 100, 1000):
        init, final = (m * scale for m in PAPER_MU_GLOBAL)
        runs.append((f"feddpr mu_global={init:g}->{final:g}, mu_local=0.001",
                     {"method.name": "feddpr", "method.mu_global_init": init,
                      "method.mu_global_final": final}))
    for mu_local in (1e-2, 1e-1, 1.0):
        runs.append((f"feddpr mu_global=0.005->0.0001, mu_local={mu_local:g}",
                     {"method.name": "feddpr", "method.mu_local": mu_local}))
    return runs


def predicted_pull(cfg, mu: float) -> float:
    """Fraction of a client's drift that SGD's proximal steps alone remove in one round."""
    steps = (cfg.fl.local_iterations * cfg.ppo.epochs
             * math.ceil(cfg.env.episode_steps * cfg.ppo.episodes_per_iteration
                         / cfg.ppo.batch_size))
    return 1.0 - (1.0 - cfg.ppo.learning_rate * mu) ** steps if cfg.ppo.optimizer == "sgd" \
        else float("nan")


def one_run(label: str, overrides: dict, seed: int, rounds: int, eval_episodes: int,
            out: Path) -> dict:
    import numpy as np

    from feddpr_agents.networks import build_layout
    from feddpr_server.checkpoint import load_model
    from feddpr_server.trainer import RunPaths, evaluate_global, run_training
    from feddpr_core.config import load_config
    from feddpr_sim.observation import ObservationLayout

    cfg = load_config(overrides={**overrides, "fl.seed": seed, "fl.rounds": rounds,
                                 "fl.eval_interval": rounds})
    slug = "".join(ch if ch.isalnum() or ch in ".-" else "_" for ch in label)
    run_dir = out / "runs" / f"{slug}-s{seed}"
    summary = run_training(cfg, run_dir, resume=False)
    with open(run_dir / "metrics.csv", newline="") as f:
        drift = [float(row["local_drift"]) for row in csv.DictReader(f) if row["local_drift"]]
    drift = drift[len(drift) // 2:]
    params, _ = load_model(RunPaths(run_dir).global_model())
    held_out = evaluate_global(load_config(run_dir / "config.yaml",
                                           {"fl.eval_episodes": eval_episodes}),
                               build_layout(ObservationLayout(cfg.env).obs_dim, cfg.ppo), params)
    m = cfg.method
    mu = {"fedavg": 0.0, "fedprox": m.fedprox_mu}.get(m.name, m.mu_global_init + m.mu_local)
    return {"label": label, "seed": seed, "rounds": rounds,
            "predicted_pull_first_round": predicted_pull(cfg, mu),
            "local_drift": float(np.mean(drift)),
            "train_ee": summary["train_last_rounds"]["ee"],
            "train_reward": summary["train_last_rounds"]["reward"],
            "eval_ee": held_out["ee"], "eval_reward": held_out["reward"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/feddpr proximal_sweep",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=SCRIPTS.parent / "results" / "proximal")
    args = parser.parse_args(argv)
    tasks = [(label, over, seed) for label, over in grid() for seed in args.seeds]
    args.out.mkdir(parents=True, exist_ok=True)
    start, rows = time.monotonic(), []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(one_run, label, over, seed, args.rounds, args.eval_episodes,
                               args.out): label for label, over, seed in tasks}
        for k, future in enumerate(as_completed(futures), 1):
            rows.append(future.result())
            print(f"[proximal_sweep] {k}/{len(tasks)} {futures[future]}: drift "
                  f"{rows[-1]['local_drift']:.3f}, held-out EE {rows[-1]['eval_ee']:.2f} "
                  f"({time.monotonic() - start:.0f} s)", flush=True)
    order = {label: i for i, (label, _) in enumerate(grid())}
    rows.sort(key=lambda row: (order[row["label"]], row["seed"]))
    reference = {row["seed"]: row["local_drift"] for row in rows
                 if row["label"].startswith("fedavg")}
    for row in rows:
        row["drift_vs_fedavg"] = row["local_drift"] / reference[row["seed"]]
    with open(args.out / "sweep.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| configuration | seed | SGD pull per round (predicted) | local drift (2nd half) "
             "| drift / FedAvg's | train EE | train reward | held-out EE | held-out reward |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['label']} | {row['seed']} | "
                     f"{100 * row['predicted_pull_first_round']:.2f} % | "
                     f"{row['local_drift']:.3f} | {row['drift_vs_fedavg']:.3f} | "
                     f"{row['train_ee']:.2f} | {row['train_reward']:.0f} | {row['eval_ee']:.2f} | "
                     f"{row['eval_reward']:.0f} |")
    (args.out / "sweep.md").write_text("\n".join(lines) + "\n")
    print(f"[proximal_sweep] {len(rows)} runs in {time.monotonic() - start:.0f} s -> "
          f"{args.out / 'sweep.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
