#!/usr/bin/env python3
"""Check that a fresh rerun reproduces committed results bit for bit.

    scripts/feddpr reproduce --seeds 0 --sweep-seeds 0 --out /tmp/rerun --no-report
    scripts/feddpr verify_results --rerun /tmp/rerun [--results results]

Every job of the rerun that the results directory also holds (same job id, i.e. the same
configuration hash) is compared: a training run by its final model hash and the bytes of its
metrics.csv (every round's metrics at full precision, so the whole trajectory), a floor by
its floor.json. The outcome, with the rerun's commit and command from its manifest, is written
to ``<results>/verification.json``, which the report cites next to the commit that produced
the results. Exit status 1 when anything differs or nothing could be compared.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path
from typing import Any, Sequence

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

import feddpr_results as results  # noqa: E402
from reproduce import FLOOR_FILE  # noqa: E402

VERIFICATION_FILE = "verification.json"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def compare_run(rerun: Path, committed: Path) -> tuple[str, str | None]:
    """("train" | "floor" | "skip", why it differs or None)."""
    if (rerun / FLOOR_FILE).exists():
        if not (committed / FLOOR_FILE).exists():
            return "floor", "no committed floor.json"
        same = _read_json(rerun / FLOOR_FILE) == _read_json(committed / FLOOR_FILE)
        return "floor", None if same else "floor.json differs"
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


def verify(rerun: Path, committed: Path) -> dict[str, Any]:
    rerun_runs, committed_runs = rerun / "runs", committed / "runs"
    if not rerun_runs.is_dir():
        raise SystemExit(f"[verify_results] {rerun_runs} does not exist: run scripts/feddpr "
                         f"reproduce --out {rerun} first")
    counts = {kind: {"compared": 0, "identical": 0, "differ": []} for kind in ("train", "floor")}
    not_committed = 0
    for run in sorted(p for p in rerun_runs.iterdir() if p.is_dir()):
        if not (committed_runs / run.name).is_dir():
            not_committed += 1
            continue
        kind, why = compare_run(run, committed_runs / run.name)
        if kind == "skip":
            continue
        counts[kind]["compared"] += 1
        if why is None:
            counts[kind]["identical"] += 1
        else:
            counts[kind]["differ"].append({"id": run.name, "why": why})
    manifest = _read_json(rerun / "manifest.json") or {}
    return {
        "format": "feddpr-verification", "version": 1,
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "rerun": {k: manifest.get(k) for k in ("command", "git_commit", "git_dirty",
                                               "git_dirty_paths", "started_utc",
                                               "updated_utc", "status")},
        # a rerun resumed over several invocations: the earlier ones made part of its runs
        "rerun_earlier_invocations": [
            {k: h.get(k) for k in ("command", "git_commit", "started_utc", "updated_utc")}
            for h in manifest.get("history") or []],
        "rerun_dir": str(rerun), "train": counts["train"], "floor": counts["floor"],
        "rerun_jobs_not_in_results": not_committed,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/feddpr verify_results",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--rerun", type=Path, required=True,
                        help="output directory of the fresh scripts/feddpr reproduce run")
    parser.add_argument("--results", type=Path, default=SCRIPTS.parent / "results",
                        help="committed results directory (default results/)")
    args = parser.parse_args(argv)
    report = verify(args.rerun.resolve(), args.results.resolve())
    results.atomic_write_json(args.results / VERIFICATION_FILE, report)
    compared = report["train"]["compared"] + report["floor"]["compared"]
    differ = report["train"]["differ"] + report["floor"]["differ"]
    print(f"[verify_results] training runs: {report['train']['identical']} of "
          f"{report['train']['compared']} identical; floors: {report['floor']['identical']} of "
          f"{report['floor']['compared']} identical -> {args.results / VERIFICATION_FILE}")
    for item in differ:
        print(f"  DIFFERS {item['id']}: {item['why']}")
    return 0 if compared and not differ else 1


if __name__ == "__main__":
    sys.exit(main())
