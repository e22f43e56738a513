"""The one place that knows the trainer's run-directory format (docs/server.md).

Everything in scripts/ that reads a run (report, plots, reproduce) goes through here, so a
renamed column or file changes one mapping, not every script. Reading is defensive: each
canonical name lists the column names it may have, and a missing column reads as NaN.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
CONFIG_FILE = "config.yaml"

METRICS = ("ee", "aoi", "reward")
METRIC_LABELS = {"ee": "energy efficiency (Kbits/J)", "aoi": "AoI / waiting time (s)",
                 "reward": "cumulative reward"}

# canonical name -> accepted CSV column names, first match wins
COLUMNS = {
    "round": ("round", "fl_round"),
    "train_ee": ("train_ee", "train_energy_efficiency", "ee"),
    "train_aoi": ("train_aoi", "train_avg_aoi", "aoi"),
    "train_reward": ("train_reward", "train_cumulative_reward", "reward"),
    "eval_ee": ("eval_ee", "eval_energy_efficiency"),
    "eval_aoi": ("eval_aoi", "eval_avg_aoi"),
    "eval_reward": ("eval_reward", "eval_cumulative_reward"),
    "bytes_down": ("bytes_down",),
    "bytes_up": ("bytes_up",),
    "mu_global": ("mu_global",),
}


def _float(text: Any) -> float:
    if text is None:
        return math.nan
    text = str(text).strip()
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        return math.nan


@dataclass
class RunData:
    """One run's per-round series (NaN where a row has no value) and its summary."""

    path: Path
    rounds: np.ndarray                                     # (rows,) int
    series: dict[str, np.ndarray] = field(default_factory=dict)  # canonical name -> (rows,)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return bool(self.summary.get("complete", False))

    @property
    def rounds_total(self) -> int:
        total = self.summary.get("rounds_total")
        if total is None:   # summary missing: the last row is r = R (final evaluation)
            return int(self.rounds.max()) if self.rounds.size else 0
        return int(total)

    def train(self, metric: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (rounds, values) of the training-rollout metric, rows that have one."""
        return self._present(f"train_{metric}")

    def eval(self, metric: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (rounds, values) of the held-out evaluation, eval rows only."""
        return self._present(f"eval_{metric}")

    def _present(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        values = self.series.get(name, np.full(self.rounds.shape, np.nan))
        keep = np.isfinite(values)
        return self.rounds[keep], values[keep]


def metrics_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / METRICS_FILE


def summary_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / SUMMARY_FILE


def read_summary(run_dir: str | Path) -> dict[str, Any] | None:
    path = summary_path(run_dir)
    if not path.exists():
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, json.JSONDecodeError):
        return None


def is_complete(run_dir: str | Path) -> bool:
    summary = read_summary(run_dir)
    return bool(summary and summary.get("complete"))


def load_run(path: str | Path) -> RunData:
    """Load a run directory, or a metrics CSV path (its directory is searched for the summary)."""
    path = Path(path)
    csv_path = path if path.suffix == ".csv" else metrics_path(path)
    run_dir = csv_path.parent
    with open(csv_path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    header = set(rows[0]) if rows else set()
    series: dict[str, np.ndarray] = {}
    for name, candidates in COLUMNS.items():
        column = next((c for c in candidates if c in header), None)
        if column is not None:
            series[name] = np.array([_float(r.get(column)) for r in rows], dtype=np.float64)
    if "round" in series:
        rounds = series.pop("round").astype(np.int64)
    else:
        rounds = np.arange(len(rows), dtype=np.int64)
    return RunData(run_dir, rounds, series, read_summary(run_dir) or {})


def last_window(rounds_total: int, window: int | None = None) -> int:
    """Return the number of rounds averaged for a Fig. 4/5 point.

    The paper's last 100 of 300, i.e. the last third of the run (100 rounds at R = 300; at
    least one).
    """
    if window is not None:
        return max(1, min(int(window), rounds_total))
    return max(1, min(100, int(round(rounds_total / 3.0))))


def window_means(run: RunData, window: int | None = None) -> dict[str, float]:
    """Return the mean of each metric over the last ``window`` rounds.

    Train rows r in [R-w, R), eval rows r in [R-w, R] (the evaluations of those rounds'
    models, including the final one).
    """
    total = run.rounds_total
    w = last_window(total, window)
    out: dict[str, float] = {}
    for metric in METRICS:
        r, v = run.train(metric)
        sel = v[(r >= total - w) & (r < total)]
        out[f"train_{metric}"] = float(sel.mean()) if sel.size else math.nan
        r, v = run.eval(metric)
        sel = v[(r >= total - w) & (r <= total)]
        out[f"eval_{metric}"] = float(sel.mean()) if sel.size else math.nan
    return out


# ---- atomic writes: a crash never leaves a half-written output file ---------------------
def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Return a Markdown table of ``header`` and ``rows`` (cells as str())."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write_with(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, payload: Any) -> None:
    """JSON (numpy values made plain, non-finite floats as null), written like a summary."""
    from feddpr_server.metrics import write_json_atomic

    write_json_atomic(path, payload)


def atomic_write_with(path: str | Path, writer: Callable[[Any], None]) -> None:
    """Write a binary file with ``writer(fh)`` (e.g. matplotlib's savefig) through a temp file.

    The temp file is fsynced and renamed into place: the trainer's own atomic write.
    """
    from feddpr_server.checkpoint import atomic_write_bytes as write_via_temp_file

    write_via_temp_file(path, writer)
