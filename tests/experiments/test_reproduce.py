"""reproduce.py: input refused before anything starts, resume, and the --quick run end to end."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from feddpr_server.trainer import StopTraining, run_training
from feddpr_core.config import load_config

import feddpr_results
import reproduce

SCRIPT = Path(reproduce.__file__)


@pytest.mark.parametrize("args, expected", [
    (["--methods", "feddpr", "fedfoo"], ["method.name", "fedfoo", "fedavg", "fmarl"]),
    (["--set", "env.k_max=0"], ["env.k_max", ">= 1"]),
    (["--set", "env.kmax=3"], ["env.kmax", "env.k_max"]),
    (["--set", "method.mu_global_schedule=cosine"], ["mu_global_schedule", "variance_adaptive"]),
    (["--set", "env.k_max"], ["section.key=value"]),
    (["--set", "fl.seed=3"], ["fl.seed", "--seeds"]),
    (["--seeds", "0", "-1"], ["fl.seed", ">= 0"]),
    (["--seeds", "1", "1"], ["--seeds", "twice"]),
    (["--jobs", "0"], ["--jobs", ">= 1"]),
    (["--only", "fig9"], ["fig9", "fig3", "kmax"]),
    (["--config", "/nonexistent/x.yaml"], ["/nonexistent/x.yaml"]),
])
def test_bad_input_refused_before_anything_starts(tmp_path, capsys, args, expected):
    out = tmp_path / "results"
    assert reproduce.main(["--quick", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert "refused" in err
    for text in expected:
        assert text in err
    assert not out.exists()          # nothing was created, nothing ran


def test_malformed_config_file_refused(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env: [1, 2\n")
    assert reproduce.main(["--quick", "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_plan_deduplicates_shared_points():
    args = reproduce.parse_args(["--quick"])
    _, _, jobs = reproduce.validate(args)
    train = [j for j in jobs if j.kind == "train"]
    assert len({j.config_hash for j in train}) == len(train)
    base = next(j for j in train if j.attrs["method"] == "feddpr" and j.attrs["seed"] == 0
                and j.attrs["k_max"] == 10 and j.attrs["map_size_m"] == 300.0
                and j.attrs["alpha"] == 0.03 and j.attrs["variant"] == "paper")
    assert set(base.experiments) == {"fig3", "kmax", "mapsize", "ablation", "heterogeneity"}
    # 5 methods x 2 seeds (fig3) + 1 new K point + 1 new L point (x 5 x 2) + 3 variants x 2
    # + 2 new alphas x 2 methods x 2 seeds + the learner preset's 2 methods x 2 seeds
    # + the critic preset's FedDPR x 2 seeds
    assert len(train) == 10 + 10 + 10 + 6 + 8 + 4 + 2


def test_the_critic_presets_runs_fly_the_learner_floors_held_out_episodes():
    """The report pairs them with the learner preset's floors: the same world and episodes."""
    args = reproduce.parse_args(["--only", "critic", "learner", "floors"])
    _, _, jobs = reproduce.validate(args)
    critics = [j for j in jobs if j.kind == "train" and "critic" in j.experiments]
    assert [(j.attrs["method"], j.attrs["seed"]) for j in critics] == [
        ("feddpr", s) for s in range(5)]
    floors = [j for j in jobs if j.kind == "floor"]
    assert {j.attrs.get("preset") for j in floors} == {"learner"}   # none of their own
    floor_cfg = load_config(None, floors[0].overrides)
    for job in critics:
        cfg = load_config(None, job.overrides)
        assert cfg.fl.learner == "target_critic" and cfg.fl.rounds == 200
        assert cfg.env == floor_cfg.env
        assert (cfg.fl.eval_seed, cfg.fl.eval_episodes) == (floor_cfg.fl.eval_seed,
                                                            floor_cfg.fl.eval_episodes)


def test_the_learner_experiment_runs_the_preset_with_floors_on_its_own_layouts():
    args = reproduce.parse_args(["--quick", "--only", "learner", "floors"])
    _, _, jobs = reproduce.validate(args)
    train = [j for j in jobs if j.kind == "train"]
    floors = [j for j in jobs if j.kind == "floor"]
    assert {(j.attrs["method"], j.attrs["seed"]) for j in train} == {
        (m, s) for m in reproduce.LEARNER_METHODS for s in (0, 1)}
    for job in train:
        cfg = load_config(None, job.overrides)
        assert job.id.startswith(f"{job.attrs['method']}-learner-")
        assert (cfg.ppo.action_space, cfg.ppo.shield, cfg.ppo.optimizer) == (
            "velocity", "obstacles", "adam")
        assert cfg.env.num_uavs == 3             # the smoke size still wins over the preset
    assert {j.attrs["policy"] for j in floors} == set(reproduce.FLOOR_POLICIES)
    for floor in floors:
        assert floor.attrs["preset"] == "learner"
        # the floor is evaluated on exactly the learner runs' held-out layouts
        assert load_config(None, floor.overrides).fl.eval_episodes == cfg.fl.eval_episodes == 10


def test_only_floors_plans_the_floors_of_every_setting_and_nothing_else():
    _, _, everything = reproduce.validate(reproduce.parse_args(["--quick"]))
    _, _, floors_only = reproduce.validate(reproduce.parse_args(["--quick", "--only", "floors"]))
    assert {j.kind for j in floors_only} == {"floor"}
    floors_of_everything = [j.id for j in everything if j.kind == "floor"]
    assert sorted(j.id for j in floors_only) == sorted(floors_of_everything)


def test_interrupted_run_resumes(tmp_path, capsys):
    argv = ["--quick", "--only", "fig3", "--methods", "feddpr", "--seeds", "0",
            "--out", str(tmp_path / "res"), "--jobs", "1", "--no-report"]
    (job,) = reproduce.validate(reproduce.parse_args(argv))[2]
    cfg = load_config(None, job.overrides)

    def stop_after_round_1(progress):
        if progress.round == 1:
            raise StopTraining

    run_dir = job.run_dir(tmp_path / "res")
    run_training(cfg, run_dir, progress=stop_after_round_1)
    assert not feddpr_results.is_complete(run_dir)
    assert reproduce.main(argv) == 0
    assert "0 already complete (skipped), 1 to run" in capsys.readouterr().out
    resumed = feddpr_results.read_summary(run_dir)
    straight = run_training(cfg, tmp_path / "straight")
    assert resumed["complete"] and resumed["rounds_completed"] == cfg.fl.rounds
    assert resumed["final_model_sha256"] == straight["final_model_sha256"]


def test_quick_reproduction_end_to_end(tmp_path):
    out = tmp_path / "results"
    cmd = [sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--jobs", "2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["counts"]["failed"] == 0
    assert manifest["command"].startswith("scripts/feddpr reproduce --quick")
    assert manifest["git_commit"] and manifest["machine"]["cpu_count"] >= 1
    # which files were uncommitted, so a reader can tell code changes from doc edits
    assert isinstance(manifest["git_dirty_paths"], list)
    assert manifest["git_dirty"] == bool(manifest["git_dirty_paths"])
    assert manifest["sizes"]["name"] == "quick"
    jobs = manifest["jobs"]
    for job in jobs:
        run_dir = out / "runs" / job["id"]
        if job["kind"] == "train":
            assert feddpr_results.is_complete(run_dir), job["id"]
            assert (run_dir / "metrics.csv").exists()
        else:
            result = "critic.json" if job["kind"] == "critic" else "floor.json"
            assert json.loads((run_dir / result).read_text())["complete"], job["id"]
    for name in ("fig3_learning_curves", "fig3_eval_curves", "fig4_kmax", "fig4_kmax_eval",
                 "fig5_mapsize", "fig5_mapsize_eval", "ablations", "heterogeneity"):
        assert (out / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG", name
    for name in ("claims", "fig3_methods", "paired_tests", "kmax_sweep", "mapsize_sweep",
                 "ablations", "heterogeneity", "communication"):
        assert (out / "tables" / f"{name}.csv").stat().st_size > 0, name
    text = (out / "report.md").read_text()
    assert manifest["git_commit"] in text and "## Verdicts on the paper's claims" in text
    # the target critics of FedDPR, FedProx and FedAvg (2 seeds each), kmax_dash, the planner
    assert sorted(j["attrs"]["method"] for j in jobs if j["kind"] == "critic") == [
        "fedavg", "fedavg", "feddpr", "feddpr", "fedprox", "fedprox", "kmax_dash", "planner"]
    assert "| FedDPR − kmax_dash | unseen layouts | reward | 2 |" in text
    assert not list(out.rglob("*.tmp"))

    # the committed models and floors on their training layout and on unseen ones
    import generalisation
    assert generalisation.main(["--results", str(out), "--episodes", "2", "--jobs", "2",
                                "--out", str(tmp_path / "generalisation")]) == 0
    with open(tmp_path / "generalisation" / "table.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert {r["row"] for r in table} >= {"feddpr", "fmarl", "floor: densest_hover"}
    assert {r["layout"] for r in table} == {"fixed", "per_episode"}
    densest = {r["layout"]: float(r["ee"]) for r in table
               if r["row"] == "floor: densest_hover" and r["seed"] == "0"}
    assert densest["fixed"] != densest["per_episode"]      # another layout, another score
    assert "unseen layouts" in (tmp_path / "generalisation" / "table.md").read_text()

    summaries = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    second = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    assert f"{len(jobs)} jobs: {len(jobs)} already complete (skipped), 0 to run" in second.stdout
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")} == summaries


def test_the_results_directory_does_not_count_as_uncommitted_code(tmp_path):
    """A reproduction's own writes into results/ do not count as uncommitted code.

    It rewrites tracked files there (runs, report, manifest); the manifest's git_dirty is
    about the code that made them, so git status leaves it out.
    """
    inside = reproduce.REPO / "results"
    assert reproduce.excluded_pathspec(inside) == [":(exclude)results"]
    assert reproduce.excluded_pathspec(tmp_path) == []          # outside: git never sees it
    assert reproduce.excluded_pathspec(reproduce.REPO) == []     # the whole tree: exclude nothing
    probe = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                            *reproduce.excluded_pathspec(inside)],
                           cwd=reproduce.REPO, capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr   # git accepts the pathspec
    assert not any(line[3:].startswith("results/") for line in probe.stdout.splitlines())


def test_dirty_paths_survive_the_stripped_first_line():
    # _git() strips the output, which eats the first line's leading status blank
    lines = "M docs/a.md\n M scripts/b.py\nR  old.py -> new.py"
    assert reproduce.dirty_paths(lines) == ["docs/a.md", "scripts/b.py", "old.py -> new.py"]


def test_the_manifest_records_the_commit_the_jobs_started_from(tmp_path, monkeypatch):
    # a commit made while the jobs run (a doc edit, say) is not the code that ran them
    heads = iter(["a" * 40, "b" * 40])
    real_git = reproduce._git
    monkeypatch.setattr(reproduce, "_git", lambda *args: next(heads) if args == (
        "rev-parse", "HEAD") else real_git(*args))
    monkeypatch.setattr(reproduce, "execute", lambda *a, **kw: {
        "total": 1, "ran": 1, "skipped": 0, "failed": 0, "failures": [],
        "train_wall_s": [], "mean_train_wall_s": None})
    argv = ["--quick", "--only", "fig3", "--methods", "feddpr", "--seeds", "0",
            "--out", str(tmp_path), "--jobs", "1", "--no-report"]
    assert reproduce.main(argv) == 0
    assert json.loads((tmp_path / "manifest.json").read_text())["git_commit"] == "a" * 40


def test_a_partial_invocation_says_its_report_leaves_jobs_out(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(reproduce, "execute", lambda *a, **kw: {
        "total": 1, "ran": 1, "skipped": 0, "failed": 0, "failures": [],
        "train_wall_s": [], "mean_train_wall_s": None})
    argv = ["--quick", "--only", "fig3", "--methods", "feddpr", "--seeds", "0",
            "--out", str(tmp_path), "--jobs", "1", "--no-report"]
    (planned,) = reproduce.validate(reproduce.parse_args(argv))[2]
    (tmp_path / "manifest.json").write_text(json.dumps(
        {"jobs": [{"id": planned.id}, {"id": "floor-hover-x"}, {"id": "critic-feddpr-s0-x"}]}))
    assert reproduce.main(argv) == 0
    assert "lists 2 jobs this invocation does not plan" in capsys.readouterr().err
    assert reproduce.main(argv) == 0                # now the manifest is this invocation's
    assert "does not plan" not in capsys.readouterr().err
