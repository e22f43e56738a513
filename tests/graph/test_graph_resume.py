"""A graph run stopped with SIGTERM and started again ends where the uninterrupted run ends.

Issue 21 resumed a graph run after SIGTERM and it completed on another model hash. The
server resumes from its checkpoint; the sim now starts at the server's round's first episode,
and the agents at the client state that round started with (feddpr_agents/client_state.py).
"""
import os
import signal
import subprocess
import time

from ros_testing import REPO, python_cmd

from test_graph_training import GRAPH_S, in_process_hash

# Enough rounds that the stop lands mid-run however late the launcher sees the first one.
ARGS = ["--uavs", "3", "--rounds", "40", "--set", "env.episode_steps=20",
        "--set", "fl.min_clients=3", "--set", "env.num_ues=30", "--set", "fl.eval_interval=2"]


def train(out_dir, log_path, stop_at_round=None) -> tuple[int, str]:
    """Run scripts/train.py over the graph; SIGTERM it once it reports ``stop_at_round``.

    (or any later round: the launcher reports the rounds it sees, not necessarily each)
    """
    cmd = python_cmd(str(REPO / "scripts" / "train.py"), *ARGS, "--out", str(out_dir),
                     "--domain-id", os.environ["ROS_DOMAIN_ID"])
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True,
                                cwd=REPO, start_new_session=True)
    lines, deadline = [], time.monotonic() + 3 * GRAPH_S
    try:
        for line in proc.stdout:
            lines.append(line)
            reported = line.split("/", 1)[0].split()
            if (stop_at_round is not None and len(reported) == 2 and reported[0] == "round"
                    and int(reported[1]) >= stop_at_round and proc.poll() is None):
                proc.send_signal(signal.SIGTERM)     # what `timeout` sends
                stop_at_round = None
            assert time.monotonic() < deadline, "train.py ran too long:\n" + "".join(lines)
        return proc.wait(timeout=GRAPH_S), "".join(lines)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_sigterm_then_the_same_command_ends_on_the_uninterrupted_hash(tmp_path):
    from feddpr_server.metrics import read_summary
    from feddpr_sim.config import load_config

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
