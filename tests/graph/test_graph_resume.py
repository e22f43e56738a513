"""A graph run stopped (SIGTERM, a full disk) and started again ends on the uninterrupted hash.

Issue 21 resumed a graph run after SIGTERM or a full disk and it completed on another model
hash. The server resumes from its checkpoint; the sim now starts at the server's round's
first episode, and the agents at the client state that round started with
(feddpr_agents/client_state.py). A write that fails stops the node with exit 1 and a sentence;
every file is replaced atomically, so what is on disk stays a valid point to resume from.
"""
import errno
import os
import signal
import subprocess
import threading
import time
from contextlib import contextmanager

import pytest
from feddpr_server.metrics import rounds_recorded

from ros_testing import REPO, python_cmd

from test_graph_training import GRAPH_S, in_process_hash

ARGS = ["--uavs", "3", "--rounds", "40", "--set", "env.episode_steps=20",
        "--set", "fl.min_clients=3", "--set", "env.num_ues=30", "--set", "fl.eval_interval=2"]


def train(out_dir, log_path, stop_at_round=None) -> tuple[int, str]:
    """Run scripts/train.py over the graph; SIGTERM it once ``stop_at_round`` rounds closed.

    The server's files say when, not the launcher's progress lines: the launcher shows the
    rounds it sees, and one that discovers the server late (a loaded CI machine) first sees
    a round near the end, when 40 rounds of ~0.15 s are almost done.
    """
    cmd = python_cmd(str(REPO / "scripts" / "train.py"), *ARGS, "--out", str(out_dir),
                     "--domain-id", os.environ["ROS_DOMAIN_ID"])
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True,
                                cwd=REPO, start_new_session=True)
    done = threading.Event()

    def stop_after_the_round():
        while not done.is_set() and proc.poll() is None:
            if rounds_recorded(out_dir) >= stop_at_round:
                proc.send_signal(signal.SIGTERM)     # what `timeout` sends
                return
            time.sleep(0.005)

    watcher = threading.Thread(target=stop_after_the_round)
    if stop_at_round is not None:
        watcher.start()
    lines, deadline = [], time.monotonic() + 3 * GRAPH_S
    try:
        for line in proc.stdout:
            lines.append(line)
            assert time.monotonic() < deadline, "train.py ran too long:\n" + "".join(lines)
        return proc.wait(timeout=GRAPH_S), "".join(lines)
    finally:
        done.set()
        if watcher.is_alive():
            watcher.join()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_sigterm_then_the_same_command_ends_on_the_uninterrupted_hash(tmp_path):
    from feddpr_server.metrics import read_summary
    from feddpr_core.config import load_config

    out = tmp_path / "run"
    code, stopped = train(out, tmp_path / "first.log", stop_at_round=2)
    assert code != 0, stopped
    summary = read_summary(out / "summary.json")
    assert not summary["complete"], "SIGTERM came after the end of training"
    code, resumed = train(out, tmp_path / "second.log")
    assert code == 0, resumed
    summary = read_summary(out / "summary.json")
    assert summary["complete"]
    cfg = load_config(out / "config.yaml")
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc"), (
        stopped + resumed)


@contextmanager
def small_disk(mount_point, size="16m"):
    """Mount a tmpfs of ``size`` at mount_point (root only; skipped otherwise)."""
    mount_point.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                           str(mount_point)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {done.stderr.strip()}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=True)


def fill(directory) -> None:
    """Write into ``directory`` until its file system has not a page left."""
    with open(directory / "filler", "wb", buffering=0) as f:
        for block in (b"\0" * 65536, b"\0" * 4096, b"\0"):
            try:
                while True:
                    f.write(block)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc


def test_a_full_disk_stops_the_run_clearly_and_it_resumes_on_the_uninterrupted_hash(tmp_path):
    import feddpr_graph
    from feddpr_graph import GraphError
    from feddpr_server.metrics import read_summary

    from test_graph_training import options, small_config

    cfg = small_config(**{"fl.rounds": 20})
    with small_disk(tmp_path / "disk") as disk:
        out = disk / "run"
        out.mkdir()
        (out / "logs").symlink_to(tmp_path / "logs", target_is_directory=True)
        (tmp_path / "logs").mkdir()

        def fill_after_three_rounds():
            # rounds take ~0.1 s here: watch the metrics file, not the launcher's progress
            while not stop.is_set():
                if rounds_recorded(out) > 3:
                    return fill(disk)
                time.sleep(0.005)

        stop = threading.Event()
        filler = threading.Thread(target=fill_after_three_rounds)
        filler.start()
        try:
            with pytest.raises(GraphError) as stopped:
                feddpr_graph.run_graph(cfg, out, options(sim_with_agents=True),
                                       say=lambda line: None)
        finally:
            stop.set()
            filler.join()
        assert "exited (code 1)" in str(stopped.value), stopped.value
        assert "No space left on device. Free space" in str(stopped.value), stopped.value
        assert not read_summary(out / "summary.json")["complete"]
        assert not [p.name for p in out.rglob(".*") if p.is_file()], "half-written files left"

        (disk / "filler").unlink()
        summary = feddpr_graph.run_graph(cfg, out, options(sim_with_agents=True),
                                         say=lambda line: None)
    assert summary["complete"]
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
