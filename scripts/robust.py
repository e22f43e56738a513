#!/usr/bin/env python3
"""Poisoned UAVs against the server's aggregation rules (issue 21, "robust aggregation").

    scripts/feddpr robust [--rounds 20] [--poisoned 1 3] [--rules fedavg median ...]
                          [--attacks sign_flip scale inflate_samples] [--jobs 2]
                          [--out results/robust] [--plot-only]

Trains the learner preset in process (10 UAVs, seed 0) once per aggregation rule without
an attack, and once per (rule, attack, number of poisoned UAVs). The poisoned UAVs are the
last ones (UAV 10, 9, 8). Every final global model is evaluated on the preset's ten held-out
episodes. A rule "holds" where its poisoned run keeps the fleet EE within --margin (default
10 %) of the clean FedAvg run, and "fails" otherwise. It writes ``robust.json``,
``table.md`` and ``robust.png`` (EE per rule and attack).

Each rule is told the number p of poisoned UAVs: Krum's f = p, and trimmed_mean drops
max(0.2, p / 10) at each end. Under inflate_samples the server refuses the attackers'
uploads, so those runs set fl.min_clients = 10 - p (and f = 2 for p = 3, all 7 uploads allow).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
REPO = SCRIPTS.parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

PRESET = REPO / "ros2_ws/src/feddpr_core/feddpr_core/presets/learner.yaml"
NUM_UAVS = 10


def run_config(rounds: int, rule: str, attack: str | None, poisoned: int):
    """Return the learner preset for ``rounds`` rounds under ``rule``, evaluated at the end.

    Each rule is told how many UAVs are poisoned, as its guarantees assume: Krum's f and
    the trimmed share are at least that many.
    """
    from feddpr_core.config import load_config

    # The server refuses inflated counts, so those rounds close without the attackers.
    min_clients = NUM_UAVS - poisoned if attack == "inflate_samples" else NUM_UAVS
    byzantine = max(1, min(poisoned, (min_clients - 3) // 2))
    return load_config(PRESET, {"fl.rounds": rounds, "fl.eval_interval": rounds,
                                "env.num_uavs": NUM_UAVS, "fl.aggregation": rule,
                                "fl.min_clients": min_clients,
                                "fl.byzantine_clients": byzantine,
                                "fl.trim_fraction": max(0.2, poisoned / NUM_UAVS)})


def train_and_evaluate(rounds: int, rule: str, attack: str | None, poisoned: int) -> dict:
    """One run: its final model's held-out EE, AoI and reward, and what the server refused."""
    from feddpr_server.attacks import Poisoning
    from feddpr_server.trainer import TrainingError, run_training

    cfg = run_config(rounds, rule, attack, poisoned)
    poisoning = None if attack is None else Poisoning(
        attack, tuple(range(NUM_UAVS - poisoned + 1, NUM_UAVS + 1)))   # the last UAVs
    started = time.monotonic()
    row = {"rule": rule, "attack": attack or "none", "poisoned": poisoned if attack else 0}
    with tempfile.TemporaryDirectory(prefix="feddpr-robust-") as out:
        try:
            summary = run_training(cfg, out, resume=False, poisoning=poisoning)
        except TrainingError as error:     # e.g. every client's training diverged
            return {**row, "ee": None, "aoi": None, "reward": None, "diverged": str(error),
                    "refused_uploads": None, "final_model_sha256": None,
                    "wall_s": time.monotonic() - started}
    final = summary["final_eval"]
    return {**row, "ee": final["ee"], "aoi": final["aoi"], "reward": final["reward"],
            "diverged": None, "refused_uploads": len(summary.get("refused_uploads", [])),
            "final_model_sha256": summary["final_model_sha256"],
            "wall_s": time.monotonic() - started}


def verdicts(rows: list[dict], margin: float) -> list[dict]:
    """Mark each poisoned run "holds" or "fails" against the clean FedAvg run's EE."""
    clean = next(r for r in rows if r["rule"] == "fedavg" and r["attack"] == "none")
    for row in rows:
        row["ee_vs_clean_fedavg"] = (None if row["ee"] is None
                                     else row["ee"] / clean["ee"] - 1.0)
        held = row["ee"] is not None and abs(row["ee_vs_clean_fedavg"]) <= margin
        row["verdict"] = ("clean" if row["attack"] == "none" else
                          "holds" if held else "fails")
    return rows


def write_table(rows: list[dict], rules: list[str], out: Path, margin: float,
                rounds: int, wall_s: float) -> None:
    conditions = list(dict.fromkeys((r["attack"], r["poisoned"]) for r in rows))
    cell = {(r["rule"], r["attack"], r["poisoned"]): r for r in rows}
    names = ["clean" if a == "none" else f"{a}, {p} poisoned" for a, p in conditions]
    lines = ["| rule | " + " | ".join(names) + " |", "|---|" + "---|" * len(conditions)]
    for rule in rules:
        cells = []
        for attack, poisoned in conditions:
            r = cell[(rule, attack, poisoned)]
            mark = "" if r["verdict"] == "clean" else (" ✓" if r["verdict"] == "holds" else " ✗")
            cells.append(("diverged" if r["ee"] is None
                          else f"{r['ee']:.2f} / {r['reward']:,.0f}") + mark)
        lines.append(f"| {rule} | " + " | ".join(cells) + " |")
    note = (f"\nHeld-out fleet EE (Kbits/J) / reward of the final global model after {rounds} "
            f"rounds (learner preset, 10 UAVs, seed 0, ten held-out episodes). ✓: EE within "
            f"{margin:.0%} of the clean FedAvg run; ✗: not. The poisoned UAVs are the last "
            f"ones; \"diverged\": training stopped, every upload non-finite. Made by "
            f"`scripts/feddpr robust` in {wall_s:.0f} s.\n")
    (out / "table.md").write_text("\n".join(lines) + "\n" + note, encoding="utf-8")


def plot(rows: list[dict], rules: list[str], out_png: Path, margin: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conditions = list(dict.fromkeys((r["attack"], r["poisoned"]) for r in rows))
    cell = {(r["rule"], r["attack"], r["poisoned"]): r["ee"] for r in rows}
    clean = cell[("fedavg", "none", 0)]
    fig, ax = plt.subplots(figsize=(12, 5.2))
    width = 0.8 / len(conditions)
    x = np.arange(len(rules))
    for k, (attack, poisoned) in enumerate(conditions):
        label = "clean" if attack == "none" else f"{attack}, {poisoned} poisoned"
        values = [cell[(rule, attack, poisoned)] for rule in rules]
        bars = ax.bar(x + k * width, [v or 0.0 for v in values], width, label=label)
        for bar, value in zip(bars, values):
            if value is None:            # training diverged: no model to evaluate
                ax.text(bar.get_x() + bar.get_width() / 2, 0.5, "diverged", rotation=90,
                        ha="center", va="bottom", fontsize=7)
    ax.axhline((1 - margin) * clean, color="k", ls="--", lw=0.8,
               label=f"{1 - margin:.0%} of clean FedAvg")
    ax.set_xticks(x + 0.4 - width / 2)
    ax.set_xticklabels(rules)
    ax.set_ylabel("held-out fleet EE (Kbits/J)")
    ax.set_title("Aggregation rules against poisoned UAVs (final global model)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from feddpr_server.aggregation import AGGREGATION_RULES
    from feddpr_server.attacks import ATTACKS

    parser = argparse.ArgumentParser(prog="scripts/feddpr robust",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--poisoned", type=int, nargs="+", default=[1, 3])
    parser.add_argument("--rules", nargs="+", default=list(AGGREGATION_RULES),
                        choices=list(AGGREGATION_RULES))
    parser.add_argument("--attacks", nargs="+", default=list(ATTACKS), choices=list(ATTACKS))
    parser.add_argument("--margin", type=float, default=0.10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "robust")
    parser.add_argument("--plot-only", action="store_true",
                        help="redraw robust.png from --out/robust.json without training")
    args = parser.parse_args(argv)
    if args.plot_only:
        recorded = json.loads((args.out / "robust.json").read_text(encoding="utf-8"))
        rules = list(dict.fromkeys(r["rule"] for r in recorded["runs"]))
        plot(recorded["runs"], rules, args.out / "robust.png", recorded["margin"])
        print(f"[robust] -> {args.out / 'robust.png'}")
        return 0
    if "fedavg" not in args.rules:
        parser.error("--rules must include fedavg: the clean FedAvg run is the reference")
    if any(not 1 <= p <= 3 for p in args.poisoned):
        parser.error("--poisoned: 1 to 3 of the 10 UAVs")
    tasks = [(args.rounds, rule, None, 0) for rule in args.rules]
    tasks += [(args.rounds, rule, attack, p) for p in args.poisoned for attack in args.attacks
              for rule in args.rules]
    print(f"[robust] {len(tasks)} runs of {args.rounds} rounds on {args.jobs} processes",
          flush=True)
    start = time.monotonic()
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(train_and_evaluate, *task) for task in tasks]
        for k, future in enumerate(futures, 1):
            row = future.result()
            rows.append(row)
            outcome = ("diverged" if row["ee"] is None else
                       f"EE {row['ee']:.2f} reward {row['reward']:,.0f} refused "
                       f"{row['refused_uploads']}")
            print(f"[robust] {k}/{len(tasks)} {row['rule']:>12} {row['attack']:>15} "
                  f"x{row['poisoned']}: {outcome} ({time.monotonic() - start:.0f} s)",
                  flush=True)
    rows = verdicts(rows, args.margin)
    wall_s = time.monotonic() - start
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robust.json").write_text(json.dumps(
        {"rounds": args.rounds, "margin": args.margin, "wall_s": wall_s, "runs": rows},
        indent=1) + "\n", encoding="utf-8")
    write_table(rows, args.rules, args.out, args.margin, args.rounds, wall_s)
    plot(rows, args.rules, args.out / "robust.png", args.margin)
    print(f"[robust] -> {args.out / 'table.md'}, {args.out / 'robust.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
