"""A run directory holds one run at a time, and an unwritable one is said in a sentence.

Issue 21: two graphs started with the same --out merged into one run with wrong byte counts,
and a read-only --out gave a raw traceback.
"""
import subprocess
import sys
import time
from pathlib import Path

from ros_testing import started_process

REPO = Path(__file__).resolve().parents[2]
SERVER = REPO / "ros2_ws" / "install" / "feddpr_server" / "lib" / "feddpr_server" / "server_node"
TINY = ["--uavs", "2", "--rounds", "2", "--set", "env.episode_steps=10",
        "--set", "env.num_ues=20"]


def train(*args):
    return subprocess.run([sys.executable, str(REPO / "scripts" / "train.py"), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=300)


def test_a_second_run_in_a_directory_in_use_is_refused(tmp_path):
    out = tmp_path / "run"
    server = [sys.executable, str(SERVER), "--ros-args", "-p", f"out_dir:={out}",
              "-p", "env.num_uavs:=2", "-p", "fl.min_clients:=2"]
    with started_process(server, tmp_path / "server.log") as proc:
        deadline = time.monotonic() + 60
        while not (out / "summary.json").exists():          # the server has opened the run
            assert proc.poll() is None and time.monotonic() < deadline, \
                (tmp_path / "server.log").read_text()
            time.sleep(0.1)
        second = train(*TINY, "--in-process", "--out", str(out))
        assert second.returncode == 2, second.stdout + second.stderr
        assert "is in use by another run" in second.stderr
        assert "Traceback" not in second.stderr
        assert proc.poll() is None                         # the first run is untouched
    # once the first is gone, the directory is free again
    again = train(*TINY, "--in-process", "--out", str(out), "--fresh")
    assert again.returncode == 0, again.stdout + again.stderr


def test_an_unwritable_run_directory_is_refused_in_a_sentence(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    proc = train(*TINY, "--in-process", "--out", str(blocker / "run"))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"cannot write the run directory {blocker / 'run'}" in proc.stderr
    assert "Traceback" not in proc.stderr
