"""Run outputs: the per-round metrics CSV and the summary JSON, both written atomically.

CSV row ``r`` describes global model theta^(r) and round r (columns in docs/server.md):
the evaluation of theta^(r) (on eval rounds, blank otherwise) and the training of round r
(mu_global, participants, bytes, local-rollout metrics, how far the models moved). The last
row, r = R, holds only the evaluation of the final model. The whole file is rewritten through
a temp file + rename after every round, so a crash never leaves a partial row; the rows also
live in the checkpoint, so a resumed run rewrites exactly the rows it had.

Floats are written with ``repr`` (shortest round-trip form), so two runs with identical
numbers produce byte-identical CSVs. Wall-clock times are kept out of the CSV for that reason;
they are in the summary.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from feddpr_core.uav_ids import fleet_uav_ids

from .checkpoint import atomic_write_bytes

ROUND_COLUMNS = ("round", "mu_global", "participants", "bytes_down", "bytes_up")
TRAIN_COLUMNS = ("train_ee", "train_aoi", "train_reward")
# How far the round moved the models (L2 norms of parameter vectors): the participants' mean
# ||theta_j - theta^(r)|| after local training, and ||theta^(r+1) - theta^(r)||. Whether a
# proximal term binds shows here: it shrinks local_drift (docs/learning.md).
DRIFT_COLUMNS = ("local_drift", "global_step")
EVAL_COLUMNS = ("eval_ee", "eval_aoi", "eval_aoi_all", "eval_reward")
EVAL_PER_UAV = ("ee", "aoi", "reward")


def metrics_columns(num_uavs: int) -> tuple[str, ...]:
    """All CSV columns; per-UAV eval columns are ``eval_<metric>_uav<j>``, j = 1..J.

    ``participants`` holds the UAV ids of the round's uploads, space-separated.
    """
    per_uav = tuple(f"eval_{m}_uav{j}" for m in EVAL_PER_UAV for j in fleet_uav_ids(num_uavs))
    return ROUND_COLUMNS + TRAIN_COLUMNS + DRIFT_COLUMNS + EVAL_COLUMNS + per_uav


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        return " ".join(str(int(v)) for v in value)  # participants: space-separated ids
    return str(value)


def _plain(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class MetricsLog:
    """Rows of the metrics CSV, kept in memory and rewritten atomically on ``write``."""

    def __init__(self, path: str | Path, num_uavs: int) -> None:
        self.path = Path(path)
        self.num_uavs = int(num_uavs)
        self.columns = metrics_columns(self.num_uavs)
        self._known = frozenset(self.columns)
        self.rows: list[dict[str, Any]] = []

    def append(self, row: Mapping[str, Any]) -> None:
        unknown = set(row) - self._known
        if unknown:
            raise KeyError(f"unknown metrics columns {sorted(unknown)}")
        if "round" not in row:
            raise KeyError("a metrics row needs its 'round'")
        if self.rows and int(row["round"]) <= int(self.rows[-1]["round"]):
            raise ValueError(f"metrics rows must have increasing rounds: {row['round']} after "
                             f"{self.rows[-1]['round']}")
        self.rows.append({k: _plain(v) for k, v in row.items()})

    def write(self) -> None:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.columns)
        for row in self.rows:
            writer.writerow([_cell(row.get(c)) for c in self.columns])
        data = buffer.getvalue().encode("utf-8")
        atomic_write_bytes(self.path, lambda fh: fh.write(data))

    def state(self) -> list[dict[str, Any]]:
        """Rows for the checkpoint (plain Python values)."""
        return [dict(r) for r in self.rows]

    def load_state(self, rows: Iterable[Mapping[str, Any]]) -> None:
        self.rows = []
        for row in rows:
            self.append(row)


def eval_row(metrics: Mapping[str, Any] | None) -> dict[str, Any]:
    """Eval columns of ``{ee, aoi, aoi_all, reward, ee_per_uav, aoi_per_uav, reward_per_uav}``."""
    if metrics is None:
        return {}
    row: dict[str, Any] = {f"eval_{k}": float(metrics[k])
                           for k in ("ee", "aoi", "aoi_all", "reward") if k in metrics}
    for name in EVAL_PER_UAV:
        values = metrics.get(f"{name}_per_uav")
        if values is not None:
            for j, v in enumerate(np.asarray(values, dtype=np.float64).reshape(-1), start=1):
                row[f"eval_{name}_uav{j}"] = float(v)
    return row


def read_metrics_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def append_round_timing(path: str | Path, round_index: int, closed_at_unix_s: float,
                        duration_s: float, uav_ids: Iterable[int]) -> None:
    """Append one closed round to ``<run>/round_timing.jsonl`` (``RunPaths.round_timing``)."""
    line = json.dumps({"round": int(round_index), "closed_at_unix_s": float(closed_at_unix_s),
                       "duration_s": float(duration_s), "uav_ids": [int(u) for u in uav_ids]})
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(line + "\n")


def read_round_timing(path: str | Path) -> list[dict[str, Any]]:
    """Return the closed rounds of a ``round_timing.jsonl``, in the order they closed.

    Each has ``round``, ``closed_at_unix_s``, ``duration_s`` (s since the round opened) and
    ``uav_ids`` (the UAVs aggregated). A missing file reads as no rounds.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def rounds_recorded(run_dir: str | Path) -> int:
    """Return the rows of ``<run>/metrics.csv`` so far: the rounds written (0 before any).

    The file is replaced atomically, so a reader never sees half a row. The final
    evaluation adds a row of its own at the end of the run.
    """
    try:
        return len(read_metrics_csv(Path(run_dir) / "metrics.csv"))
    except FileNotFoundError:
        return 0


def write_json_atomic(path: str | Path, payload: Mapping[str, Any]) -> None:
    data = (json.dumps(_plain(payload), indent=2, sort_keys=True) + "\n").encode("utf-8")
    atomic_write_bytes(path, lambda fh: fh.write(data))


# Keys every summary JSON carries (docs/server.md explains each).
SUMMARY_KEYS = (
    "complete", "method", "seed", "config_hash", "param_count", "rounds_total",
    "rounds_completed", "bytes_down", "bytes_up", "bytes_total", "wall_time_s",
    "final_model_sha256", "final_eval", "train_last_rounds", "initial_eval",
)


def write_summary(path: str | Path, summary: Mapping[str, Any]) -> None:
    """Atomically write the summary JSON; it must carry every key of ``SUMMARY_KEYS``."""
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        raise KeyError(f"summary lacks keys {missing}")
    write_json_atomic(path, summary)


def read_summary(path: str | Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)
