"""The README's main command (scripts/feddpr train) and the set-up it does by itself."""
import importlib.machinery
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TINY = ["--uavs", "2", "--rounds", "2", "--set", "env.episode_steps=10",
        "--set", "env.num_ues=20"]


def train(*args, timeout=300):
    return subprocess.run([sys.executable, str(REPO / "scripts" / "train.py"), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


def bootstrap_module():
    loader = importlib.machinery.SourceFileLoader("feddpr_bootstrap",
                                                  str(REPO / "scripts" / "feddpr"))
    spec = importlib.util.spec_from_loader("feddpr_bootstrap", loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


@pytest.mark.parametrize("mode", ["--in-process", "graph"])
def test_main_job_leaves_a_complete_run_directory(tmp_path, mode):
    out = tmp_path / "run"
    args = [*TINY, "--out", str(out)] + ([mode] if mode != "graph" else [])
    proc = train(*args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in ("metrics.csv", "summary.json", "config.yaml", "checkpoint.npz",
                 "models/global.npz", "models/uav1.npz", "models/uav2.npz",
                 "learning_curves.png", "evaluation_curves.png"):
        assert (out / name).is_file(), name
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["method"] == "feddpr"
    assert f"results: {out}" in proc.stdout
    # the closing summary says what summary.json holds: final evaluation, size, model hash
    closing = proc.stdout.split(f"results: {out}")[1]
    final = summary["final_eval"]
    assert (f"EE {final['ee']:.3f} Kbit/J, AoI {final['aoi']:.2f} s, "
            f"reward {final['reward']:.1f}") in closing
    assert f"{summary['param_count']} parameters" in closing
    assert f"final model {summary['final_model_sha256'][:16]}" in closing
    if mode == "graph":
        assert (out / "logs" / "fl_server.log").is_file()
        # default: the sim and all agents in one process (layout (c))
        assert (out / "logs" / "sim_with_agents.log").is_file()


@pytest.mark.parametrize("args, key", [(["--method", "fedfoo"], "method.name"),
                                       (["--set", "env.k_max=0"], "env.k_max"),
                                       (["--set", "env.kmax=3"], "env.kmax")])
def test_bad_input_is_refused_before_anything_starts(tmp_path, args, key):
    out = tmp_path / "never"
    proc = train(*args, "--out", str(out), timeout=60)
    assert proc.returncode == 2 and key in proc.stderr
    assert not out.exists()


def test_setup_refuses_an_unsupported_platform_with_what_is_needed(monkeypatch):
    feddpr = bootstrap_module()
    monkeypatch.setattr(feddpr.platform, "machine", lambda: "riscv64")
    with pytest.raises(feddpr.SetupError, match="ROS 2 Jazzy"):
        feddpr.find_wheel_python()


@pytest.mark.skipif(Path("/opt/ros/jazzy").exists(), reason="a system ROS 2 is installed here")
def test_setup_uses_a_sourced_system_ros_only_when_rclpy_imports(monkeypatch):
    feddpr = bootstrap_module()
    monkeypatch.delenv("ROS_DISTRO", raising=False)
    assert feddpr.mode() == "wheels"
    # ROS_DISTRO alone is not enough: the venv's rclpy (on PATH here) does not count.
    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    assert feddpr.mode() == "wheels"


def test_second_setup_with_nothing_changed_does_no_work():
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "feddpr"), "setup"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "installing" not in proc.stdout and "building" not in proc.stdout, proc.stdout


def test_the_test_command_runs_two_workers_unless_the_caller_chose():
    parallel = bootstrap_module().parallel_args
    assert parallel([]) == ["-n", "2", "--dist", "loadfile"]
    assert parallel(["-k", "lint", "-q"]) == ["-n", "2", "--dist", "loadfile"]
    for chosen in (["-n", "0"], ["-n4"], ["--numprocesses=1"], ["--dist", "load"],
                   ["--dist=load"], ["-p", "no:xdist"], ["-pno:xdist"]):
        assert parallel(chosen) == [], chosen
