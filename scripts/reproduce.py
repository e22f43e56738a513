#!/usr/bin/env python3
"""Reproduce the paper's section 4: every run, the floors, the ablations, then the report.

    scripts/feddpr reproduce [--quick] [--out results/] [--jobs N] [--seeds 0 1 2 3 4] ...

What runs (docs/experiments.md has the sizes and the time it takes):
- fig3: the five methods at the paper's configuration (Table 2), R = 300, seeds --seeds;
- kmax: K_max in {4, 6, 8, 10, 12, 14} and mapsize: L in {290, ..., 330} m, all five methods,
  seeds --sweep-seeds;
- ablation: FedDPR without the local term (mu_local = 0), without annealing (constant
  mu_global), with the variance-adaptive schedule; heterogeneity: alpha in {0, 0.03, 0.06} for
  FedDPR and FedProx; seeds --seeds;
- learner: FedDPR and FedAvg under the learner preset (ours, feddpr_core/presets/learner.yaml:
  Adam, PPO-Clip, velocity commands, the obstacle shield; evaluated on ten held-out layouts),
  seeds --seeds;
- floors: the scripted policies of feddpr_sim.scripted (hover, uniform random acceleration,
  lawnmower sweep, densest disc then hover, then orbit, or reached at full speed) on the same
  held-out layouts (fl.eval_seed + k) for every environment setting above;
- critic: the federated target critics of FedDPR, FedProx and FedAvg (scripts/target_critic.py,
  feddpr_agents/target_critic.py) under the learner preset, CRITIC_ROUNDS rounds, seeds
  --seeds, kmax_dash by the same code, and the planner (every candidate flown in the
  simulator first, the critic's rule on the flown outcomes), on the held-out episodes with
  the training UE layouts and with unseen ones; and FedDPR's critic as the agents train it
  over the node graph (fl.learner: target_critic, feddpr_core/presets/critic.yaml), run in
  process (the same numbers), seeds --seeds, evaluated on the learner preset's held-out
  layouts every 10 rounds.

Jobs are deduplicated by configuration hash (the K_max = 10 and L = 300 points are the fig3
runs), run in parallel in separate processes (one torch thread each) and resume: a run whose
summary says complete is skipped, an incomplete one continues from its checkpoint, also in a
later invocation. Every input is validated before anything starts.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import multiprocessing
import os
import platform
import signal
import socket
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

SCRIPTS = Path(__file__).resolve().parent
REPO = SCRIPTS.parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))


def _ensure_cores_importable() -> None:
    """Use the built workspace if it is on the path (scripts/feddpr), else the sources."""
    try:
        import feddpr_server.trainer  # noqa: F401
        return
    except ImportError:
        pass
    for setup_py in sorted((REPO / "ros2_ws" / "src").glob("*/setup.py")):
        path = str(setup_py.parent)
        if path not in sys.path:
            sys.path.insert(0, path)


_ensure_cores_importable()
os.environ.setdefault("OMP_NUM_THREADS", "1")

from feddpr_core.config import (ConfigError, ExperimentConfig, load_config,  # noqa: E402
                                preset_overrides)
from feddpr_core.hashing import config_hash  # noqa: E402
from feddpr_sim.scripted import POLICIES as SCRIPTED_POLICIES  # noqa: E402

import feddpr_results as results  # noqa: E402
from target_critic import REFERENCES as CRITIC_REFERENCES, ROUNDS as CRITIC_ROUNDS  # noqa: E402

METHODS = ("feddpr", "fedavg", "fedprox", "fedkl", "fmarl")
FLOOR_POLICIES = SCRIPTED_POLICIES   # every scripted policy is a floor
EXPERIMENTS = ("fig3", "kmax", "mapsize", "ablation", "heterogeneity", "learner", "floors",
               "critic")
OWN_JOBS = ("floors", "critic")     # experiments that add jobs of their own kind
FLOOR_FILE = "floor.json"
CRITIC_FILE = "critic.json"
RESULT_FILES = {"floor": FLOOR_FILE, "critic": CRITIC_FILE}   # the jobs that write one file

# FedDPR ablations: name -> overrides on top of the base configuration.
FEDDPR_VARIANTS = {
    "paper": {},
    "no_local": {"method.mu_local": 0.0},
    "no_anneal": {"method.mu_global_schedule": "constant"},
    "variance_adaptive": {"method.mu_global_schedule": "variance_adaptive"},
}
HETEROGENEITY_METHODS = ("feddpr", "fedprox")
# The learner experiment: these methods under the packaged preset of that name.
LEARNER_PRESET = "learner"
LEARNER_METHODS = ("feddpr", "fedavg")
# The target-critic study (scripts/target_critic.py): these methods' federated critics under
# the learner preset, CRITIC_ROUNDS rounds, and the references (kmax_dash, the planner)
# flown by the same code.
CRITIC_METHODS = ("feddpr", "fedprox", "fedavg")
# ... and FedDPR's critic as a deployable learner (fl.learner: target_critic, the packaged
# preset of that name): what the agents train over the node graph, run here in process (the
# same numbers, tests/graph/test_graph_training.py). Its held-out episodes are the learner
# preset's, so its floors are those.
CRITIC_PRESET = "critic"
CRITIC_LEARNER_METHODS = ("feddpr",)


@dataclass(frozen=True)
class Sizes:
    """How much to run. ``full()`` is the paper's design, ``quick()`` a CI smoke size."""

    name: str
    base_overrides: dict
    seeds: tuple[int, ...]
    sweep_seeds: tuple[int, ...]
    kmax_values: tuple[int, ...]
    map_sizes: tuple[float, ...]
    alphas: tuple[float, ...]

    @staticmethod
    def full() -> "Sizes":
        return Sizes("full", {}, (0, 1, 2, 3, 4), (0, 1, 2), (4, 6, 8, 10, 12, 14),
                     (290.0, 300.0, 310.0, 320.0, 330.0), (0.0, 0.03, 0.06))

    @staticmethod
    def quick() -> "Sizes":
        # 3 UAVs, 20 UEs, 20-step episodes, 6 rounds: about 0.1 s a round on one core.
        smoke = {"env.num_uavs": 3, "fl.min_clients": 3, "env.num_ues": 20,
                 "env.episode_steps": 20, "fl.rounds": 6, "fl.eval_interval": 2,
                 "method.anneal_rounds": 3}
        return Sizes("quick", smoke, (0, 1), (0, 1), (4, 10), (300.0, 330.0), (0.0, 0.03, 0.06))


@dataclass
class Job:
    id: str
    kind: str                      # "train" | "floor" | "critic"
    overrides: dict                # dotted overrides on top of --config
    attrs: dict                    # method, variant, k_max, map_size_m, alpha, seed, policy
    experiments: list = field(default_factory=list)
    config_hash: str = ""

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / self.id


class PlanError(ValueError):
    """Bad command-line input, found before anything runs."""


# ------------------------------------------------------------------------------- the plan
def _fmt(x: float) -> str:
    return f"{x:g}"


def _resolve(config_path: Path | None, overrides: dict) -> ExperimentConfig:
    return load_config(config_path, overrides)


def build_plan(sizes: Sizes, methods: Sequence[str], config_path: Path | None,
               user_overrides: dict, experiments: Sequence[str]) -> list[Job]:
    """All jobs, deduplicated by configuration hash; raises ConfigError on a bad value."""
    by_key: dict[tuple, Job] = {}

    def add_train(experiment: str, method: str, seed: int, variant: str = "paper",
                  extra: dict | None = None, preset: dict | None = None) -> None:
        # a preset first, so the smoke sizes, --set and the sweep's own values win over it
        overrides = {**(preset or {}), **sizes.base_overrides, **user_overrides,
                     **(extra or {}), **FEDDPR_VARIANTS.get(variant, {}),
                     "method.name": method, "fl.seed": seed}
        cfg = _resolve(config_path, overrides)
        digest = config_hash(cfg)
        key = ("train", digest)
        if key not in by_key:
            attrs = {"method": method, "variant": variant, "k_max": cfg.env.k_max,
                     "map_size_m": cfg.env.map_size_m, "alpha": cfg.env.heterogeneity_alpha,
                     "seed": seed, "rounds": cfg.fl.rounds}
            slug = (f"{method}{'' if variant == 'paper' else '-' + variant}-k{cfg.env.k_max}"
                    f"-L{_fmt(cfg.env.map_size_m)}-a{_fmt(cfg.env.heterogeneity_alpha)}-s{seed}")
            by_key[key] = Job(f"{slug}-{digest[:8]}", "train", overrides, attrs, [], digest)
        if experiment not in by_key[key].experiments:
            by_key[key].experiments.append(experiment)

    if "fig3" in experiments:
        for method in methods:
            for seed in sizes.seeds:
                add_train("fig3", method, seed)
    if "kmax" in experiments:
        for k in sizes.kmax_values:
            for method in methods:
                for seed in sizes.sweep_seeds:
                    add_train("kmax", method, seed, extra={"env.k_max": k})
    if "mapsize" in experiments:
        for size in sizes.map_sizes:
            for method in methods:
                for seed in sizes.sweep_seeds:
                    add_train("mapsize", method, seed, extra={"env.map_size_m": size})
    if "ablation" in experiments and "feddpr" in methods:
        for variant in FEDDPR_VARIANTS:
            for seed in sizes.seeds:
                add_train("ablation", "feddpr", seed, variant)
    if "heterogeneity" in experiments:
        for alpha in sizes.alphas:
            for method in HETEROGENEITY_METHODS:
                if method in methods:
                    for seed in sizes.seeds:
                        add_train("heterogeneity", method, seed,
                                  extra={"env.heterogeneity_alpha": alpha})

    # the presets' own runs: (experiment, preset, methods)
    for experiment, preset_name, preset_methods in (
            ("learner", LEARNER_PRESET, LEARNER_METHODS),
            ("critic", CRITIC_PRESET, CRITIC_LEARNER_METHODS)):
        if experiment in experiments:
            preset = preset_overrides(preset_name)
            for method in (m for m in preset_methods if m in methods):
                for seed in sizes.seeds:
                    add_train(experiment, method, seed, preset_name, preset=preset)

    jobs = list(by_key.values())
    if "floors" in experiments:
        # the floors of the chosen experiments' settings; `--only floors` alone: every setting
        settings_of = jobs or build_plan(sizes, methods, config_path, user_overrides,
                                         [e for e in EXPERIMENTS if e not in OWN_JOBS])
        jobs += _floor_jobs(settings_of, config_path, sizes, user_overrides)
    if "critic" in experiments:
        jobs += _critic_jobs(methods, config_path, sizes, user_overrides)
    return jobs


def _critic_jobs(methods: Sequence[str], config_path: Path | None, sizes: Sizes,
                 user_overrides: dict) -> list[Job]:
    """Return the target-critic jobs: each critic method per seed, and each reference once.

    The references (CRITIC_REFERENCES: kmax_dash, the planner) train nothing.
    """
    preset = preset_overrides(LEARNER_PRESET)
    jobs = []
    for name in (*CRITIC_REFERENCES, *[m for m in CRITIC_METHODS if m in methods]):
        trained = name not in CRITIC_REFERENCES
        for seed in (sizes.seeds if trained else sizes.seeds[:1]):
            overrides = {**preset, "fl.rounds": CRITIC_ROUNDS, **sizes.base_overrides,
                         **user_overrides, "method.name": name if trained else "feddpr",
                         "fl.seed": seed}
            cfg = _resolve(config_path, overrides)
            digest = config_hash(cfg)
            attrs = {"method": name, "variant": "critic", "seed": seed,
                     "rounds": cfg.fl.rounds if trained else 0}
            jobs.append(Job(f"critic-{name}-s{seed}-{digest[:8]}", "critic", overrides, attrs,
                            ["critic"], digest))
    return jobs


def _floor_jobs(train_jobs: list[Job], config_path: Path | None, sizes: Sizes,
                user_overrides: dict) -> list[Job]:
    """Return the floor jobs: scripted policies at every environment setting the jobs use.

    A preset's runs (which may evaluate on other held-out layouts) get floors of their own,
    attrs "preset".
    """
    env_points: dict[tuple, set] = {}
    for job in train_jobs:
        if job.attrs["variant"] == CRITIC_PRESET:
            continue        # the learner preset's floors fly its held-out episodes
        preset = LEARNER_PRESET if job.attrs["variant"] == LEARNER_PRESET else ""
        point = (preset, job.attrs["k_max"], job.attrs["map_size_m"], job.attrs["alpha"])
        env_points.setdefault(point, set()).add(job.attrs["seed"])
    floors = []
    presets = {name: preset_overrides(name) if name else {} for name, *_ in env_points}
    for (preset, k, size, alpha), seeds in sorted(env_points.items()):
        for policy in FLOOR_POLICIES:
            for seed in sorted(seeds):
                overrides = {**presets[preset], **sizes.base_overrides, **user_overrides,
                             "env.k_max": k, "env.map_size_m": size,
                             "env.heterogeneity_alpha": alpha, "fl.seed": seed}
                cfg = _resolve(config_path, overrides)
                digest = config_hash(cfg)
                attrs = {"policy": policy, "method": f"floor:{policy}", "variant": "floor",
                         "k_max": k, "map_size_m": size, "alpha": alpha, "seed": seed}
                if preset:
                    attrs["preset"] = preset
                name = f"{policy}-{preset}" if preset else policy
                floors.append(Job(f"floor-{name}-k{k}-L{_fmt(size)}-a{_fmt(alpha)}-s{seed}"
                                  f"-{digest[:8]}", "floor", overrides, attrs, ["floors"], digest))
    return floors


# ------------------------------------------------------------------------------- floors
def _fingerprinted(result: dict[str, Any]) -> dict[str, Any]:
    """Return ``result`` with the numeric fingerprint of the machine that computed it."""
    import feddpr_agents  # noqa: F401 -- the fingerprint's MKL mode is the workers'
    from feddpr_core import numerics
    from feddpr_sim import native

    return {**result, "numerics": numerics.fingerprint(native.step_kind())}


def run_floor(cfg: ExperimentConfig, policy: str) -> dict[str, Any]:
    """Run a scripted policy (feddpr_sim.scripted) on the held-out layouts fl.eval_seed + k.

    The result carries the numeric fingerprint of the machine that evaluated it.
    """
    from feddpr_sim.scripted import evaluate_floor

    return _fingerprinted(evaluate_floor(cfg, policy))


# ------------------------------------------------------------------------------- workers
def run_critic(cfg: ExperimentConfig, method: str) -> dict[str, Any]:
    """Run one target-critic job (scripts/target_critic.py); a reference trains nothing."""
    from target_critic import run_critic as study

    return _fingerprinted({"complete": True, "method": method, "seed": cfg.fl.seed,
                           "config_hash": config_hash(cfg),
                           **study(cfg, method if method in CRITIC_REFERENCES else None)})


def job_is_done(job: Job, out: Path) -> bool:
    run_dir = job.run_dir(out)
    if job.kind in RESULT_FILES:
        path = run_dir / RESULT_FILES[job.kind]
        if not path.exists():
            return False
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return False
        return bool(data.get("complete")) and data.get("config_hash") == job.config_hash
    summary = results.read_summary(run_dir)
    return bool(summary and summary.get("complete")
                and summary.get("config_hash") == job.config_hash)


def run_job(task: tuple[dict, str, str | None]) -> dict[str, Any]:
    """Worker entry (a separate process): run or resume one job; never raises."""
    job_dict, out, config_path = task
    start = time.perf_counter()
    try:
        import torch

        torch.set_num_threads(1)
        job = Job(**job_dict)
        cfg = load_config(Path(config_path) if config_path else None, job.overrides)
        run_dir = job.run_dir(Path(out))
        if job.kind == "floor":
            results.atomic_write_json(run_dir / FLOOR_FILE, run_floor(cfg, job.attrs["policy"]))
            rounds = 0
        elif job.kind == "critic":
            results.atomic_write_json(run_dir / CRITIC_FILE, run_critic(cfg, job.attrs["method"]))
            rounds = job.attrs["rounds"]
        else:
            from feddpr_server.trainer import run_training

            summary = run_training(cfg, run_dir, resume=True)
            if not summary.get("complete"):
                raise RuntimeError("run_training returned an incomplete run")
            rounds = int(summary.get("rounds_completed", 0))
        return {"id": job.id, "kind": job.kind, "ok": True, "wall_s": time.perf_counter() - start,
                "rounds": rounds}
    except BaseException as exc:  # noqa: BLE001 -- reported to the parent, which decides
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {"id": job_dict.get("id"), "kind": job_dict.get("kind"), "ok": False,
                "wall_s": time.perf_counter() - start,
                "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


# ------------------------------------------------------------------------------- manifest
def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def excluded_pathspec(out: Path) -> list[str]:
    """Return the results directory as a git pathspec exclusion.

    The runs it writes, its own report and manifest are not "uncommitted changes" of the
    code that made them.
    """
    try:
        rel = Path(out).resolve().relative_to(REPO)
    except ValueError:
        return []   # outside the repository: nothing of it shows in git status
    return [f":(exclude){rel.as_posix()}"] if rel.parts else []


def dirty_paths(status_lines: str) -> list[str]:
    """Return the paths of ``git status --porcelain`` lines.

    The first line's leading blank may have been stripped with the output's.
    """
    return [line.split(maxsplit=1)[1] for line in status_lines.splitlines() if line.strip()]


def machine_info() -> dict[str, Any]:
    info = {"hostname": socket.gethostname(), "platform": platform.platform(),
            "python": platform.python_version(), "cpu_count": os.cpu_count()}
    try:
        import torch
        import feddpr_agents  # noqa: F401 -- pins MKL's reproducible mode, as the workers do
        from feddpr_core import numerics
        from feddpr_sim import native

        info["torch"] = torch.__version__
        # which runs can be bit-identical to these
        info["numerics"] = numerics.fingerprint(native.step_kind())
    except ImportError:
        pass
    return info


def code_state(out: Path) -> dict[str, Any]:
    """Return the checkout's commit and whether its code (not ``out``) has changes.

    Taken once, when an invocation starts: the code its jobs run is the code checked out
    then, whatever is committed while they run.
    """
    status_lines = _git("status", "--porcelain", "--untracked-files=no", "--", ".",
                        *excluded_pathspec(out))
    return {"git_commit": _git("rev-parse", "HEAD"),
            "git_dirty": None if status_lines is None else bool(status_lines),
            "git_dirty_paths": None if status_lines is None else dirty_paths(status_lines)}


def jobs_left_out(out: Path, jobs: list[Job]) -> int:
    """Return how many jobs ``out``'s manifest lists that ``jobs`` do not (0 without one)."""
    try:
        previous = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return 0
    planned = {job.id for job in jobs}
    return len({j.get("id") for j in previous.get("jobs", [])} - planned)


def write_manifest(out: Path, *, argv: list[str], sizes: Sizes, methods: Sequence[str],
                   experiments: Sequence[str], jobs: list[Job], status: str,
                   counts: dict[str, Any], config_path: Path | None, user_overrides: dict,
                   started: str, code: dict[str, Any]) -> None:
    # Earlier invocations into the same directory stay on record (what ran when, how long).
    history = []
    previous_path = out / "manifest.json"
    if previous_path.exists():
        try:
            previous = json.loads(previous_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            previous = {}
        history = list(previous.get("history", []))
        if previous.get("started_utc") and previous.get("started_utc") != started:
            history.append({k: previous.get(k) for k in (
                "started_utc", "updated_utc", "command", "git_commit", "status")}
                | {"counts": {k: (previous.get("counts") or {}).get(k) for k in (
                    "total", "ran", "skipped", "failed", "mean_train_wall_s")}})
    results.atomic_write_json(out / "manifest.json", {
        "format": "feddpr-reproduction", "version": 1, "status": status,
        "command": " ".join(["scripts/feddpr", "reproduce", *argv]), "argv": argv,
        **code, "started_utc": started,
        "updated_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "sizes": asdict(sizes), "methods": list(methods), "experiments": list(experiments),
        "config_file": None if config_path is None else str(config_path),
        "overrides": user_overrides, "counts": counts,
        "jobs": [asdict(j) for j in jobs], "history": history,
    })


# ------------------------------------------------------------------------------- CLI
def _parse_set(items: Sequence[str]) -> dict:
    from feddpr_core.config import parse_override

    return dict(parse_override(text) for text in items)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="scripts/feddpr reproduce",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="smoke size (3 UAVs, 20-step episodes, 6 rounds, 2 seeds, 2 sweep points)")
    p.add_argument("--out", type=Path, default=REPO / "results", help="results directory")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="parallel worker processes (default: all cores)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="seeds of fig3, ablations, heterogeneity (default 0 1 2 3 4)")
    p.add_argument("--sweep-seeds", type=int, nargs="+", default=None,
                   help="seeds of the K_max and L sweeps (default: the first 3 of --seeds)")
    p.add_argument("--methods", nargs="+", default=list(METHODS),
                   help=f"methods to run (default all: {' '.join(METHODS)})")
    p.add_argument("--only", nargs="+", default=list(EXPERIMENTS),
                   help=f"experiments to run (default all: {' '.join(EXPERIMENTS)})")
    p.add_argument("--config", type=Path, default=None, help="YAML over paper.yaml for every run")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override for every run, e.g. --set fl.rounds=100")
    p.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    p.add_argument("--no-report", action="store_true", help="skip report generation")
    return p.parse_args(list(argv))


def validate(args: argparse.Namespace) -> tuple[Sizes, dict, list[Job]]:
    """Every check that can fail, before anything starts; raises ConfigError / PlanError."""
    from feddpr_agents.methods.registry import available_methods

    known = set(available_methods())
    for method in args.methods:
        if method not in known or method not in METHODS:
            raise ConfigError(f"invalid config value for 'method.name': {method!r} is not one "
                              f"of {sorted(known & set(METHODS))}")
    if len(set(args.methods)) != len(args.methods):
        raise PlanError(f"--methods lists a method twice: {args.methods}")
    for experiment in args.only:
        if experiment not in EXPERIMENTS:
            raise PlanError(f"--only: unknown experiment {experiment!r}; allowed: "
                            f"{list(EXPERIMENTS)}")
    if args.jobs < 1:
        raise PlanError(f"--jobs must be >= 1, got {args.jobs}")
    if args.config is not None and not args.config.is_file():
        raise ConfigError(f"cannot read config file {args.config}: no such file")
    sizes = Sizes.quick() if args.quick else Sizes.full()
    seeds = tuple(args.seeds) if args.seeds is not None else sizes.seeds
    sweep = (tuple(args.sweep_seeds) if args.sweep_seeds is not None
             else (seeds[:3] if args.seeds is not None else sizes.sweep_seeds))
    for name, values in (("--seeds", seeds), ("--sweep-seeds", sweep)):
        if any(s < 0 for s in values):
            raise ConfigError(f"invalid config value for 'fl.seed' ({name}): seeds must be >= 0, "
                              f"got {list(values)}")
        if len(set(values)) != len(values):
            raise PlanError(f"{name} lists a seed twice: {list(values)}")
    sizes = Sizes(sizes.name, sizes.base_overrides, seeds, sweep, sizes.kmax_values,
                  sizes.map_sizes, sizes.alphas)
    overrides = _parse_set(args.overrides)
    for key in ("method.name", "fl.seed"):
        if key in overrides:
            raise PlanError(f"--set {key} is chosen per job; use --methods / --seeds")
    jobs = build_plan(sizes, args.methods, args.config, overrides, args.only)
    if args.out.exists() and not args.out.is_dir():
        raise PlanError(f"--out {args.out} exists and is not a directory")
    return sizes, overrides, jobs


def _eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"


def execute(jobs: list[Job], out: Path, workers: int, config_path: Path | None,
            log=print) -> dict[str, Any]:
    """Run the jobs that are not finished; returns counts (done, skipped, failed, ...)."""
    todo = [j for j in jobs if not job_is_done(j, out)]
    skipped = len(jobs) - len(todo)
    # Training runs first (they are the long ones), floors after.
    todo.sort(key=lambda j: (j.kind != "train", j.id))
    counts = {"total": len(jobs), "skipped": skipped, "ran": 0, "failed": 0, "failures": []}
    log(f"[reproduce] {len(jobs)} jobs: {skipped} already complete (skipped), "
        f"{len(todo)} to run on {min(workers, max(len(todo), 1))} worker(s)")
    if not todo:
        return counts
    tasks = [(asdict(j), str(out), None if config_path is None else str(config_path))
             for j in todo]
    start = time.perf_counter()
    train_time: list[float] = []
    # the ETA counts the jobs of minutes (training runs, target critics); floors take seconds
    long_kinds = ("train", "critic")
    long_total = sum(1 for j in todo if j.kind in long_kinds)
    long_time: list[float] = []

    def record(result: dict[str, Any]) -> None:
        counts["ran"] += 1
        if result["ok"]:
            if result["kind"] == "train":
                train_time.append(result["wall_s"])
            if result["kind"] in long_kinds:
                long_time.append(result["wall_s"])
        else:
            counts["failed"] += 1
            counts["failures"].append({"id": result["id"], "kind": result["kind"],
                                       "error": result["error"]})
            log(f"[reproduce] FAILED {result['id']}: {result['error']}\n{result['traceback']}")
        elapsed = time.perf_counter() - start
        left = long_total - len(long_time) - sum(
            1 for f in counts["failures"] if f["kind"] in long_kinds)
        per_job = (sum(long_time) / len(long_time)) if long_time else math.nan
        eta = per_job * max(left, 0) / max(1, min(workers, len(todo)))
        log(f"[reproduce] {counts['ran'] + skipped}/{len(jobs)} done "
            f"({counts['ran']} ran, {skipped} skipped, {counts['failed']} failed) | "
            f"{result['id']} {result['wall_s']:.1f}s | elapsed {_eta(elapsed)}, ETA {_eta(eta)}")

    if workers <= 1:
        for task in tasks:
            record(run_job(task))
    else:
        context = multiprocessing.get_context("spawn")
        pool = context.Pool(processes=min(workers, len(tasks)))
        try:
            for result in pool.imap_unordered(run_job, tasks):
                record(result)
            pool.close()
        except BaseException:
            pool.terminate()   # runs stopped mid-round resume from their last checkpoint
            raise
        finally:
            pool.join()
    counts["train_wall_s"] = train_time
    counts["mean_train_wall_s"] = (sum(train_time) / len(train_time)) if train_time else None
    return counts


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    try:
        sizes, overrides, jobs = validate(args)
    except (ConfigError, PlanError) as exc:
        print(f"[reproduce] refused: {exc}", file=sys.stderr)
        return 2
    out = args.out.resolve()
    n_kind = {kind: sum(j.kind == kind for j in jobs) for kind in ("train", "floor", "critic")}
    print(f"[reproduce] {sizes.name} size: {n_kind['train']} training runs + "
          f"{n_kind['floor']} floor evaluations + {n_kind['critic']} target-critic runs into "
          f"{out}", flush=True)
    if args.dry_run:
        for job in jobs:
            print(f"  {job.kind:5s} {job.id}  [{', '.join(job.experiments)}]")
        return 0
    left_out = jobs_left_out(out, jobs)
    if left_out:
        print(f"[reproduce] note: {out}/manifest.json lists {left_out} jobs this invocation "
              "does not plan; they stay on disk, but the manifest and the report will cover "
              "only this invocation's jobs (run without --only to report them all)",
              file=sys.stderr, flush=True)
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    manifest_args = dict(argv=argv, sizes=sizes, methods=args.methods, experiments=args.only,
                         jobs=jobs, config_path=args.config, user_overrides=overrides,
                         started=started, code=code_state(out))
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_manifest(out, status="running", counts={}, **manifest_args)
    # SIGTERM (CI timeouts, `kill`) stops like Ctrl-C: workers ended, manifest says so.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        counts = execute(jobs, out, args.jobs, args.config,
                         log=lambda m: print(m, flush=True))
    except KeyboardInterrupt:
        write_manifest(out, status="interrupted", counts={}, **manifest_args)
        print("[reproduce] interrupted: finished runs are kept, stopped ones resume from their "
              "last checkpoint; run the same command again to continue", file=sys.stderr)
        return 130
    status = "complete" if counts["failed"] == 0 else "failed"
    write_manifest(out, status=status, counts=counts, **manifest_args)
    if not args.no_report:
        try:
            import report

            path = report.generate_report(out)
        except KeyboardInterrupt:   # every report file is written atomically: none is torn
            print("[reproduce] interrupted while writing the report; all runs are complete, "
                  "`scripts/feddpr report` writes it", file=sys.stderr)
            return 130
        print(f"[reproduce] report: {path}", flush=True)
    if counts["failed"]:
        print(f"[reproduce] {counts['failed']} job(s) failed: "
              + ", ".join(f["id"] for f in counts["failures"]), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
