"""Figures in the style of the paper's Figs. 3-5 (matplotlib, Agg backend, PNG).

- ``plot_learning_curves(runs, out_png, title)``: energy efficiency (Kbits/J), AoI (s) and
  cumulative reward against the FL round, three panels (Fig. 3). ``runs`` maps a label to one
  metrics CSV / run directory, or to a list of them (seeds): then the line is the mean over
  seeds and the band its 95% t-interval.
- ``plot_sweep(points, out_png, title, xlabel)``: one marker line per method with 95% CI error
  bars against a swept setting (Figs. 4 and 5).
- ``plot_bars(groups, out_png, title)``: ablation bars with CI error bars.
Every figure is written through a temp file and renamed, so a PNG is never half-written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from feddpr_results import (METRIC_LABELS, METRICS, RunData, atomic_write_with,  # noqa: E402
                            load_run)
from feddpr_stats import t_quantile  # noqa: E402

FLOOR_STYLES = ("--", ":", "-.", (0, (6, 2, 1, 2, 1, 2)), (0, (1, 3)))
PANEL_TITLES = {"ee": "(a) energy efficiency", "aoi": "(b) waiting time (AoI)",
                "reward": "(c) cumulative reward"}


def _as_runs(value) -> list[RunData]:
    items = value if isinstance(value, (list, tuple)) else [value]
    return [v if isinstance(v, RunData) else load_run(v) for v in items]


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """Trailing mean over ``width`` points (shorter at the start), NaN-aware."""
    if width <= 1:
        return values
    out = np.empty_like(values)
    for i in range(values.size):
        chunk = values[max(0, i - width + 1): i + 1]
        chunk = chunk[np.isfinite(chunk)]
        out[i] = chunk.mean() if chunk.size else np.nan
    return out


def seed_band(curves: Sequence[tuple[np.ndarray, np.ndarray]], level: float = 0.95
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Align per-seed (rounds, values) on their common rounds -> (rounds, mean, lo, hi).

    With one seed lo = hi = mean (no band).
    """
    common = None
    for rounds, _ in curves:
        common = set(rounds.tolist()) if common is None else common & set(rounds.tolist())
    grid = np.array(sorted(common or ()), dtype=np.int64)
    if grid.size == 0:
        empty = np.array([], dtype=np.float64)
        return grid, empty, empty, empty
    stack = np.stack([v[np.searchsorted(r, grid)] for r, v in
                      ((np.asarray(r), np.asarray(v)) for r, v in curves)])
    mean = np.nanmean(stack, axis=0)
    n = stack.shape[0]
    if n < 2:
        return grid, mean, mean.copy(), mean.copy()
    half = t_quantile(0.5 + level / 2, n - 1) * np.nanstd(stack, axis=0, ddof=1) / math.sqrt(n)
    return grid, mean, mean - half, mean + half


def save_figure(fig, out_png: str | Path) -> Path:
    out_png = Path(out_png)
    atomic_write_with(out_png, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    return out_png


def plot_learning_curves(runs: Mapping[str, object], out_png: str | Path, title: str,
                         source: str = "train", smooth: int = 1,
                         floors: Mapping[str, Mapping[str, float]] | None = None) -> Path:
    """Plot three panels (EE, AoI, reward) vs round.

    ``runs``: label -> path or list of paths (metrics CSV or run directory). ``source``:
    'train' (every round's rollouts) or 'eval' (held-out evaluations). ``smooth``: trailing
    moving average over that many points, applied per seed before the mean and CI.
    ``floors``: scripted policy -> {metric: value} on the held-out layouts, drawn as dashed
    horizontal lines (what learning has to beat).
    """
    if source not in ("train", "eval"):
        raise ValueError(f"source must be 'train' or 'eval', got {source!r}")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    loaded = {label: _as_runs(value) for label, value in runs.items()}
    for ax, metric in zip(axes, METRICS):
        for label, group in loaded.items():
            curves = []
            for run in group:
                r, v = run.train(metric) if source == "train" else run.eval(metric)
                curves.append((r, _moving_average(v, smooth)))
            rounds, mean, lo, hi = seed_band(curves)
            if rounds.size == 0:
                continue
            n = len(group)
            (line,) = ax.plot(rounds, mean, label=f"{label} (n={n})" if n > 1 else label,
                              marker="o" if rounds.size < 12 else None, markersize=3)
            if n > 1:
                ax.fill_between(rounds, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
        for k, (policy, values) in enumerate(sorted((floors or {}).items())):
            if values.get(metric) is not None:
                ax.axhline(values[metric], linestyle=FLOOR_STYLES[k % len(FLOOR_STYLES)],
                           linewidth=1.1, color="0.25", label=f"floor: {policy}")
        ax.set_title(PANEL_TITLES[metric])
        ax.set_xlabel("FL round")
        ax.set_ylabel(METRIC_LABELS[metric])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    band = "mean and 95% CI over seeds" if any(len(g) > 1 for g in loaded.values()) else ""
    fig.suptitle(f"{title}" + (f" — {band}" if band else ""))
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_sweep(points: Mapping[str, Mapping[float, Mapping[str, tuple[float, float, float]]]],
               out_png: str | Path, title: str, xlabel: str) -> Path:
    """Plot ``points``: method -> x -> metric -> (mean, lo, hi).

    Error bars are the 95% CI (no bar where the CI is undefined, e.g. one seed).
    """
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for ax, metric in zip(axes, METRICS):
        for i, (method, by_x) in enumerate(points.items()):
            xs = sorted(by_x)
            if not xs:
                continue
            mean = np.array([by_x[x][metric][0] for x in xs], dtype=np.float64)
            lo = np.array([by_x[x][metric][1] for x in xs], dtype=np.float64)
            hi = np.array([by_x[x][metric][2] for x in xs], dtype=np.float64)
            err = np.vstack([np.nan_to_num(mean - lo), np.nan_to_num(hi - mean)])
            # small horizontal offsets keep overlapping error bars readable
            span = (max(xs) - min(xs)) if len(xs) > 1 else 1.0
            offset = (i - (len(points) - 1) / 2) * 0.01 * span
            ax.errorbar(np.array(xs, dtype=np.float64) + offset, mean, yerr=err, marker="o",
                        capsize=3, label=method)
        ax.set_title(PANEL_TITLES[metric])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(METRIC_LABELS[metric])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_bars(groups: Mapping[str, Mapping[str, tuple[float, float, float]]],
              out_png: str | Path, title: str) -> Path:
    """Plot ``groups``: label -> metric -> (mean, lo, hi); one panel per metric."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    labels = list(groups)
    x = np.arange(len(labels))
    for ax, metric in zip(axes, METRICS):
        mean = np.array([groups[k][metric][0] for k in labels], dtype=np.float64)
        lo = np.array([groups[k][metric][1] for k in labels], dtype=np.float64)
        hi = np.array([groups[k][metric][2] for k in labels], dtype=np.float64)
        err = np.vstack([np.nan_to_num(mean - lo), np.nan_to_num(hi - mean)])
        ax.bar(x, np.nan_to_num(mean), yerr=err, capsize=3, color="tab:blue", alpha=0.7)
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
        ax.set_title(PANEL_TITLES[metric])
        ax.set_ylabel(METRIC_LABELS[metric])
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out_png)
