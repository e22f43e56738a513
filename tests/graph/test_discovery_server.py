"""Training through a Fast DDS discovery server (issue 21, point 6).

``--discovery-server`` makes every node a client of one server (``fastdds discovery``)
instead of finding the others by multicast: the way across networks without multicast.

The run goes through scripts/train.py in a process of its own: Fast DDS reads
ROS_DISCOVERY_SERVER once per process, so the launcher's watcher would leave this test
process a client of a server that is gone, and no later graph test here would discover
anything (seen).
"""
import os
import subprocess

from ros_testing import REPO, python_cmd

from test_graph_training import GRAPH_S, in_process_hash


def test_a_graph_run_through_a_local_discovery_server_ends_on_the_in_process_hash(tmp_path):
    from feddpr_server.metrics import read_summary
    from feddpr_core.config import load_config

    out = tmp_path / "run"
    proc = subprocess.run(
        python_cmd(str(REPO / "scripts" / "train.py"), "--uavs", "3", "--rounds", "3",
                   "--set", "env.episode_steps=20", "--set", "fl.min_clients=3",
                   "--set", "env.num_ues=30", "--discovery-server", "--out", str(out),
                   "--domain-id", os.environ["ROS_DOMAIN_ID"]),
        cwd=REPO, capture_output=True, text=True, timeout=3 * GRAPH_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = read_summary(out / "summary.json")
    cfg = load_config(out / "config.yaml")
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    # The server ran for the whole run, on loopback. Its clients do no multicast discovery:
    # with ROS_DISCOVERY_SERVER naming a port where no server listens, two nodes on this
    # host never see each other (measured), so this run was discovered through the server.
    server_log = (out / "logs" / "discovery_server.log").read_text()
    assert "Server is running" in server_log and "127.0.0.1" in server_log, server_log
