"""The report's sections on the studies run beside the plan: μ sweeps and generalisation.

Each study writes its own directory under results/ (its script says how to rerun it); these
sections read what is there and skip a study that is absent:

- ``proximal/sweep.csv`` (``scripts/feddpr proximal_sweep``): can the proximal terms act on
  the PPO learners?
- ``target_critic/{sweep,heterogeneity}/*/table.csv`` (``scripts/feddpr target_critic
  --set …``), beside the plan's own ``runs/critic-*``: the target critic's μ sweep.
- ``generalisation/table.csv`` (``scripts/feddpr generalisation``): the training layout
  against unseen ones, for every method and floor.
"""

from __future__ import annotations

import ast
import csv
import json
import math
import re
from pathlib import Path
from typing import Sequence

import numpy as np

import feddpr_plots as plots
import feddpr_stats as st
from feddpr_results import md_table
from target_critic import LAYOUTS, REFERENCES

SWEEP_SETTINGS = re.compile(r"(\{[^{}]*\});")     # the overrides in a table.md's first line
RESULT_KEYS = tuple(f"{metric}_{layout}" for layout, _ in LAYOUTS for metric in ("ee", "reward"))
PAPER_FEDDPR = "feddpr mu_global=0.005->0.0001, mu_local=0.001"   # proximal_sweep's label


def _rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _ci(values: Sequence[float]) -> tuple[float, float, float]:
    ci = st.mean_ci(values)
    return ci.mean, ci.lo, ci.hi


def _fmt_ci(c: tuple[float, float, float], digits: int) -> str:
    mean, lo, hi = c
    if math.isnan(lo):
        return f"{mean:+.{digits}f}"
    return f"{mean:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"


def _section(title: str, prose: str, figure: Path | None, caption: str,
             table: str) -> list[str]:
    return [f"## {title}", "", prose, "",
            f"![{caption}](figures/{figure.name})" if figure else "", "", table, ""]


# ------------------------------------------------------------------ the PPO learners
def section_proximal_sweep(out: Path, figures: Path) -> list[str]:
    """Show μ against the pull it exerts and the local drift it leaves, PPO under SGD."""
    path = out / "proximal" / "sweep.csv"
    if not path.exists():
        return []
    rows = _rows(path)
    table = (out / "proximal" / "sweep.md").read_text(encoding="utf-8").strip() \
        if (out / "proximal" / "sweep.md").exists() else ""
    figure = _plot_proximal(rows, figures / "proximal_sweep.png")
    rounds = sorted({r["rounds"] for r in rows})
    held = sorted((float(r["predicted_pull_first_round"]), r["label"]) for r in rows
                  if float(r["drift_vs_fedavg"]) < 0.9)
    paper = next((r for r in rows if r["label"] == PAPER_FEDDPR), None)
    prose = (
        "Under SGD at learning rate lr a proximal term μ/2·‖θ − θ_anchor‖² moves θ towards "
        "its anchor by lr·μ of the gap at each step, so the steps of a round remove at most "
        "1 − (1 − lr·μ)^steps of the drift (*SGD pull per round, predicted*: an upper bound, "
        "the clipped PPO gradient keeps pushing). *Local drift*: the participants' mean "
        "‖θ_j − θ_global‖ after local training, second half of the run. "
        + (f"FedDPR at the paper's μ pulls {100 * float(paper['predicted_pull_first_round']):.2f}"
           f" % a round, and its drift is {float(paper['drift_vs_fedavg']):.3f} of "
           "FedAvg's. " if paper else "")
        + (f"The drift falls below 0.9 of FedAvg's only from a predicted pull of "
           f"{100 * held[0][0]:.0f} % a round ({held[0][1]}). " if held else
           "No setting brings the drift below 0.9 of FedAvg's. ")
        + "(`results/proximal/`, `scripts/feddpr proximal_sweep`, "
        f"{', '.join(rounds)} rounds, the paper's configuration otherwise; docs/learning.md, "
        "\"Can the proximal terms act?\")")
    return _section("Can the proximal terms act? The μ sweep of the PPO learners", prose,
                    figure, "The PPO learners' μ sweep", table)


def _plot_proximal(rows: list[dict], png: Path) -> Path | None:
    plt = plots.plt
    pull = np.array([float(r["predicted_pull_first_round"]) for r in rows])
    if not len(pull):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    x = np.maximum(pull * 100, 1e-2)            # FedAvg's 0 % drawn at the axis' left end
    families = [r["label"].split()[0] for r in rows]
    for family, marker in (("fedavg", "s"), ("fedprox", "o"), ("feddpr", "^")):
        keep = np.array([f == family for f in families])
        if keep.any():
            for ax, key in zip(axes, ("drift_vs_fedavg", "eval_ee")):
                ax.scatter(x[keep], [float(r[key]) for r, k in zip(rows, keep) if k],
                           marker=marker, label=family)
    for ax, ylabel in zip(axes, ("local drift / FedAvg's", "held-out EE (Kbits/J)")):
        ax.set_xscale("log")
        ax.set_xlabel("predicted SGD pull per round (%)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("Proximal terms under SGD: the pull a μ exerts, and what it does "
                 "(FedAvg's 0 % at the left edge)")
    fig.tight_layout()
    return plots.save_figure(fig, png)


# ------------------------------------------------------------------ the target critic
def critic_sweep_points(out: Path) -> list[dict]:
    """Return one point per critic configuration: label, spread and differences from kmax_dash.

    The plan's own critics (``runs/critic-*``: the paper's μ and FedAvg's) come first, then
    each study directory, in name order.
    """
    sources: list[tuple[str, dict, list[dict]]] = []
    plan = [_plan_row(p) for p in sorted((out / "runs").glob("critic-*/critic.json"))]
    if plan:
        sources.append(("the plan (`runs/critic-*`)", {}, plan))
    for kind in ("sweep", "heterogeneity"):
        for table in sorted((out / "target_critic" / kind).glob("*/table.csv")):
            sources.append((table.parent.name, _study_settings(table.parent), _rows(table)))
    points = []
    for name, settings, rows in sources:
        floor = next((r for r in rows if r["method"] == "kmax_dash"), None)
        if floor is None:
            continue
        methods = sorted({r["method"] for r in rows} - set(REFERENCES),
                         key=lambda m: ("feddpr", "fedprox", "fedavg").index(m)
                         if m in ("feddpr", "fedprox", "fedavg") else 9)
        for method in methods:
            mine = [r for r in rows if r["method"] == method]
            point = {"source": name, "method": method, "settings": settings,
                     "n": len(mine), "spread": float(np.mean([float(r["spread"])
                                                              for r in mine]))}
            for key in RESULT_KEYS:
                point[key] = _ci([float(r[key]) - float(floor[key]) for r in mine])
            point["floor"] = (float(floor["ee_fixed"]), float(floor["reward_fixed"]))
            points.append(point)
    return points


def _plan_row(path: Path) -> dict:
    """Return a plan's critic.json as the row of a study's table.csv (None as "nan")."""
    data = json.loads(path.read_text(encoding="utf-8"))
    return {key: "nan" if data.get(key) is None else data[key]
            for key in ("method", "seed", "spread", *RESULT_KEYS)}


def _study_settings(study: Path) -> dict:
    """Return the overrides a study ran with, from its table.md's first line ({} unknown)."""
    try:
        first = (study / "table.md").read_text(encoding="utf-8").splitlines()[0]
        found = SWEEP_SETTINGS.search(first)
        return ast.literal_eval(found.group(1)) if found else {}
    except (OSError, IndexError, ValueError, SyntaxError):
        return {}


def _point_label(point: dict) -> str:
    settings = ", ".join(f"{key.split('.', 1)[-1]} {value:g}" if isinstance(value, (int, float))
                         else f"{key.split('.', 1)[-1]} {value}"
                         for key, value in point["settings"].items())
    if not settings:   # the plan's critics
        settings = "no proximal term" if point["method"] == "fedavg" else "the paper's μ"
    return f"{point['method']}: {settings}"


def section_critic_sweep(out: Path, figures: Path) -> list[str]:
    """Compare the target critic with kmax_dash by how tightly μ holds the local critics."""
    points = critic_sweep_points(out)
    if not points or not (out / "target_critic").is_dir():
        return []     # the plan's critics alone: their own section has them
    rows = [[str(i), _point_label(p), p["n"], f"{p['spread']:.3f}", _fmt_ci(p["ee_fixed"], 2),
             _fmt_ci(p["reward_fixed"], 0), _fmt_ci(p["ee_per_episode"], 2),
             _fmt_ci(p["reward_per_episode"], 0),
             f"{p['floor'][0]:.2f} / {p['floor'][1]:,.0f}"] for i, p in enumerate(points, 1)]
    figure = _plot_critic(points, figures / "target_critic_sweep.png")
    prose = (
        "The critic's local fit is exact: (G + (ridge + Σμ)·I)⁻¹ (M + Σ μ·anchor), so a μ "
        "outweighs the data along every direction where the features' second moments G are "
        "smaller than it (their eigenvalues run from 5·10⁻⁴ to 4·10²), unlike the PPO "
        "learners' SGD above. *Local spread*: the last round's local critics' mean distance "
        "from the global critic, over its norm. Differences are the seeds' critics minus "
        "kmax_dash at the same setting, mean [95% CI]; \"the paper's μ\" is the plan's "
        "FedDPR (μ_global 5·10⁻³ → 10⁻⁴, μ_local 10⁻³) and FedProx (μ 10⁻³). "
        "(`results/target_critic/`, `scripts/feddpr target_critic --set KEY=VALUE`, 200 "
        "rounds, the learner preset; docs/learning.md, \"A federated critic above "
        "kmax_dash\".)")
    header = ["#", "critic", "n", "local spread", "EE − kmax_dash", "reward − kmax_dash",
              "unseen layouts: EE −", "unseen: reward −", "kmax_dash EE / reward"]
    table = md_table(header, rows)
    return _section("The target critic's μ sweep", prose, figure,
                    "The target critic's μ sweep", table)


def _plot_critic(points: list[dict], png: Path) -> Path | None:
    plt = plots.plt
    if not points:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, ylabel in ((axes[0], "ee_fixed", "EE − kmax_dash (Kbits/J)"),
                            (axes[1], "reward_fixed", "reward − kmax_dash")):
        for number, p in enumerate(points, 1):
            mean, lo, hi = p[key]
            err = [[0.0 if math.isnan(lo) else mean - lo], [0.0 if math.isnan(hi) else hi - mean]]
            marker = {"feddpr": "^", "fedprox": "o", "fedavg": "s"}.get(p["method"], "x")
            ax.errorbar(p["spread"], mean, yerr=err, fmt=marker, capsize=3)
            ax.annotate(str(number), (p["spread"], mean), fontsize=7, xytext=(4, 2),
                        textcoords="offset points")   # the table's row
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("local spread (log; smaller = held tighter by μ)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    fig.suptitle("The target critic against kmax_dash, by how tightly μ holds the local "
                 "critics (held-out episodes, training layouts; ^ FedDPR, o FedProx, "
                 "s FedAvg; numbers: the table's rows)", fontsize=9)
    fig.tight_layout()
    return plots.save_figure(fig, png)


# ------------------------------------------------------------------ generalisation
def section_generalisation(out: Path, figures: Path) -> list[str]:
    """Show each method and floor on the training layout and on unseen ones."""
    path = out / "generalisation" / "table.csv"
    if not path.exists():
        return []
    rows = _rows(path)
    table = (out / "generalisation" / "table.md").read_text(encoding="utf-8").strip()
    figure = _plot_generalisation(rows, figures / "generalisation.png")
    prose = (
        "Every run trains on one UE layout per area (`env.ue_layout: fixed`). Here each "
        "Fig. 3 global model, each final critic of FedDPR as the agents train it (`feddpr "
        "critic`) and each floor flies the held-out episodes twice: with the "
        "training layouts, and with UE layouts drawn anew per episode (`per_episode`). "
        "(`results/generalisation/`, `scripts/feddpr generalisation`; the target critic's "
        "unseen-layout columns are in its sections above.)")
    return _section("Generalisation: the training layout against unseen ones", prose, figure,
                    "Training layout against unseen ones", table)


def generalisation_values(out: Path, row: str, layout: str, metric: str) -> dict[int, float]:
    """Return seed -> ``metric`` of a generalisation table row on ``layout``; {} if none."""
    path = out / "generalisation" / "table.csv"
    if not path.exists():
        return {}
    return {int(r["seed"]): float(r[metric]) for r in _rows(path)
            if r["row"] == row and r["layout"] == layout}


def _plot_generalisation(rows: list[dict], png: Path) -> Path | None:
    plt = plots.plt
    labels = list(dict.fromkeys(r["row"] for r in rows))
    if not labels:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    x = np.arange(len(labels))
    for ax, metric, ylabel in ((axes[0], "ee", "EE (Kbits/J)"), (axes[1], "reward", "reward")):
        for offset, layout, name in ((-0.2, "fixed", "training layout"),
                                     (0.2, "per_episode", "unseen layouts")):
            values = [[float(r[metric]) for r in rows
                       if r["row"] == label and r["layout"] == layout] for label in labels]
            ax.bar(x + offset, [np.mean(v) if v else np.nan for v in values], width=0.4,
                   label=name)
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend()
    fig.suptitle("Held-out episodes, training UE layouts against unseen ones")
    fig.tight_layout()
    return plots.save_figure(fig, png)


def sections(out: Path, figures: Path) -> list[str]:
    """Return every study's section, in the report's order."""
    return [*section_proximal_sweep(out, figures), *section_critic_sweep(out, figures),
            *section_generalisation(out, figures)]
