#!/usr/bin/env python3
"""The reproduction report: our numbers beside the paper's, with paired tests and verdicts.

    scripts/feddpr report [--out results/]

Reads ``<out>/manifest.json`` (written by reproduce.py: which job belongs to which experiment)
and the run directories under ``<out>/runs/``; writes ``report.md``, ``figures/*.png`` and
``tables/*.csv``. Only complete runs enter the statistics; incomplete ones are listed.

Every point is a mean over seeds with a 95% t-interval. Every claimed difference between two
methods is tested paired by seed (same seed = same initial model, same training layouts):
paired t-test, sign-flip permutation test and the CI of the mean difference. Each claim gets a
verdict from its CI (feddpr_stats.band_verdict / direction_verdict):
- "about v" claims: holds if the CI lies inside v +- 10%, does not hold if the CI misses that
  band entirely, inconclusive otherwise;
- "A better than B" claims: holds if the CI of the paired difference excludes 0 on the claimed
  side, does not hold if it excludes 0 on the other side, inconclusive otherwise.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

import numpy as np  # noqa: E402

import feddpr_plots as plots  # noqa: E402
import feddpr_stats as st  # noqa: E402
import report_studies  # noqa: E402
from verify_results import recorded_verifications  # noqa: E402
from reproduce import RESULT_FILES  # noqa: E402 -- the jobs that write one file (floor, critic)
from target_critic import REFERENCES as CRITIC_REFERENCES  # noqa: E402
from generalisation import critic_row  # noqa: E402
from report_studies import generalisation_values  # noqa: E402
from feddpr_core import numerics  # noqa: E402
from feddpr_results import (METRICS, RunData, atomic_write_text, last_window,  # noqa: E402
                            load_run, md_table, window_means)

REL_TOL = 0.10             # "approximately v" = within +-10% of v
PCT_TOL = 0.10             # "+61%" = within +-10 percentage points
COMPARABLE_TOL = 0.05      # "comparable": no more than 5% below
EQUIVALENCE_MARGIN = 0.02  # TOST: "no difference" is said within +-2% of the other's mean
SOURCES = ("train", "eval")
METHOD_ORDER = ("feddpr", "fedavg", "fedprox", "fedkl", "fmarl")
METHOD_NAMES = {"feddpr": "FedDPR", "fedavg": "FedAvg", "fedprox": "FedProx",
                "fedkl": "FedKL", "fmarl": "FMARL"}

# The paper's numbers (section 4.2-4.3), used only as the reference column.
PAPER = {
    "ee": {"feddpr": 11.7, "fedprox": 11.7, "fmarl": 10.0},
    "ee_below": {"fedkl": 7.5},
    "aoi": {"fedkl": 60.0, "feddpr": 30.0, "fedprox": 30.0},
    "ee_gain_vs_fedkl": 0.61, "aoi_change_vs_fedkl": -0.52,
    "crossover_round": 100, "rounds": 300,
    "kmax_fedkl_aoi_above": 64.0, "kmax_feddpr_aoi_below": 29.0,
    "mapsize_feddpr_aoi_below": 30.0, "mapsize_best_up_to": 320.0,
    "param_count": 122_254, "num_uavs": 10, "comm_total_gb": 2.93,
}


class ReportError(RuntimeError):
    """The results directory cannot be reported on (no manifest, unreadable)."""


# ------------------------------------------------------------------------------- loading
@dataclass
class Point:
    """One finished job: its attributes and its last-window means (per source and metric)."""

    id: str
    kind: str
    attrs: dict
    experiments: list
    values: dict                       # "train_ee", "eval_aoi", ...
    run: RunData | None = None
    summary: dict = field(default_factory=dict)


@dataclass
class Results:
    out: Path
    manifest: dict
    points: list[Point]
    incomplete: list[str]
    window: int | None

    def select(self, experiment: str, kind: str = "train", **attrs: Any) -> list[Point]:
        return [p for p in self.points if experiment in p.experiments and p.kind == kind
                and all(_same(p.attrs.get(k), v) for k, v in attrs.items())]

    def by_seed(self, experiment: str, key: str, kind: str = "train", **attrs: Any
                ) -> dict[int, float]:
        return {int(p.attrs["seed"]): p.values.get(key, math.nan)
                for p in self.select(experiment, kind, **attrs)}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def load_results(out: Path) -> Results:
    manifest_path = out / "manifest.json"
    if not manifest_path.exists():
        raise ReportError(f"{manifest_path} not found: run scripts/feddpr reproduce first")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ReportError(f"{manifest_path} is not valid JSON: {exc}") from exc
    points, incomplete = [], []
    for job in manifest.get("jobs", []):
        run_dir = out / "runs" / job["id"]
        if job["kind"] in RESULT_FILES:
            path = run_dir / RESULT_FILES[job["kind"]]
            data = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
            if not data.get("complete"):
                incomplete.append(job["id"])
                continue
            values = data        # a critic's numbers (scripts/target_critic.py), as they are
            if job["kind"] == "floor":
                values = {f"eval_{m}": float(data.get(f"eval_{m}", math.nan)) for m in METRICS}
                values.update({f"train_{m}": math.nan for m in METRICS})
            points.append(Point(job["id"], job["kind"], job["attrs"], job["experiments"],
                                values, summary=data))
            continue
        if not (run_dir / "metrics.csv").exists():
            incomplete.append(job["id"])
            continue
        run = load_run(run_dir)
        if not run.complete:
            incomplete.append(job["id"])
            continue
        points.append(Point(job["id"], "train", job["attrs"], job["experiments"],
                            window_means(run), run, run.summary))
    return Results(out, manifest, points, incomplete, None)


# ------------------------------------------------------------------------------- formatting
def fmt(x: Any, nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{nd}f}"


def fmt_ci(ci: st.MeanCI, nd: int = 2) -> str:
    if ci.n == 0:
        return "—"
    if ci.n < 2 or not math.isfinite(ci.lo):
        return f"{fmt(ci.mean, nd)} (n=1)"
    return f"{fmt(ci.mean, nd)} [{fmt(ci.lo, nd)}, {fmt(ci.hi, nd)}]"


def fmt_pct(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{100 * x:+.1f}%"


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(["" if (isinstance(c, float) and not math.isfinite(c)) else
                         (repr(c) if isinstance(c, float) else c) for c in row])
    atomic_write_text(path, buffer.getvalue())


def method_label(method: str) -> str:
    return METHOD_NAMES.get(method, method)


# ------------------------------------------------------------------------------- claims
@dataclass
class Claim:
    id: str
    text: str                  # what the paper says
    paper: str                 # the paper's number
    ours: dict                 # source -> formatted number
    verdict: dict              # source -> verdict
    detail: dict               # source -> how much and with what confidence


def _ci_of(values: dict[int, float]) -> st.MeanCI:
    return st.mean_ci(list(values.values()))


def _paired_text(test: st.PairedResult, nd: int = 2) -> str:
    if test.n < 2:
        return f"n={test.n} paired seeds: no test"
    return (f"diff {fmt(test.mean_diff, nd)} [{fmt(test.ci.lo, nd)}, {fmt(test.ci.hi, nd)}] "
            f"({fmt_pct(test.rel_diff)}), paired t p={fmt(test.p_t, 3)}, "
            f"sign-flip p={fmt(test.p_perm, 3)}, n={test.n}")


def _relative(a: dict[int, float], b: dict[int, float]) -> dict[int, float]:
    """Per-seed a/b - 1 (paired relative change)."""
    return {s: a[s] / b[s] - 1.0 for s in a if s in b and b[s] and math.isfinite(a[s])
            and math.isfinite(b[s])}


def _ratio(a: dict[int, float], b: dict[int, float]) -> dict[int, float]:
    return {s: a[s] / b[s] for s in a if s in b and b[s] and math.isfinite(a[s])
            and math.isfinite(b[s])}


def _no_data(source: str) -> tuple[str, str, str]:
    return "—", st.INCONCLUSIVE, "not run / no complete runs"


def claim_about(res: Results, cid: str, text: str, method: str, metric: str,
                value: float) -> Claim:
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        ci = _ci_of(res.by_seed("fig3", f"{src}_{metric}", method=method))
        if ci.n == 0:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        lo, hi = value * (1 - REL_TOL), value * (1 + REL_TOL)
        ours[src] = fmt_ci(ci)
        verdict[src] = st.band_verdict(ci.lo, ci.hi, lo, hi)
        detail[src] = (f"{fmt_pct(ci.mean / value - 1)} from the paper's {value:g}; "
                       f"band [{lo:.2f}, {hi:.2f}], n={ci.n}")
    return Claim(cid, text, f"{value:g}", ours, verdict, detail)


def claim_threshold(res: Results, cid: str, text: str, values_of: Callable[[str], dict],
                    threshold: float, direction: int, paper: str) -> Claim:
    """Claim 'x < threshold' (direction -1) or 'x > threshold' (+1) for one seed group."""
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        ci = _ci_of(values_of(src))
        if ci.n == 0:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        ours[src] = fmt_ci(ci)
        verdict[src] = st.direction_verdict(ci.lo - threshold, ci.hi - threshold, direction)
        detail[src] = (f"mean {fmt(ci.mean - threshold)} "
                       f"{'above' if ci.mean >= threshold else 'below'} {threshold:g}, n={ci.n}")
    return Claim(cid, text, paper, ours, verdict, detail)


def _best_parts(res: Results, src: str, metric: str, direction: int, experiment: str,
                **attrs: Any) -> tuple[list[str], list[str]]:
    verdicts, details = [], []
    ours = res.by_seed(experiment, f"{src}_{metric}", method="feddpr", **attrs)
    for other in METHOD_ORDER[1:]:
        theirs = res.by_seed(experiment, f"{src}_{metric}", method=other, **attrs)
        if not theirs or not ours:
            continue
        test = st.paired_test(ours, theirs)
        verdicts.append(st.direction_verdict(test.ci.lo, test.ci.hi, direction))
        details.append(f"vs {method_label(other)}: {verdicts[-1]} ({_paired_text(test)})")
    return verdicts, details


def claim_feddpr_best(res: Results, cid: str, text: str, metric: str, direction: int,
                      experiment: str = "fig3", where: Sequence[dict] = ({},)) -> Claim:
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        verdicts, details = [], []
        for attrs in where:
            v, d = _best_parts(res, src, metric, direction, experiment, **attrs)
            prefix = ", ".join(f"{k}={fmt(val, 0) if isinstance(val, float) else val}"
                               for k, val in attrs.items())
            verdicts += v
            details += [f"{prefix}: {x}" if prefix else x for x in d]
        if not verdicts:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        ours[src] = f"{sum(v == st.HOLDS for v in verdicts)}/{len(verdicts)} comparisons hold"
        verdict[src] = st.combine_verdicts(verdicts)
        detail[src] = "; ".join(details)
    return Claim(cid, text, "best of all methods", ours, verdict, detail)


def claim_relative(res: Results, cid: str, text: str, metric: str, value: float) -> Claim:
    """Compare FedDPR with FedKL: per-seed relative change, CI against value +- PCT_TOL."""
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        a = res.by_seed("fig3", f"{src}_{metric}", method="feddpr")
        b = res.by_seed("fig3", f"{src}_{metric}", method="fedkl")
        rel = _relative(a, b)
        ci = _ci_of(rel)
        if ci.n == 0:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        ours[src] = (f"{fmt_pct(ci.mean)} [{fmt_pct(ci.lo)}, {fmt_pct(ci.hi)}]" if ci.n > 1
                     else f"{fmt_pct(ci.mean)} (n=1)")
        verdict[src] = st.band_verdict(ci.lo, ci.hi, value - PCT_TOL, value + PCT_TOL)
        test = st.paired_test(a, b)
        sign = "+1" if value > 0 else "-1"
        direction = st.direction_verdict(test.ci.lo, test.ci.hi, int(sign))
        detail[src] = (f"magnitude vs the paper's {fmt_pct(value)} +- {100 * PCT_TOL:.0f} points; "
                       f"direction alone: {direction} ({_paired_text(test)})")
    return Claim(cid, text, fmt_pct(value), ours, verdict, detail)


def curve_difference(res: Results, src: str, a: str, b: str
                     ) -> tuple[dict[int, float], dict[int, float], int, float]:
    """Return per seed the mean (a - b) of the per-round EE before and after R/3.

    R/3 is the paper's round 100 of 300. Also returns the crossover round of the seed-mean
    curves (smoothed over R/30).
    """
    runs_a = {int(p.attrs["seed"]): p.run for p in res.select("fig3", method=a)}
    runs_b = {int(p.attrs["seed"]): p.run for p in res.select("fig3", method=b)}
    early, late, curves = {}, {}, []
    split = 0
    for seed in sorted(set(runs_a) & set(runs_b)):
        ra, rb = runs_a[seed], runs_b[seed]
        total = ra.rounds_total
        split = max(1, int(round(total * PAPER["crossover_round"] / PAPER["rounds"])))
        xa, va = ra.train("ee") if src == "train" else ra.eval("ee")
        xb, vb = rb.train("ee") if src == "train" else rb.eval("ee")
        common = np.intersect1d(xa, xb)
        if common.size == 0:
            continue
        diff = va[np.searchsorted(xa, common)] - vb[np.searchsorted(xb, common)]
        if np.any(common < split):
            early[seed] = float(diff[common < split].mean())
        if np.any(common >= split):
            late[seed] = float(diff[common >= split].mean())
        curves.append((common, diff))
    crossover = math.nan
    if curves:
        rounds, mean, _, _ = plots.seed_band(curves)
        width = max(1, rounds.size // 30)
        smooth = plots._moving_average(mean, width)
        for i in range(smooth.size):   # first round after which the mean stays ahead
            if np.all(smooth[i:] > 0):
                crossover = float(rounds[i])
                break
    return early, late, split, crossover


def claim_crossover(res: Results) -> Claim:
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        early, late, split, crossover = curve_difference(res, src, "feddpr", "fedprox")
        if not early and not late:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        ce, cl = _ci_of(early), _ci_of(late)
        parts = [st.direction_verdict(ce.lo, ce.hi, -1), st.direction_verdict(cl.lo, cl.hi, +1)]
        verdict[src] = st.combine_verdicts(parts)
        ours[src] = (f"EE diff before round {split}: {fmt_ci(ce)}, after: {fmt_ci(cl)}; "
                     f"mean curve ahead from round {fmt(crossover, 0)}")
        detail[src] = (f"lags early: {parts[0]}; ahead late: {parts[1]} "
                       f"(per-seed mean FedDPR - FedProx EE per round, paired by seed)")
    return Claim("C12", "FedDPR lags FedProx at first, passes it after about round 100 "
                 "(of 300)", "crossover ≈ round 100", ours, verdict, detail)


def _sweep_claim(res: Results, cid: str, text: str, paper: str, experiment: str, axis: str,
                 xs: Sequence[float], part: Callable[[str, float], tuple[str, str]]) -> Claim:
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        verdicts, details = [], []
        for x in xs:
            v, d = part(src, x)
            if v is None:
                continue
            verdicts.append(v)
            details.append(f"{axis}={fmt(x, 0)}: {v} ({d})")
        if not verdicts:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        ours[src] = f"{sum(v == st.HOLDS for v in verdicts)}/{len(verdicts)} points hold"
        verdict[src] = st.combine_verdicts(verdicts)
        detail[src] = "; ".join(details)
    return Claim(cid, text, paper, ours, verdict, detail)


def sweep_values(res: Results, experiment: str) -> list[float]:
    key = "k_max" if experiment == "kmax" else "map_size_m"
    return sorted({float(p.attrs[key]) for p in res.select(experiment)})


def build_claims(res: Results) -> list[Claim]:
    claims = [
        claim_about(res, "C1", "FedDPR reaches ≈ 11.7 Kbits/J", "feddpr", "ee", 11.7),
        claim_about(res, "C2", "FedProx reaches ≈ 11.7 Kbits/J", "fedprox", "ee", 11.7),
        claim_about(res, "C3", "FMARL converges to ≈ 10.0 Kbits/J", "fmarl", "ee", 10.0),
        claim_threshold(res, "C4", "FedKL stays below 7.5 Kbits/J",
                        lambda s: res.by_seed("fig3", f"{s}_ee", method="fedkl"), 7.5, -1,
                        "< 7.5"),
        claim_about(res, "C5", "FedKL nears 60 s waiting time (AoI)", "fedkl", "aoi", 60.0),
        claim_about(res, "C6", "FedDPR converges to ≈ 30 s AoI", "feddpr", "aoi", 30.0),
        claim_about(res, "C7", "FedProx converges to ≈ 30 s AoI", "fedprox", "aoi", 30.0),
        claim_feddpr_best(res, "C8", "FedDPR achieves the best EE", "ee", +1),
        claim_feddpr_best(res, "C9", "FedDPR achieves the best (lowest) AoI", "aoi", -1),
        claim_relative(res, "C10", "FedDPR: +61% EE over FedKL", "ee",
                       PAPER["ee_gain_vs_fedkl"]),
        claim_relative(res, "C11", "FedDPR: −52% AoI vs FedKL", "aoi",
                       PAPER["aoi_change_vs_fedkl"]),
        claim_crossover(res),
    ]
    ks = sweep_values(res, "kmax")

    def comparable(src: str, k: float):
        a = res.by_seed("kmax", f"{src}_ee", method="feddpr", k_max=k)
        b = res.by_seed("kmax", f"{src}_ee", method="fedprox", k_max=k)
        if not a or not b:
            return None, ""
        test = st.paired_test(a, b)
        margin = COMPARABLE_TOL * abs(test.mean_b)
        return st.direction_verdict(test.ci.lo, test.ci.hi, +1, margin), _paired_text(test)

    def threshold(method: str, metric: str, limit: float, direction: int, experiment: str,
                  key: str):
        def part(src: str, x: float):
            ci = _ci_of(res.by_seed(experiment, f"{src}_{metric}", method=method, **{key: x}))
            if ci.n == 0:
                return None, ""
            return st.direction_verdict(ci.lo - limit, ci.hi - limit, direction), fmt_ci(ci)
        return part

    def double(src: str, k: float):
        kl = res.by_seed("kmax", f"{src}_aoi", method="fedkl", k_max=k)
        dpr = res.by_seed("kmax", f"{src}_aoi", method="feddpr", k_max=k)
        ratio = _ratio(kl, dpr)
        ci = _ci_of(ratio)
        if ci.n == 0:
            return None, ""
        return st.direction_verdict(ci.lo - 2.0, ci.hi - 2.0, +1), f"AoI ratio {fmt_ci(ci)}"

    claims += [
        _sweep_claim(res, "C13", "K_max sweep: FedDPR EE comparable to or higher than FedProx "
                     "at every task load", "≥ FedProx", "kmax", "K_max", ks, comparable),
        _sweep_claim(res, "C14", "K_max sweep: FedKL AoI exceeds 64 s", "> 64 s", "kmax",
                     "K_max", ks, threshold("fedkl", "aoi", 64.0, +1, "kmax", "k_max")),
        _sweep_claim(res, "C15", "K_max sweep: FedDPR AoI below 29 s", "< 29 s", "kmax",
                     "K_max", ks, threshold("feddpr", "aoi", 29.0, -1, "kmax", "k_max")),
        _sweep_claim(res, "C16", "K_max sweep: FedKL AoI more than double FedDPR's", "ratio > 2",
                     "kmax", "K_max", ks, double),
    ]
    ls = sweep_values(res, "mapsize")
    up_to = [x for x in ls if x <= PAPER["mapsize_best_up_to"]]
    claims.append(claim_feddpr_best(
        res, "C17", "Map-size sweep: FedDPR has the highest EE up to L = 320 m", "ee", +1,
        "mapsize", [{"map_size_m": x} for x in up_to]))
    claims.append(_sweep_claim(res, "C18", "Map-size sweep: FedDPR AoI below 30 s at all sizes",
                               "< 30 s", "mapsize", "L", ls,
                               threshold("feddpr", "aoi", 30.0, -1, "mapsize", "map_size_m")))

    # Section 5: "the coupling strength ... should not remain static" -> annealing beats constant.
    ours, verdict, detail = {}, {}, {}
    for src in SOURCES:
        a = res.by_seed("ablation", f"{src}_ee", method="feddpr", variant="paper")
        b = res.by_seed("ablation", f"{src}_ee", method="feddpr", variant="no_anneal")
        if not a or not b:
            ours[src], verdict[src], detail[src] = _no_data(src)
            continue
        test = st.paired_test(a, b)
        ours[src] = f"EE diff {fmt(test.mean_diff)} ({fmt_pct(test.rel_diff)})"
        verdict[src] = st.direction_verdict(test.ci.lo, test.ci.hi, +1)
        detail[src] = _paired_text(test)
    claims.append(Claim("C19", "Annealed μ_global beats a constant one (conclusion)",
                        "annealing better", ours, verdict, detail))
    return claims


# ------------------------------------------------------------------------------- tables
KEYS = [f"{s}_{m}" for s in SOURCES for m in METRICS]


def group_row(points_by_seed: dict[str, dict[int, float]]) -> list[Any]:
    row = []
    for key in KEYS:
        ci = _ci_of(points_by_seed.get(key, {}))
        row += [ci.n, ci.mean, ci.lo, ci.hi]
    return row


CSV_STATS = [f"{k}_{x}" for k in KEYS for x in ("n", "mean", "ci_lo", "ci_hi")]


def _group_values(points: list[Point]) -> dict[str, dict[int, float]]:
    return {k: {int(p.attrs["seed"]): p.values.get(k, math.nan) for p in points} for k in KEYS}


def _md_cells(points: list[Point], keys: Sequence[str] = KEYS) -> list[str]:
    values = _group_values(points)
    return [fmt_ci(_ci_of(values[k])) for k in keys]


MD_HEADER = ["train EE", "train AoI", "train reward", "eval EE", "eval AoI", "eval reward"]


def env_of(points: list[Point]) -> dict[str, Any]:
    if not points:
        return {}
    return {k: points[0].attrs[k] for k in ("k_max", "map_size_m", "alpha")}


def floor_points(res: Results, env: dict[str, Any], preset: str | None = None
                 ) -> dict[str, list[Point]]:
    """Return the floors at an environment point, evaluated as the paper's or a preset's runs.

    As the paper's runs are with ``preset`` None, or as a preset's runs are (on the preset's
    held-out layouts).
    """
    out: dict[str, list[Point]] = {}
    for p in res.select("floors", kind="floor", preset=preset, **env):
        out.setdefault(p.attrs["policy"], []).append(p)
    return out


def methods_present(points: list[Point]) -> list[str]:
    found = {p.attrs["method"] for p in points}
    return [m for m in METHOD_ORDER if m in found] + sorted(found - set(METHOD_ORDER))


def table_methods(res: Results, experiment: str, axis: str | None, tables: Path,
                  name: str) -> str:
    """Methods (x axis values) with CIs, floors appended; CSV + Markdown."""
    points = res.select(experiment)
    xs = [None] if axis is None else sorted({float(p.attrs[axis]) for p in points})
    csv_rows, md_rows = [], []
    for x in xs:
        at = points if x is None else [p for p in points if _same(p.attrs[axis], x)]
        for method in methods_present(at):
            group = [p for p in at if p.attrs["method"] == method]
            label = method_label(method)
            csv_rows.append(([] if x is None else [x]) + [method]
                            + group_row(_group_values(group)))
            md_rows.append(([] if x is None else [fmt(x, 0)]) + [label] + _md_cells(group))
        env = env_of(at)
        for policy, group in sorted(floor_points(res, env).items()):
            csv_rows.append(([] if x is None else [x]) + [f"floor:{policy}"]
                            + group_row(_group_values(group)))
            md_rows.append(([] if x is None else [fmt(x, 0)]) + [f"floor: {policy}"]
                           + _md_cells(group))
    head = ([] if axis is None else [axis]) + ["method"]
    write_csv(tables / f"{name}.csv", head + CSV_STATS, csv_rows)
    return md_table(([] if axis is None else [axis]) + ["method"] + MD_HEADER, md_rows)


def table_paired(res: Results, tables: Path
                 ) -> tuple[str, list[tuple[str, str, st.PairedResult]]]:
    """Build the Fig. 3 table FedDPR − each other method, and its tests (other, key, result)."""
    tests = []
    for other in methods_present(res.select("fig3")):
        if other == "feddpr":
            continue
        for key in KEYS:
            a = res.by_seed("fig3", key, method="feddpr")
            b = res.by_seed("fig3", key, method=other)
            tests.append((other, key, st.paired_test(a, b)))
    # the table is one family of tests: Holm's adjustment over all of its rows
    adjusted = st.holm([test.p_t for _, _, test in tests])
    csv_rows, md_rows = [], []
    for (other, key, test), p_holm in zip(tests, adjusted):
        p_tost = st.tost_p(test, EQUIVALENCE_MARGIN * abs(test.mean_b))
        csv_rows.append([other, key, test.n, test.mean_a, test.mean_b, test.mean_diff,
                         test.ci.lo, test.ci.hi, test.rel_diff, test.t, test.p_t, p_holm,
                         test.p_perm, st.smallest_sign_flip_p(test.n), p_tost])
        md_rows.append([method_label(other), key.replace("_", " "), test.n,
                        fmt(test.mean_diff), f"[{fmt(test.ci.lo)}, {fmt(test.ci.hi)}]",
                        fmt_pct(test.rel_diff), fmt(test.p_t, 3), fmt(p_holm, 3),
                        fmt(test.p_perm, 3), fmt(st.smallest_sign_flip_p(test.n), 4),
                        fmt(p_tost, 4)])
    write_csv(tables / "paired_tests.csv",
              ["other_method", "metric", "n_pairs", "mean_feddpr", "mean_other", "mean_diff",
               "ci_lo", "ci_hi", "rel_diff", "t", "p_t", "p_t_holm", "p_sign_flip",
               "smallest_sign_flip_p", "p_tost"], csv_rows)
    return md_table(["FedDPR − …", "metric", "n", "mean diff", "95% CI", "relative",
                     "p (t)", "p (t, Holm over this table)", "p (sign-flip)",
                     "smallest sign-flip p at this n",
                     f"p (TOST, ±{100 * EQUIVALENCE_MARGIN:.0f}%)"], md_rows), tests


def table_ablation(res: Results, tables: Path) -> str:
    variants = ["paper", "no_local", "no_anneal", "variance_adaptive"]
    labels = {"paper": "FedDPR (paper: μ_local=1e-3, linear annealing)",
              "no_local": "without local term (μ_local = 0)",
              "no_anneal": "without annealing (constant μ_global)",
              "variance_adaptive": "variance-adaptive μ_global"}
    csv_rows, md_rows = [], []
    for variant in variants:
        group = res.select("ablation", variant=variant)
        if not group:
            continue
        diffs = []
        for key in ("train_ee", "train_aoi", "eval_ee", "eval_aoi"):
            test = st.paired_test(res.by_seed("ablation", key, variant=variant),
                                  res.by_seed("ablation", key, variant="paper"))
            diffs.append(test)
        csv_rows.append([variant] + group_row(_group_values(group))
                        + [x for t in diffs for x in (t.mean_diff, t.ci.lo, t.ci.hi, t.p_t)])
        cells = _md_cells(group, ["train_ee", "train_aoi", "eval_ee", "eval_aoi"])
        diff_cells = ["—" if variant == "paper" else
                      f"{fmt(t.mean_diff)} [{fmt(t.ci.lo)}, {fmt(t.ci.hi)}] p={fmt(t.p_t, 3)}"
                      for t in diffs]
        md_rows.append([labels[variant]] + cells + diff_cells)
    write_csv(tables / "ablations.csv", ["variant"] + CSV_STATS +
              [f"diff_vs_paper_{k}_{x}" for k in ("train_ee", "train_aoi", "eval_ee", "eval_aoi")
               for x in ("mean", "ci_lo", "ci_hi", "p_t")], csv_rows)
    return md_table(["variant", "train EE", "train AoI", "eval EE", "eval AoI",
                     "Δ train EE vs paper variant", "Δ train AoI", "Δ eval EE", "Δ eval AoI"],
                    md_rows)


def table_heterogeneity(res: Results, tables: Path) -> str:
    points = res.select("heterogeneity")
    alphas = sorted({float(p.attrs["alpha"]) for p in points})
    csv_rows, md_rows = [], []
    for alpha in alphas:
        at = [p for p in points if _same(p.attrs["alpha"], alpha)]
        for method in methods_present(at):
            group = [p for p in at if p.attrs["method"] == method]
            csv_rows.append([alpha, method] + group_row(_group_values(group)) + [""] * 4)
            md_rows.append([fmt(alpha), method_label(method)]
                           + _md_cells(group, ["train_ee", "train_aoi", "eval_ee", "eval_aoi"])
                           + [""])
        tests = []
        for key in ("train_ee", "eval_ee"):
            tests.append(st.paired_test(
                res.by_seed("heterogeneity", key, method="feddpr", alpha=alpha),
                res.by_seed("heterogeneity", key, method="fedprox", alpha=alpha)))
        csv_rows.append([alpha, "feddpr-fedprox"] + [""] * len(CSV_STATS)
                        + [tests[0].mean_diff, tests[0].ci.lo, tests[0].ci.hi, tests[0].p_t])
        md_rows.append([fmt(alpha), "FedDPR − FedProx", "", "", "", "",
                        f"train EE {_paired_text(tests[0])}; eval EE {_paired_text(tests[1])}"])
    write_csv(tables / "heterogeneity.csv", ["alpha", "method"] + CSV_STATS +
              ["diff_train_ee_mean", "diff_train_ee_ci_lo", "diff_train_ee_ci_hi",
               "diff_train_ee_p_t"], csv_rows)
    return md_table(["α", "method", "train EE", "train AoI", "eval EE", "eval AoI",
                     "paired test (EE)"], md_rows)


def table_communication(res: Results, tables: Path) -> tuple[str, list[str]]:
    """Recompute the paper's 2.93 GB, and ours from our parameter count and measured bytes."""
    p_paper, j_paper, r_paper = PAPER["param_count"], PAPER["num_uavs"], PAPER["rounds"]
    copy_paper = 4 * p_paper
    rows = [["paper: one direction (uplink only)", p_paper, j_paper, r_paper, copy_paper,
             j_paper * r_paper * copy_paper],
            ["paper: both directions (down + up)", p_paper, j_paper, r_paper, copy_paper,
             2 * j_paper * r_paper * copy_paper]]
    notes = []
    fig3 = res.select("fig3")
    if fig3:
        s = fig3[0].summary
        p_ours = int(s.get("param_count", 0))
        j_ours = int(s.get("num_uavs", 0) or 0)
        r_ours = int(s.get("rounds_total", 0))
        copy_ours = int(s.get("bytes_per_model_copy", 4 * p_ours))
        measured = [int(p.summary.get("bytes_total", 0)) for p in fig3]
        up = [int(p.summary.get("bytes_up", 0)) for p in fig3]
        rows.append(["ours: formula 2·J·R·4P for these runs", p_ours, j_ours, r_ours, copy_ours,
                     2 * j_ours * r_ours * copy_ours])
        rows.append(["ours: measured bytes_total (fig3 runs, mean)", p_ours, j_ours, r_ours,
                     copy_ours, float(np.mean(measured))])
        rows.append(["ours: measured bytes_up only (mean)", p_ours, j_ours, r_ours, copy_ours,
                     float(np.mean(up))])
        rows.append(["ours: these runs' P at the paper's J=10, R=300, both directions", p_ours,
                     j_paper, r_paper, copy_ours, 2 * j_paper * r_paper * copy_ours])
        formula = 2 * j_ours * r_ours * copy_ours
        notes.append("Measured bytes "
                     f"{'equal' if all(m == formula for m in measured) else 'DIFFER FROM'} "
                     f"the formula 2·J·R·4P = {formula:,} B in all {len(measured)} fig3 runs.")
        if p_ours != p_paper:
            notes.append(f"Our model has {p_ours:,} trainable parameters, the paper states "
                         f"{p_paper:,} for the same [100, 50, 25] + [64, 64] networks: the count "
                         "depends on the observation size (and with it on settings such as "
                         "N_UE), which the paper does not give, so their observation (or their "
                         "way of counting) differs from ours.")
    notes.append(f"The paper's 2.93 GB equals 2·10·300·{copy_paper:,} B = "
                 f"{2 * j_paper * r_paper * copy_paper / 1e9:.3f} GB, i.e. it counts one copy "
                 "down **and** one copy up per UAV and round; uplink alone would be "
                 f"{j_paper * r_paper * copy_paper / 1e9:.3f} GB. Its text ('one model copy per "
                 "UAV') reads like one direction only; the number counts both.")
    write_csv(tables / "communication.csv",
              ["what", "params", "uavs", "rounds", "bytes_per_copy", "bytes"], rows)
    md = md_table(["", "parameters P", "J", "R", "bytes per copy (4P)", "total"],
                  [[r[0], f"{r[1]:,}", r[2], r[3], f"{r[4]:,}", f"{r[5] / 1e9:.4f} GB"]
                   for r in rows])
    return md, notes


LEARNER_METRICS = (("ee", "EE (Kbits/J)", 1), ("reward", "reward", 1), ("aoi", "AoI (s)", -1),
                   ("aoi_all", "all-UE AoI (s)", -1))


def _final_values(points: list[Point], metric: str) -> dict[int, float]:
    """Return seed -> the final global model's held-out value of a run, or a floor's.

    The run's is summary.json ``final_eval``, the floor's floor.json ``eval_*``: the same
    episodes for both.
    """
    out = {}
    for p in points:
        if p.kind == "floor":
            out[int(p.attrs["seed"])] = float(p.summary.get(f"eval_{metric}", math.nan))
        else:
            out[int(p.attrs["seed"])] = float((p.summary.get("final_eval") or {}).get(
                metric, math.nan))
    return out


class LearnerTest(NamedTuple):
    """One paired test of the learner section: FedDPR − ``other`` on one metric."""

    other: str                  # "FedAvg", or a floor's policy name
    is_floor: bool
    metric: str                 # the metric's display name
    higher_is_better: bool
    test: st.PairedResult
    p_holm: float               # Holm-adjusted over the whole family


def learner_tests(res: Results) -> list[LearnerTest]:
    """Test FedDPR (learner preset) as one family, with Holm's adjustment over all of it.

    FedDPR against the best floor on EE and on reward (issue 17's bar), and against every
    other method under the preset on every metric.
    """
    points = res.select("learner")
    floors = floor_points(res, env_of(points), preset="learner") if points else {}
    feddpr = [p for p in points if p.attrs["method"] == "feddpr"]
    if not feddpr:
        return []
    found = []
    for metric, name, direction in LEARNER_METRICS[:2]:     # EE and reward: a floor that
        if not floors:                                      # serves no one has AoI 0
            continue
        best = max(floors, key=lambda pol: direction * _ci_of(
            _final_values(floors[pol], metric)).mean)
        found.append((best, True, name, direction > 0, st.paired_test(
            _final_values(feddpr, metric), _final_values(floors[best], metric))))
    for other in methods_present(points):
        if other == "feddpr":
            continue
        b = [p for p in points if p.attrs["method"] == other]
        for metric, name, direction in LEARNER_METRICS:
            found.append((method_label(other), False, name, direction > 0, st.paired_test(
                _final_values(feddpr, metric), _final_values(b, metric))))
    adjusted = st.holm([t.p_t for *_, t in found])
    return [LearnerTest(*row, p_holm) for row, p_holm in zip(found, adjusted)]


def _direction_word(test: st.PairedResult, higher_is_better: bool, p_adjusted: float) -> str:
    """Word a paired difference (a − b) of a metric where higher (or lower) is better.

    'better than' / 'worse than' where the (family-adjusted) p is below 0.05, else 'not
    distinguishable from'.
    """
    if not (math.isfinite(p_adjusted) and p_adjusted < 0.05) or test.mean_diff == 0:
        return "not distinguishable from"
    return "better than" if (test.mean_diff > 0) == higher_is_better else "worse than"


def _equivalence_sentence(subject: str,
                          labelled: Sequence[tuple[str, st.PairedResult, float]]) -> str:
    """Return "- <subject> is equivalent to ...; it differs from ..." for (label, test, p_holm)."""
    equivalent = [label for label, test, _ in labelled
                  if st.tost_p(test, EQUIVALENCE_MARGIN * abs(test.mean_b)) < 0.05]
    differ = [label for label, _, p_holm in labelled if p_holm < 0.05]
    return (f"- {subject} is equivalent within ±{100 * EQUIVALENCE_MARGIN:.0f}% (TOST) to "
            f"{', '.join(equivalent) or 'none'}; it differs (Holm p < 0.05) from "
            f"{', '.join(differ) or 'none'}.")


def section_conclusions(res: Results, counts: dict[str, int], num_claims: int,
                        paired: list[tuple[str, str, st.PairedResult]],
                        learner: list[LearnerTest],
                        critic: Sequence["CriticTest"] = ()) -> list[str]:
    """Write what the numbers of this report add up to, each sentence computed from them.

    From the claims' verdict ``counts``, the Fig. 3 ``paired`` tests, the ``learner``
    family and the target ``critic``'s tests.
    """
    lines = ["## Conclusions", ""]
    lines.append(f"- **The paper's claims** (training rollouts): {counts.get(st.HOLDS, 0)} hold, "
                 f"{counts.get(st.FAILS, 0)} do not hold, {counts.get(st.INCONCLUSIVE, 0)} are "
                 f"inconclusive, of {num_claims}.")
    fig3 = res.select("fig3")
    if fig3:
        floors = floor_points(res, env_of(fig3))
        for metric, name in (("ee", "EE"), ("reward", "reward")):
            best_method = max(methods_present(fig3), key=lambda m: _ci_of(
                res.by_seed("fig3", f"eval_{metric}", method=m)).mean)
            method_ci = _ci_of(res.by_seed("fig3", f"eval_{metric}", method=best_method))
            if floors:
                best_floor = max(floors, key=lambda pol: np.mean(
                    [p.values[f"eval_{metric}"] for p in floors[pol]]))
                floor_value = float(np.mean([p.values[f"eval_{metric}"]
                                             for p in floors[best_floor]]))
                verdict = ("beats" if method_ci.lo > floor_value else
                           "stays below" if method_ci.hi < floor_value else "ties")
                lines.append(
                    f"- **At the paper's configuration** the best method on held-out {name} "
                    f"({method_label(best_method)}, {fmt_ci(method_ci)}) {verdict} the best "
                    f"scripted floor ({best_floor}, {fmt(floor_value)}).")
        equivalent, different, open_ = [], [], []
        for other, key, test in paired:
            if key not in ("train_ee", "train_reward"):
                continue
            label = f"{method_label(other)} ({'EE' if key == 'train_ee' else 'reward'})"
            if st.tost_p(test, EQUIVALENCE_MARGIN * abs(test.mean_b)) < 0.05:
                equivalent.append(label)
            elif test.ci.lo > 0 or test.ci.hi < 0:
                different.append(f"{label} {fmt_pct(test.rel_diff)}")
            else:
                open_.append(label)
        lines.append(
            f"- **FedDPR against the other methods** (paper configuration, training rollouts, "
            f"paired by seed): equivalent within ±{100 * EQUIVALENCE_MARGIN:.0f}% (TOST p < "
            f"0.05) to {', '.join(equivalent) or 'none'}; different (95% CI excludes 0) from "
            f"{', '.join(different) or 'none'}; neither shown for {', '.join(open_) or 'none'}.")
    methods = [t for t in learner if not t.is_floor]
    if methods:
        lines.append(_equivalence_sentence("**Under the learner preset**, FedDPR", [
            (f"{t.other} ({t.metric})", t.test, t.p_holm) for t in methods]))
    for t in learner:
        if t.is_floor:
            lines.append(
                f"- **Under the learner preset**, FedDPR's final model is "
                f"{_direction_word(t.test, t.higher_is_better, t.p_holm)} the best floor on "
                f"{t.metric} ({t.other}): {fmt(t.test.mean_diff)} [{fmt(t.test.ci.lo)}, "
                f"{fmt(t.test.ci.hi)}] ({fmt_pct(t.test.rel_diff)}), Holm-adjusted p "
                f"{fmt(t.p_holm, 4)}, n = {t.test.n}.")
    for t in critic:
        if t.a == "FedDPR" and t.b == "kmax_dash":
            lines.append(
                f"- **FedDPR's federated target critic** is "
                f"{_direction_word(t.test, True, t.p_holm)} kmax_dash on {t.metric} "
                f"(held-out episodes, {t.layout}): {fmt(t.test.mean_diff)} "
                f"[{fmt(t.test.ci.lo)}, {fmt(t.test.ci.hi)}] ({fmt_pct(t.test.rel_diff)}), "
                f"Holm-adjusted p {fmt(t.p_holm, 4)}, n = {t.test.n}.")
    for t in critic:
        if t.a == DEPLOYED_CRITIC:
            lines.append(
                f"- **FedDPR's critic as the agents train it over the node graph** "
                f"(`fl.learner: target_critic`) is {_direction_word(t.test, True, t.p_holm)} "
                f"the kmax_dash floor on {t.metric} (final global model, held-out "
                f"episodes, {t.layout}): {fmt(t.test.mean_diff)} [{fmt(t.test.ci.lo)}, "
                f"{fmt(t.test.ci.hi)}] ({fmt_pct(t.test.rel_diff)}), Holm-adjusted p "
                f"{fmt(t.p_holm, 4)}, n = {t.test.n}.")
    versus = [t for t in critic if t.a == "FedDPR" and t.b != "kmax_dash"]
    if versus:
        lines.append(_equivalence_sentence(
            "**FedDPR's target critic**, against the other methods' critics,",
            [(f"{t.b} ({t.metric}, {t.layout})", t.test, t.p_holm) for t in versus]))
    lines += planner_sentences(res)
    lines.append("")
    return lines


def section_learner(res: Results, tables: Path, figures: Path,
                    learner: list[LearnerTest]) -> list[str]:
    """Compare the learner preset's methods with every floor on the same held-out layouts.

    With the ``learner`` family of paired tests.
    """
    points = res.select("learner")
    if not points:
        return []
    env = env_of(points)
    floors = floor_points(res, env, preset="learner")
    groups = {method_label(m): [p for p in points if p.attrs["method"] == m]
              for m in methods_present(points)}
    groups.update({f"floor: {policy}": group for policy, group in sorted(floors.items())})
    eval_seeds = next(iter(floors.values()))[0].summary.get("eval_seeds", []) if floors else []
    csv_rows, md_rows = [], []
    for label, group in groups.items():
        cells, row = [label], [label]
        for metric, _, _ in LEARNER_METRICS:
            ci = _ci_of(_final_values(group, metric))
            cells.append(fmt_ci(ci, 1 if metric == "reward" else 2))
            row += [ci.n, ci.mean, ci.lo, ci.hi]
        md_rows.append(cells)
        csv_rows.append(row)
    write_csv(tables / "learner.csv", ["group"] + [f"{m}_{x}" for m, _, _ in LEARNER_METRICS
                                                   for x in ("n", "mean", "ci_lo", "ci_hi")],
              csv_rows)
    test_rows, test_csv = [], []
    for row in learner:
        t, p_holm = row.test, row.p_holm
        pair = f"FedDPR − {'floor: ' if row.is_floor else ''}{row.other}"
        margin = EQUIVALENCE_MARGIN * abs(t.mean_b)
        p_tost = st.tost_p(t, margin)
        test_rows.append([pair, row.metric, t.n, fmt(t.mean_diff),
                          f"[{fmt(t.ci.lo)}, {fmt(t.ci.hi)}]", fmt_pct(t.rel_diff),
                          fmt(t.p_t, 4), fmt(p_holm, 4), fmt(t.p_perm, 4),
                          fmt(st.smallest_sign_flip_p(t.n), 4), fmt(p_tost, 4)])
        test_csv.append([pair, row.metric, t.n, t.mean_a, t.mean_b, t.mean_diff, t.ci.lo,
                         t.ci.hi, t.p_t, p_holm, t.p_perm, st.smallest_sign_flip_p(t.n), margin,
                         p_tost])
    write_csv(tables / "learner_paired.csv",
              ["pair", "metric", "n_pairs", "mean_a", "mean_b", "mean_diff", "ci_lo", "ci_hi",
               "p_t", "p_t_holm", "p_sign_flip", "smallest_sign_flip_p", "tost_margin",
               "p_tost"], test_csv)
    runs = {label: [p.run for p in group] for label, group in groups.items()
            if not label.startswith("floor")}
    floor_means = {policy: {m: float(np.mean([p.values[f"eval_{m}"] for p in group]))
                            for m in METRICS} for policy, group in floors.items()}
    figure = plots.plot_learning_curves(runs, figures / "learner_eval_curves.png",
                                        "Learner preset: held-out evaluations (floors: the same "
                                        "layouts)", source="eval", floors=floor_means)
    cfg = points[0].run.path / "config.yaml"
    return [
        "## The learner preset (ours) against the floors",
        "",
        "`feddpr_core/presets/learner.yaml` is the best learner measured (docs/learning.md has "
        "the ablation of each option): Adam, PPO-Clip, two episodes per local iteration, the "
        "policy's output read as a velocity command, and the obstacle shield, which replaces a "
        "move into an observed no-fly disc by the nearest clear one from the UAV's own "
        "observation. It is not the paper's configuration; the sections above are. Every cell "
        f"is the **final** global model (or the floor) on the same {len(eval_seeds) or 'held-out'}"
        " held-out layouts `fl.eval_seed + k`, mean [95% CI] over seeds.",
        "",
        f"![Learner preset, held-out evaluations](figures/{figure.name})",
        "",
        md_table(["", *[name for _, name, _ in LEARNER_METRICS]], md_rows),
        "",
        "Paired by seed (a floor's seed only seeds `random`). Holm's adjustment runs over this "
        "table's tests. `p (TOST)` tests equivalence within ± "
        f"{100 * EQUIVALENCE_MARGIN:.0f}% of the second mean: below 0.05, \"no difference\" "
        "may be said at that margin. With n seeds no sign-flip p can be below 2/2^n.",
        "",
        md_table(["pair", "metric", "n", "mean diff", "95% CI", "relative", "p (t)",
                  "p (t, Holm)", "p (sign-flip)", "smallest sign-flip p", "p (TOST)"],
                 test_rows),
        "",
        f"(Configuration: `{cfg.relative_to(res.out) if cfg.exists() else cfg}`.)",
        "",
    ]


TARGET_CRITIC_LAYOUTS = (("fixed", "training layouts"), ("per_episode", "unseen layouts"))


class CriticTest(NamedTuple):
    """One paired test of the target critic's study: ``a`` − ``b`` on one metric."""

    a: str                      # a method's critic
    b: str                      # "kmax_dash", or another method's critic
    layout: str                 # the episodes' display name
    metric: str
    test: st.PairedResult
    p_holm: float               # Holm-adjusted over the study's tests


# FedDPR's critic as the agents train it (fl.learner: target_critic; reproduce's train jobs
# of experiment "critic"), beside the study's critics
DEPLOYED_CRITIC = "FedDPR (agents' learner)"


def deployed_critic(res: Results) -> tuple[list[Point], list[Point]]:
    """Return the deployable critic's runs and the kmax_dash floor of their held-out episodes.

    The runs fly the learner preset's held-out episodes (the critic preset changes no env or
    evaluation key), so the learner preset's floor is theirs.
    """
    runs = res.select("critic")
    if not runs:
        return [], []
    return runs, floor_points(res, env_of(runs), preset="learner").get("kmax_dash", [])


def target_critic_tests(res: Results) -> list[CriticTest]:
    """Test the federated target critics as one family, with Holm's adjustment over all of it.

    Each method's critic against kmax_dash (deterministic: the seeds' differences from its
    one value), and FedDPR's against each other method's, paired by seed, from the "critic"
    jobs; and the deployable critic's final models against the kmax_dash floor. [] where
    there are none.
    """
    points = res.select("critic", kind="critic")
    floor = next((p.values for p in points if p.attrs["method"] == "kmax_dash"), None)
    by_method: dict[str, dict[int, dict]] = {}
    for p in points:
        if p.attrs["method"] not in CRITIC_REFERENCES and floor is not None:
            by_method.setdefault(p.attrs["method"], {})[int(p.attrs["seed"])] = p.values
    pairs = [(method, None) for method in by_method]
    pairs += [("feddpr", other) for other in by_method if "feddpr" in by_method
              and other != "feddpr"]
    found = []
    runs, kmax_dash = deployed_critic(res)
    for metric, name, _ in LEARNER_METRICS[:2] if kmax_dash else ():
        found.append((DEPLOYED_CRITIC, "kmax_dash", "training layouts", name,
                      st.paired_test(_final_values(runs, metric),
                                     _final_values(kmax_dash, metric))))
        # on unseen layouts: the same models and floor in the generalisation study
        unseen = [generalisation_values(res.out, row, "per_episode", metric)
                  for row in (critic_row("feddpr"), "floor: kmax_dash")]
        if all(unseen):
            found.append((DEPLOYED_CRITIC, "kmax_dash", "unseen layouts", name,
                          st.paired_test(*unseen)))
    for a, b in pairs:
        for layout, label in TARGET_CRITIC_LAYOUTS:
            for metric, name, _ in LEARNER_METRICS[:2]:
                key = f"{metric}_{layout}"
                values = {seed: float(r[key]) for seed, r in by_method[a].items()}
                others = ({seed: float(floor[key]) for seed in values} if b is None else
                          {seed: float(r[key]) for seed, r in by_method[b].items()})
                found.append((method_label(a), "kmax_dash" if b is None else method_label(b),
                              label, name, st.paired_test(values, others)))
    if not found:
        return []
    adjusted = st.holm([t.p_t for *_, t in found])
    return [CriticTest(*row, p_holm) for row, p_holm in zip(found, adjusted)]


def critic_groups(res: Results) -> dict[str, list[dict]]:
    """Return the critic jobs' values by method (a reference's list holds its one job)."""
    groups: dict[str, list[dict]] = {}
    for p in res.select("critic", kind="critic"):
        groups.setdefault(p.attrs["method"], []).append(p.values)
    return groups


def critic_reference_table(res: Results) -> list[str]:
    """Return the means of the critics beside the two references, kmax_dash and the planner."""
    groups = critic_groups(res)
    if "planner" not in groups:
        return []
    order = [*CRITIC_REFERENCES, *[m for m in groups if m not in CRITIC_REFERENCES]]
    rows = [[name if name in CRITIC_REFERENCES else f"{method_label(name)} critic",
             len(groups[name]), *[fmt(np.mean([float(v[f"{metric}_{layout}"])
                                               for v in groups[name]]))
                                  for layout, _ in TARGET_CRITIC_LAYOUTS
                                  for metric, _, _ in LEARNER_METRICS[:2]]]
            for name in order if name in groups]
    return [
        "The planner (`runs/critic-planner-*`) is a reference, not a floor: each UAV flies "
        "every candidate in the simulator first and applies the critic's rule to the flown "
        "outcomes instead of predicted ones. The UAVs' areas do not interact, so this is "
        "what a UAV carrying the simulator as its model could do. It is each UAV's best "
        "reward among the candidates at least as efficient as kmax_dash's own, the ceiling "
        "of the critic's rule; a critic whose EE predictions err can pass it on reward only "
        "by giving up EE. Means over seeds:",
        "",
        md_table(["", "n", *[f"{name}, {label}" for _, label in TARGET_CRITIC_LAYOUTS
                             for _, name, _ in LEARNER_METRICS[:2]]], rows),
        "",
    ]


def planner_sentences(res: Results) -> list[str]:
    """Say where the planner reference lies, and what share of the room FedDPR's critic takes.

    The room is kmax_dash's value to the planner's on each metric and episode set; the share
    is (critic − kmax_dash) / (planner − kmax_dash) with the critic's mean over seeds. [] where
    the plan has no planner job.
    """
    groups = critic_groups(res)
    if "planner" not in groups or "kmax_dash" not in groups:
        return []
    ref = {name: groups[name][0] for name in CRITIC_REFERENCES}
    critic = groups.get("feddpr", [])
    cells = []
    for layout, label in TARGET_CRITIC_LAYOUTS:
        parts = []
        for metric, name, _ in LEARNER_METRICS[:2]:
            key = f"{metric}_{layout}"
            floor, planner = float(ref["kmax_dash"][key]), float(ref["planner"][key])
            part = f"{name} {fmt(planner)} (kmax_dash {fmt(floor)}"
            if critic and planner != floor:
                share = (np.mean([float(v[key]) for v in critic]) - floor) / (planner - floor)
                part += f"; FedDPR's critic takes {100 * share:.0f}% of the room"
            parts.append(part + ")")
        cells.append(f"{label}: {', '.join(parts)}")
    return [f"- **The planner**, a model-based reference and not a floor, flies each of a "
            f"UAV's candidates in the simulator before it chooses (the critic's rule on the "
            f"flown outcomes instead of predicted ones): {'; '.join(cells)}."]


def deployed_critic_lines(res: Results, figures: Path) -> list[str]:
    """Show the deployable critic's runs beside the two best floors: curves and final table."""
    runs, _ = deployed_critic(res)
    if not runs:
        return []
    floors = floor_points(res, env_of(runs), preset="learner")
    shown = [policy for policy in ("kmax_dash", "densest_dash") if policy in floors]
    figure = plots.plot_learning_curves(
        {DEPLOYED_CRITIC: [p.run for p in runs]}, figures / "critic_eval_curves.png",
        "FedDPR's target critic as the agents train it: held-out evaluations (floors: the "
        "same episodes)", source="eval",
        floors={policy: {m: float(np.mean([p.values[f"eval_{m}"] for p in floors[policy]]))
                         for m in METRICS} for policy in shown})
    rows = [[label, len(group), *[fmt_ci(_ci_of(_final_values(group, metric)))
                                  for metric, _, _ in LEARNER_METRICS]]
            for label, group in ((DEPLOYED_CRITIC, runs),
                                 *((f"floor: {policy}", floors[policy]) for policy in shown))]
    rounds = ", ".join(str(r) for r in sorted({p.attrs["rounds"] for p in runs}))
    return [
        "**FedDPR's critic as the agents train it.** `fl.learner: target_critic` "
        "(`feddpr_core/presets/critic.yaml`) makes the critic what each agent node learns "
        "over the node graph: the sim sends each step's exact positions, energy and data, and "
        "at an episode's start each UAV's map of UEs and no-fly discs, on "
        "`fleet_observation`; each agent chooses and flies its target and uploads its critic, "
        "and the server aggregates it as it does a policy (`feddpr_agents/critic_learner.py`). "
        f"These runs (`runs/feddpr-critic-*`, {rounds} rounds of one episode) ran in process, "
        "which gives the graph's numbers bit for bit (`tests/graph/test_graph_training.py`; "
        "a full-size run over the graph ended on the in-process hash). Unlike the study's "
        "rows they act in float32, the wire's type, and draw each UAV's exploration from its "
        "own stream, so their numbers differ from the study's FedDPR critic within the seeds' "
        "spread. The final global model and the two best floors on the learner preset's "
        "held-out episodes, mean [95% CI] over seeds (every floor: the learner section; on "
        "unseen layouts: the generalisation section, rows `feddpr critic` and `floor: "
        "kmax_dash`, tested below):",
        "",
        f"![FedDPR's critic as the agents train it](figures/{figure.name})",
        "",
        md_table(["", "n", *[name for _, name, _ in LEARNER_METRICS]], rows),
        "",
    ]


def section_target_critic(res: Results, tests: list[CriticTest], figures: Path) -> list[str]:
    """Compare the federated target critic with kmax_dash, and name the best learner floors."""
    if not tests:
        return []
    floors = floor_points(res, env_of(res.select("learner")), preset="learner") \
        if res.select("learner") else {}
    best = {name: max(floors, key=lambda pol: _ci_of(_final_values(floors[pol], metric)).mean)
            for metric, name, _ in LEARNER_METRICS[:2]} if floors else {}
    rows = []
    for t in tests:
        margin = EQUIVALENCE_MARGIN * abs(t.test.mean_b)
        rows.append([f"{t.a} − {t.b}", t.layout, t.metric, t.test.n, fmt(t.test.mean_a),
                     fmt(t.test.mean_b), fmt(t.test.mean_diff),
                     f"[{fmt(t.test.ci.lo)}, {fmt(t.test.ci.hi)}]", fmt_pct(t.test.rel_diff),
                     fmt(t.test.p_t, 4), fmt(t.p_holm, 4), fmt(t.test.p_perm, 4),
                     fmt(st.smallest_sign_flip_p(t.test.n), 4),
                     fmt(st.tost_p(t.test, margin), 4)])
    best_line = (f"Among the learner preset's floors, the best on EE is {best['EE (Kbits/J)']} "
                 f"and on reward {best['reward']}." if best else "")
    rounds = sorted({p.attrs["rounds"] for p in res.select("critic", kind="critic")
                     if p.attrs["method"] not in CRITIC_REFERENCES})
    return [
        "## The federated target critic (ours) against the best floor",
        "",
        "`feddpr_agents/target_critic.py` (docs/learning.md, \"A federated critic above "
        "kmax_dash\"): each UAV chooses its target among 40 candidates, kmax_dash's first, "
        "with a linear critic of the reward, data and energy a candidate gives; it flies the "
        "best predicted reward whose predicted EE is at least kmax_dash's. Each UAV fits the "
        "critic under its FL method's local objective (ridge loss plus the method's proximal "
        f"terms) and the server aggregates by weighted FedAvg, {', '.join(map(str, rounds))}"
        " rounds of one episode. The "
        "global critic and kmax_dash fly the learner preset's held-out episodes, with the "
        "training UE layouts and with unseen ones (`runs/critic-*`; the same study alone: "
        f"`scripts/feddpr target_critic`). {best_line}",
        "",
        *critic_reference_table(res),
        *deployed_critic_lines(res, figures),
        "A test against kmax_dash is of the seeds' critics against its one value; FedDPR's "
        "critic against another method's is paired by seed. Holm's adjustment runs over this "
        f"table. `p (TOST)` tests equivalence within ± {100 * EQUIVALENCE_MARGIN:.0f}% of the "
        "second mean.",
        "",
        md_table(["pair", "episodes", "metric", "n", "mean a", "mean b", "mean diff",
                  "95% CI", "relative", "p (t)", "p (t, Holm)", "p (sign-flip)",
                  "smallest sign-flip p", "p (TOST)"], rows),
        "",
    ]


DEVIATIONS_DOC = SCRIPTS.parent / "docs" / "deviations.md"


def section_deviations() -> list[str]:
    """docs/deviations.md's table (its one home), copied in so the report stands alone."""
    if not DEVIATIONS_DOC.exists():
        return []
    text = DEVIATIONS_DOC.read_text(encoding="utf-8")
    table = [line for line in text.splitlines() if line.startswith("|")]
    return ["## Deviations from the paper", "",
            "Every deviation of these runs from the paper, with its measured reason "
            "(from `docs/deviations.md`):", "", *table, ""]


def claims_table(claims: list[Claim], tables: Path) -> str:
    write_csv(tables / "claims.csv",
              ["id", "claim", "paper", "ours_train", "verdict_train", "detail_train",
               "ours_eval", "verdict_eval", "detail_eval"],
              [[c.id, c.text, c.paper, c.ours["train"], c.verdict["train"], c.detail["train"],
                c.ours["eval"], c.verdict["eval"], c.detail["eval"]] for c in claims])
    return md_table(["", "paper's claim", "paper", "ours (training rollouts)", "verdict",
                     "ours (held-out eval)", "verdict"],
                    [[c.id, c.text, c.paper, c.ours["train"], f"**{c.verdict['train']}**",
                      c.ours["eval"], f"**{c.verdict['eval']}**"] for c in claims])


# ------------------------------------------------------------------------------- figures
def sweep_points(res: Results, experiment: str, axis: str, src: str) -> dict:
    points = res.select(experiment)
    out: dict[str, dict] = {}
    for method in methods_present(points):
        by_x: dict[float, dict] = {}
        for x in sorted({float(p.attrs[axis]) for p in points}):
            group = [p for p in points if p.attrs["method"] == method and _same(p.attrs[axis], x)]
            if not group:
                continue
            values = _group_values(group)
            by_x[x] = {}
            for m in METRICS:
                ci = _ci_of(values[f"{src}_{m}"])
                by_x[x][m] = (ci.mean, ci.lo, ci.hi)
        out[method_label(method)] = by_x
    return out


def make_figures(res: Results, figures: Path) -> dict[str, Path]:
    made: dict[str, Path] = {}
    fig3 = res.select("fig3")
    if fig3:
        runs = {method_label(m): [p.run for p in fig3 if p.attrs["method"] == m]
                for m in methods_present(fig3)}
        total = fig3[0].run.rounds_total
        a = fig3[0].attrs
        env = {"k_max": a["k_max"], "map_size_m": a["map_size_m"], "alpha": a["alpha"]}
        floors = {policy: {m: float(np.mean([p.values[f"eval_{m}"] for p in group]))
                           for m in METRICS}
                  for policy, group in floor_points(res, env).items()}
        made["fig3"] = plots.plot_learning_curves(
            runs, figures / "fig3_learning_curves.png",
            f"Fig. 3: learning curves, training rollouts (moving average over "
            f"{max(1, total // 30)} rounds; floors: held-out)", source="train",
            smooth=max(1, total // 30), floors=floors)
        made["fig3_eval"] = plots.plot_learning_curves(
            runs, figures / "fig3_eval_curves.png", "Fig. 3 (held-out evaluations)",
            source="eval", floors=floors)
    for experiment, axis, name, xlabel in (("kmax", "k_max", "fig4_kmax", "K_max"),
                                           ("mapsize", "map_size_m", "fig5_mapsize", "L (m)")):
        if res.select(experiment):
            for src in SOURCES:
                suffix = "" if src == "train" else "_eval"
                made[name + suffix] = plots.plot_sweep(
                    sweep_points(res, experiment, axis, src), figures / f"{name}{suffix}.png",
                    f"{'Fig. 4' if experiment == 'kmax' else 'Fig. 5'}: last-window means "
                    f"({'training rollouts' if src == 'train' else 'held-out evaluations'}), "
                    "95% CI", xlabel)
    ablation = res.select("ablation")
    if ablation:
        groups = {}
        for variant in ("paper", "no_local", "no_anneal", "variance_adaptive"):
            group = [p for p in ablation if p.attrs["variant"] == variant]
            if group:
                values = _group_values(group)
                groups[variant] = {
                    m: (lambda c: (c.mean, c.lo, c.hi))(_ci_of(values[f"train_{m}"]))
                    for m in METRICS}
        made["ablations"] = plots.plot_bars(groups, figures / "ablations.png",
                                            "FedDPR ablations (training rollouts, 95% CI)")
    if res.select("heterogeneity"):
        made["heterogeneity"] = plots.plot_sweep(
            sweep_points(res, "heterogeneity", "alpha", "train"),
            figures / "heterogeneity.png",
            "Hardware heterogeneity α (training rollouts, 95% CI)", "α")
    return made


# ------------------------------------------------------------------------------- the report
def seed_spread_note(res: Results) -> str:
    fig3 = res.select("fig3")
    sds, means = [], {}
    for method in methods_present(fig3):
        ci = _ci_of({int(p.attrs["seed"]): p.values["train_ee"] for p in fig3
                     if p.attrs["method"] == method})
        if ci.n > 1:
            sds.append(ci.std)
        means[method] = ci.mean
    close = [means[m] for m in ("fedavg", "fedprox", "feddpr") if m in means]
    if not sds or len(close) < 2:
        return ""
    return (f"Between seeds the training EE of one method varies with a standard deviation of "
            f"{fmt(float(np.mean(sds)))} Kbits/J on average (max {fmt(max(sds))}); the largest "
            f"gap between the FedAvg, FedProx and FedDPR means is {fmt(max(close) - min(close))} "
            "Kbits/J. That is why every difference below is tested paired by seed.")


def _wall_time_line(res: Results) -> str:
    walls = [float(p.summary["wall_time_s"]) for p in res.points
             if p.kind == "train" and isinstance(p.summary.get("wall_time_s"), (int, float))]
    if not walls:
        return "- **Run time:** —"
    return (f"- **Run time:** {fmt(float(np.mean(walls)), 1)} s per training run on average "
            f"(min {fmt(min(walls), 1)}, max {fmt(max(walls), 1)}), {sum(walls) / 3600:.2f} "
            "core-hours in all (summaries' wall_time_s)")


def _date_line(m: dict) -> str:
    """Return the date line: this invocation's dates, and how many wrote the directory."""
    line = (f"- **Date (UTC):** {m.get('started_utc')} → {m.get('updated_utc')}; status "
            f"`{m.get('status')}`")
    history = m.get("history") or []
    if history:
        commits = {h.get("git_commit") for h in history} | {m.get("git_commit")}
        line += (f". The results were written by {len(history) + 1} invocations at "
                 f"{len(commits)} commits, the first started "
                 f"{history[0].get('started_utc')} (`manifest.json`, `history`)")
    return line


def dirty_note(manifest: dict, subject: str = "working tree") -> str:
    """Return " (<subject> had uncommitted changes[: paths])" or "" for a manifest.

    It is read from the manifest's git fields.
    """
    if not manifest.get("git_dirty"):
        return ""
    paths = manifest.get("git_dirty_paths") or []
    shown = ", ".join(f"`{p}`" for p in paths[:6]) + (f" and {len(paths) - 6} more"
                                                      if len(paths) > 6 else "")
    return f" ({subject} had uncommitted changes{': ' + shown if paths else ''})"


def time_span(started: Any, updated: Any) -> str:
    """Return "<started> → <updated>", with the elapsed time when both are ISO-8601 timestamps."""
    span = f"{started} → {updated}"
    try:
        seconds = (_dt.datetime.fromisoformat(str(updated))
                   - _dt.datetime.fromisoformat(str(started))).total_seconds()
    except (TypeError, ValueError):
        return span
    hours, minutes = divmod(round(seconds / 60.0), 60)
    return span + (f", {hours} h {minutes:02d} min" if hours else f", {minutes} min")


def _verification_lines(out: Path) -> list[str]:
    """Return the header lines citing verification.json (scripts/verify_results.py), if present.

    One line per rerun it records (a rerun of part of the plan stands beside earlier ones).
    """
    path = out / "verification.json"
    if not path.exists():
        return []
    try:
        lines = [_rerun_sentence(record) for record in recorded_verifications(out)]
    except (KeyError, TypeError, AttributeError):
        lines = []
    if not lines:
        return ["- **Verified:** verification.json is unreadable"]
    if len(lines) == 1:
        return [f"- **Verified:** {lines[0]}"]
    return ["- **Verified,** by these reruns (a rerun of part of the plan stands beside the "
            "earlier ones):",
            *(f"  - {line}" for line in lines)]


def _and_list(items: list[str]) -> str:
    return ", ".join(items[:-1]) + (" and " if len(items) > 1 else "") + items[-1]


def _rerun_sentence(v: dict) -> str:
    rerun, train, floor = v["rerun"], v["train"], v["floor"]
    critic = v.get("critic") or {"compared": 0, "identical": 0, "differ": []}
    parts = [f"{kind['identical']} of {kind['compared']} {name}"
             for kind, name in ((train, "training runs (final model hash and metrics.csv "
                                 "bytes)"), (floor, "floors"), (critic, "target-critic runs"))
             if kind["compared"]] or ["nothing (no job in common)"]
    line = (f"a rerun at commit `{rerun.get('git_commit')}`"
            + dirty_note(rerun, "its working tree")
            + f", `{rerun.get('command')}` "
            f"({time_span(rerun.get('started_utc'), rerun.get('updated_utc'))}), "
            "reproduced " + _and_list(parts) + " bit for bit")
    earlier = v.get("rerun_earlier_invocations") or []
    if earlier:
        line += ("; the rerun resumed runs of earlier invocations: " + ", ".join(
            f"`{h.get('command')}` at commit `{h.get('git_commit')}` "
            f"({time_span(h.get('started_utc'), h.get('updated_utc'))})" for h in earlier))
    klass = v.get("numeric_class") or {"same": True}
    if not klass["same"]:
        line += ("; its machine and the committed runs' differ in numeric class ("
                 f"{'; '.join(klass['differences'])}), where the contract promises agreement, "
                 "not bits" + (f": {train.get('agree', 0)} training runs and "
                               f"{floor.get('agree', 0)} floors that differ in bits agree "
                               "within it" if train.get("agree") or floor.get("agree") else ""))
    if critic.get("agree"):
        line += f"; {critic['agree']} target-critic runs differ in bits and agree"
    differ = train["differ"] + floor["differ"] + critic["differ"]
    if differ:
        line += "; **differ:** " + ", ".join(f"{d['id']} ({d['why']})" for d in differ)
    return line


def generate_report(out: str | Path) -> Path:
    out = Path(out)
    res = load_results(out)
    tables, figures = out / "tables", out / "figures"
    claims = build_claims(res)
    claims_md = claims_table(claims, tables)
    fig3_md = table_methods(res, "fig3", None, tables, "fig3_methods")
    kmax_md = table_methods(res, "kmax", "k_max", tables, "kmax_sweep")
    map_md = table_methods(res, "mapsize", "map_size_m", tables, "mapsize_sweep")
    paired_md, paired_tests = table_paired(res, tables)
    learner = learner_tests(res)
    critic = target_critic_tests(res)
    ablation_md = table_ablation(res, tables)
    hetero_md = table_heterogeneity(res, tables)
    comm_md, comm_notes = table_communication(res, tables)
    made = make_figures(res, figures)

    m = res.manifest
    fig3 = res.select("fig3")
    total = fig3[0].run.rounds_total if fig3 else None
    window = last_window(total) if total else None
    eval_interval, eval_action = None, "mean"
    if fig3:
        cfg_path = fig3[0].run.path / "config.yaml"
        if cfg_path.exists():
            import yaml

            used = yaml.safe_load(cfg_path.read_text()) or {}
            eval_interval = used.get("fl", {}).get("eval_interval")
            eval_action = used.get("ppo", {}).get("eval_action", "mean")
    eval_policy = ("mean action of the global model's policy" if eval_action == "mean" else
                   f"global model's policy, actions drawn as `ppo.eval_action: {eval_action}`")
    counts = {"holds": 0, "does not hold": 0, "inconclusive": 0}
    for c in claims:
        counts[c.verdict["train"]] = counts.get(c.verdict["train"], 0) + 1
    machine = m.get("machine", {})
    sizes = m.get("sizes", {})
    recorded = sum(bool((p.summary or {}).get("numerics")) for p in res.points)

    def figure(key: str, caption: str) -> str:
        return f"![{caption}](figures/{made[key].name})\n\n*{caption}*\n" if key in made else \
            f"*({caption}: no data)*\n"

    lines = [
        "# FedDPR reproduction report",
        "",
        f"- **Commit (the last invocation):** `{m.get('git_commit')}`" + dirty_note(m),
        f"- **Command:** `{m.get('command')}`",
        *_verification_lines(out),
        _date_line(m),
        f"- **Machine:** {machine.get('hostname')}, {machine.get('platform')}, "
        f"{machine.get('cpu_count')} CPUs, Python {machine.get('python')}, torch "
        f"{machine.get('torch')}",
        "- **Numeric class of the last invocation:** "
        + (numerics.describe(machine["numerics"]) if machine.get("numerics")
           else "not recorded (before the numeric contract)")
        + f"; {recorded} of {len(res.points)} runs and floors record their own (summary.json, "
        "floor.json). A rerun of a run's class reproduces it bit for bit, another class "
        "within the contract's tolerances; runs that record none predate the contract and "
        "are checked by tolerance (docs/experiments.md, \"The numeric contract\")",
        f"- **Size:** `{sizes.get('name')}` — seeds {sizes.get('seeds')} (Fig. 3, ablations), "
        f"{sizes.get('sweep_seeds')} (sweeps), overrides {sizes.get('base_overrides') or 'none'}"
        f"{', user overrides ' + json.dumps(m.get('overrides')) if m.get('overrides') else ''}",
        f"- **Runs:** {sum(p.kind == 'train' for p in res.points)} training runs and "
        f"{sum(p.kind == 'floor' for p in res.points)} floor evaluations complete"
        + (f"; **{len(res.incomplete)} incomplete, excluded**: {', '.join(res.incomplete)}"
           if res.incomplete else ""),
        _wall_time_line(res),
        "",
        *([f"> **Not the paper's size** (`{sizes.get('name')}`, R = {total}): these runs exercise "
           "the pipeline; their absolute numbers and verdicts say nothing about the paper.", ""]
          if sizes.get("name") != "full" or total != PAPER["rounds"] else []),
        "## How to read this",
        "",
        f"Each run is summarized by the mean over its last {window} of {total} rounds "
        "(the paper's last 100 of 300: the last third) of two kinds of metrics:",
        "- **training rollouts** (`train_*` columns, every round): fleet energy efficiency "
        "(Kbits/J), served-UE AoI (s) and cumulative reward, averaged over the round's local "
        "episodes (stochastic policies, training layouts) — what the paper's Figs. 3–5 plot "
        "(\"average over the last 100 training rounds\");",
        f"- **held-out evaluations** (`eval_*`, every {eval_interval} rounds and after the last): "
        f"{eval_policy}, on the held-out layouts `fl.eval_seed + k`.",
        "",
        "A table cell is `mean [95% CI]` over seeds (t-interval, n−1 degrees of freedom). A "
        "difference between two methods is paired by seed (same seed = same initial model and "
        "training layouts) and tested with a paired t-test and an exact sign-flip permutation "
        "test; its 95% CI is given. Verdicts: an *about v* claim **holds** if our CI lies "
        f"inside v ± {100 * REL_TOL:.0f}%, **does not hold** if the CI misses that band, else "
        "**inconclusive**; an *A better than B* claim holds if the CI of the paired difference "
        "excludes 0 on the claimed side, does not hold if it excludes 0 on the other side, "
        "else inconclusive. Percent claims use ± "
        f"{100 * PCT_TOL:.0f} percentage points; \"comparable\" allows {100 * COMPARABLE_TOL:.0f}%"
        " below. With one seed no CI exists and every verdict is inconclusive.",
        "",
        "Our simulator, learners and server are an independent implementation of the paper's "
        "description, not the authors' code; absolute levels depend on modelling choices the "
        "paper leaves open (docs/simulator.md), so the *relative* claims are the sharper test.",
        "",
        seed_spread_note(res),
        "",
        *section_conclusions(res, counts, len(claims), paired_tests, learner, critic),
        *section_deviations(),
        "## Verdicts on the paper's claims",
        "",
        f"Training-rollout verdicts: {counts.get('holds', 0)} hold, "
        f"{counts.get('does not hold', 0)} do not hold, "
        f"{counts.get('inconclusive', 0)} inconclusive (of {len(claims)}).",
        "",
        claims_md,
        "",
        "Details (by how much and with what confidence):",
        "",
    ]
    for c in claims:
        lines.append(f"- **{c.id}** {c.text}: train — {c.verdict['train']}: {c.detail['train']}. "
                     f"eval — {c.verdict['eval']}: {c.detail['eval']}.")
    lines += [
        "",
        "## Fig. 3 — the five methods at the paper's configuration",
        "",
        figure("fig3", "Learning curves (training rollouts), mean and 95% CI over seeds"),
        figure("fig3_eval", "Held-out evaluations of the global model"),
        "Last-window means; floors are scripted policies on the same held-out layouts "
        "(evaluation columns only). Paper: FedDPR, FedProx ≈ 11.7 Kbits/J, FMARL ≈ 10.0, "
        "FedKL < 7.5; AoI FedKL ≈ 60 s, FedDPR, FedProx ≈ 30 s.",
        "",
        fig3_md,
        "",
        "### Paired differences FedDPR − other method (by seed)",
        "",
        paired_md,
        "",
        "## Fig. 4 — K_max sweep",
        "",
        figure("fig4_kmax", "Fig. 4 style: last-window means vs K_max (training rollouts)"),
        figure("fig4_kmax_eval", "Fig. 4 style: held-out evaluations vs K_max"),
        kmax_md,
        "",
        "## Fig. 5 — map-size sweep",
        "",
        figure("fig5_mapsize", "Fig. 5 style: last-window means vs L (training rollouts)"),
        figure("fig5_mapsize_eval", "Fig. 5 style: held-out evaluations vs L"),
        map_md,
        "",
        "## Ablations of FedDPR",
        "",
        figure("ablations", "Ablations, training rollouts"),
        "Δ columns: variant − FedDPR (paper variant), paired by seed, mean [95% CI] and paired "
        "t-test p.",
        "",
        ablation_md,
        "",
        "## Hardware heterogeneity α (FedDPR vs FedProx)",
        "",
        figure("heterogeneity", "EE, AoI and reward vs α"),
        hetero_md,
        "",
        *section_learner(res, tables, figures, learner),
        *section_target_critic(res, critic, figures),
        *report_studies.sections(out, figures),
        "## Communication",
        "",
        comm_md,
        "",
    ]
    lines += [f"- {n}" for n in comm_notes]
    lines += ["", "## Files", "",
              "`tables/*.csv` hold every number above with full precision (`claims.csv`, "
              "`fig3_methods.csv`, `paired_tests.csv`, `kmax_sweep.csv`, `mapsize_sweep.csv`, "
              "`ablations.csv`, `heterogeneity.csv`, `communication.csv`); `runs/<job>/` the "
              "trainer's outputs; `manifest.json` the command, commit, machine and job list.",
              ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/feddpr report",
                                     description="Write report.md, figures/ and tables/ for a "
                                                 "results directory of scripts/feddpr reproduce.")
    parser.add_argument("--out", type=Path, default=SCRIPTS.parent / "results",
                        help="results directory (default results/)")
    args = parser.parse_args(argv)
    try:
        path = generate_report(args.out)
    except ReportError as exc:
        print(f"[report] {exc}", file=sys.stderr)
        return 2
    print(f"[report] wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
