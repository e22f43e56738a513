#!/usr/bin/env python3
"""Check that a fresh rerun reproduces committed results bit for bit.

    scripts/feddpr reproduce --seeds 0 --sweep-seeds 0 --out /tmp/rerun --no-report
    scripts/feddpr verify_results --rerun /tmp/rerun [--results results]

Every job of the rerun that the results directory also holds (same job id, i.e. the same
configuration hash) is compared: a training run by its final model hash and the bytes of its
metrics.csv (every round's metrics at full precision, so the whole trajectory), a floor by
its floor.json. The outcome, with the rerun's commit and command from its manifest, is written
to ``<results>/verification.json``, which the report cites next to the commit that produced
the results. A rerun of part of the plan (``reproduce --only``) is recorded beside the
earlier reruns and replaces those whose jobs it compared all of again.

What counts as reproduced is the numeric contract's (docs/experiments.md): where a rerun's
run is of its committed run's numeric class (the ``numerics`` each summary.json and
floor.json records), only bits do.
Elsewhere a run that is not bit-identical *agrees* when each of its last-window training
means (EE, AoI, reward) lies within ``AGREE_Z`` standard deviations of the committed seeds of
its configuration from the committed run, and a floor when its numbers agree to ``FLOOR_RTOL``.
Exit status 1 when anything differs beyond that, or nothing could be compared.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import re
import statistics
import sys
from pathlib import Path
from typing import Any, Sequence

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

import feddpr_results as results  # noqa: E402
from feddpr_core import numerics  # noqa: E402
from reproduce import RESULT_FILES  # noqa: E402

VERIFICATION_FILE = "verification.json"
AGREE_Z = 3.0          # a rerun's last-window means within 3 seed standard deviations
FLOOR_RTOL = 1e-6
_SEED_PART = re.compile(r"-s\d+-[0-9a-f]+$")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _result_file(run: Path) -> tuple[str, Path] | None:
    """Return (kind, path) of a job that writes one result file (a floor, a critic), or None."""
    for kind, name in RESULT_FILES.items():
        if (run / name).exists():
            return kind, run / name
    return None


def run_fingerprint(run: Path) -> dict | None:
    """Return the numeric fingerprint a run or floor recorded (None: made before fingerprints)."""
    found = _result_file(run)
    data = _read_json(found[1]) if found else results.read_summary(run)
    return (data or {}).get("numerics")


def _file_numbers(path: Path) -> Any:
    data = _read_json(path)
    return {k: v for k, v in data.items() if k != "numerics"} if isinstance(data, dict) else data


def compare_run(rerun: Path, committed: Path) -> tuple[str, str | None]:
    """("train" | "floor" | "critic" | "skip", why it differs or None)."""
    found = _result_file(rerun)
    if found:
        kind, path = found
        if not (committed / path.name).exists():
            return kind, f"no committed {path.name}"
        same = _file_numbers(path) == _file_numbers(committed / path.name)
        return kind, None if same else f"{path.name} differs"
    if not results.is_complete(rerun):
        return "skip", None              # the rerun did not finish this job
    if not results.is_complete(committed):
        return "train", "the committed run is not complete"
    new, old = results.read_summary(rerun), results.read_summary(committed)
    if new.get("final_model_sha256") != old.get("final_model_sha256"):
        return "train", "final model hash differs"
    try:
        same_csv = (results.metrics_path(rerun).read_bytes()
                    == results.metrics_path(committed).read_bytes())
    except OSError as exc:
        return "train", f"metrics.csv unreadable: {exc}"
    return "train", None if same_csv else "metrics.csv differs"


def numbers_agree(a: Any, b: Any, rtol: float) -> bool:
    """Tell whether ``a`` and ``b`` agree: same structure, strings and flags equal.

    Numbers agree within ``rtol`` (relative).
    """
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(numbers_agree(a[k], b[k], rtol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(numbers_agree(x, y, rtol) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=rtol, abs_tol=0.0) or (a != a and b != b)
    return a == b


def seed_spreads(committed_runs: Path) -> dict[str, dict[str, float]]:
    """Map each configuration (job id less its seed) to the spread over its committed seeds.

    The spread is the standard deviation, over those seeds, of each last-window training
    mean.
    """
    groups: dict[str, list[dict]] = {}
    for run in committed_runs.iterdir():
        if run.is_dir() and results.is_complete(run) and not _result_file(run):
            window = results.read_summary(run).get("train_last_rounds") or {}
            groups.setdefault(_SEED_PART.sub("", run.name), []).append(window)
    return {key: {m: statistics.stdev(w[m] for w in windows)
                  for m in ("ee", "aoi", "reward") if all(w.get(m) is not None for w in windows)}
            for key, windows in groups.items() if len(windows) >= 2}


def run_agrees(rerun: Path, committed: Path, spreads: dict) -> str | None:
    """Why a run that is not bit-identical is outside the contract's agreement, or None."""
    found = _result_file(rerun)
    if found:
        _, path = found
        return None if numbers_agree(_file_numbers(path), _file_numbers(committed / path.name),
                                     FLOOR_RTOL) \
            else f"{path.name} differs beyond rtol {FLOOR_RTOL:g}"
    spread = spreads.get(_SEED_PART.sub("", committed.name))
    if not spread:
        return "no other committed seeds of this configuration to judge the drift by"
    new = results.read_summary(rerun).get("train_last_rounds") or {}
    old = results.read_summary(committed).get("train_last_rounds") or {}
    for metric, sd in spread.items():
        z = abs(new[metric] - old[metric]) / sd if sd > 0 else math.inf
        if z > AGREE_Z:
            return (f"last-window {metric} {new[metric]:.4g} vs committed {old[metric]:.4g}: "
                    f"{z:.1f} seed standard deviations apart (> {AGREE_Z:g})")
    return None


def verify(rerun: Path, committed: Path) -> dict[str, Any]:
    rerun_runs, committed_runs = rerun / "runs", committed / "runs"
    if not rerun_runs.is_dir():
        raise SystemExit(f"[verify_results] {rerun_runs} does not exist: run scripts/feddpr "
                         f"reproduce --out {rerun} first")
    counts = {kind: {"compared": 0, "identical": 0, "agree": 0, "differ": []}
              for kind in ("train", "floor", "critic")}
    manifest = _read_json(rerun / "manifest.json") or {}
    spreads = None                     # read only once a run of another class needs them
    classes_apart: set[str] = set()
    not_committed = 0
    ids: dict[str, list[str]] = {kind: [] for kind in counts}
    for run in sorted(p for p in rerun_runs.iterdir() if p.is_dir()):
        if not (committed_runs / run.name).is_dir():
            not_committed += 1
            continue
        kind, why = compare_run(run, committed_runs / run.name)
        if kind == "skip":
            continue
        counts[kind]["compared"] += 1
        ids[kind].append(run.name)
        apart = numerics.differences(run_fingerprint(committed_runs / run.name),
                                     run_fingerprint(run))
        classes_apart.update(apart)
        if why is None:
            counts[kind]["identical"] += 1
            continue
        if not apart:
            counts[kind]["differ"].append(
                {"id": run.name, "why": why + " (same numeric class: bits promised)"})
            continue
        if spreads is None:
            spreads = seed_spreads(committed_runs)
        beyond = run_agrees(run, committed_runs / run.name, spreads)
        if beyond is None:
            counts[kind]["agree"] += 1
        else:
            counts[kind]["differ"].append({"id": run.name, "why": beyond})
    return {
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "rerun": {k: manifest.get(k) for k in ("command", "git_commit", "git_dirty",
                                               "git_dirty_paths", "started_utc",
                                               "updated_utc", "status")},
        # a rerun resumed over several invocations: the earlier ones made part of its runs
        "rerun_earlier_invocations": [
            {k: h.get(k) for k in ("command", "git_commit", "started_utc", "updated_utc")}
            for h in manifest.get("history") or []],
        "rerun_dir": str(rerun), "train": counts["train"], "floor": counts["floor"],
        "critic": counts["critic"],
        "numeric_class": {"same": not classes_apart, "differences": sorted(classes_apart)},
        "rerun_jobs_not_in_results": not_committed,
        "ids": ids,
    }


def committed_ids(committed: Path) -> dict[str, set[str]]:
    """Map each kind of job to the ids of the committed jobs of that kind."""
    ids: dict[str, set[str]] = {"train": set(), "floor": set(), "critic": set()}
    runs = committed / "runs"
    for run in (p for p in runs.iterdir() if p.is_dir()) if runs.is_dir() else ():
        found = _result_file(run)
        ids[found[0] if found else "train"].add(run.name)
    return ids


def recorded_verifications(committed: Path) -> list[dict]:
    """Return the reruns verification.json records, oldest first (a version 1 file: one)."""
    data = _read_json(committed / VERIFICATION_FILE)
    if not isinstance(data, dict):
        return []
    return list(data.get("verifications") or []) if data.get("version", 1) >= 2 else [data]


def merged(earlier: list[dict], record: dict, committed: Path) -> list[dict]:
    """Add a rerun's record to the earlier ones, dropping those it covers.

    A rerun of part of the results (``--only``, fewer seeds) stands beside the earlier
    reruns: it replaces an earlier record only when it compared every job that one did.
    A record of before the job ids were kept counts as covered by a rerun of every
    committed job alone.
    """
    new_ids = {kind: set(ids) for kind, ids in record["ids"].items()}
    everything = committed_ids(committed)
    full = all(new_ids.get(kind, set()) >= ids for kind, ids in everything.items())

    def covered(old: dict) -> bool:
        if "ids" not in old:
            return full
        return all(set(ids) <= new_ids.get(kind, set()) for kind, ids in old["ids"].items())
    return [old for old in earlier if not covered(old)] + [record]


def verdict(report: dict[str, Any]) -> str:
    """One line: what was reproduced, and which promise applied."""
    train, floor = report["train"], report["floor"]
    critic = report.get("critic") or {"compared": 0, "identical": 0, "differ": []}
    counts = (f"training runs {train['identical']} of {train['compared']} bit-identical, "
              f"{train.get('agree', 0)} agree; floors {floor['identical']} of "
              f"{floor['compared']} bit-identical, {floor.get('agree', 0)} agree")
    if critic["compared"]:
        counts += (f"; target-critic runs {critic['identical']} of {critic['compared']} "
                   f"bit-identical, {critic.get('agree', 0)} agree")
    klass = report.get("numeric_class") or {"same": True}
    promise = ("same numeric class as the results: bits promised" if klass["same"] else
               "another numeric class (" + "; ".join(klass["differences"]) + "): agreement "
               f"within the seed spread promised (|Δ| ≤ {AGREE_Z:g} sd of the committed seeds)")
    differ = len(train["differ"]) + len(floor["differ"]) + len(critic["differ"])
    return (f"{'REPRODUCED' if not differ else f'{differ} DIFFER'}: {counts}; {promise}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/feddpr verify_results",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--rerun", type=Path, required=True,
                        help="output directory of the fresh scripts/feddpr reproduce run")
    parser.add_argument("--results", type=Path, default=SCRIPTS.parent / "results",
                        help="committed results directory (default results/)")
    args = parser.parse_args(argv)
    report = verify(args.rerun.resolve(), args.results.resolve())
    records = merged(recorded_verifications(args.results), report, args.results)
    results.atomic_write_json(args.results / VERIFICATION_FILE, {
        "format": "feddpr-verification", "version": 2, "verifications": records})
    kinds = ("train", "floor", "critic")
    compared = sum(report[kind]["compared"] for kind in kinds)
    differ = [item for kind in kinds for item in report[kind]["differ"]]
    print(f"[verify_results] {verdict(report)} -> {args.results / VERIFICATION_FILE}")
    for item in differ:
        print(f"  DIFFERS {item['id']}: {item['why']}")
    return 0 if compared and not differ else 1


if __name__ == "__main__":
    sys.exit(main())
