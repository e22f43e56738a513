"""Stopping the main job the ways a user or a supervisor does leaves no node running.

``scripts/feddpr train`` over the graph is stopped with SIGTERM (what ``timeout`` and
supervisors send) and with SIGKILL (nothing runs after it); in both cases every node process
the launcher started must end. Nodes are found by their command line, which names the run
directory's parameters file (unique to this test).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from ros_testing import REPO, processes_naming

ENDLESS = ["--uavs", "2", "--rounds", "100000", "--set", "env.episode_steps=10",
           "--set", "env.num_ues=20", "--set", "fl.eval_interval=100000"]


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.2)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_stopping_the_main_job_stops_every_node(tmp_path, sig):
    out = tmp_path / "run"
    log = tmp_path / "train.log"
    with open(log, "w") as fh:
        job = subprocess.Popen([sys.executable, str(REPO / "scripts" / "feddpr"), "train",
                                *ENDLESS, "--out", str(out),
                                "--domain-id", os.environ["ROS_DOMAIN_ID"]],
                               stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    marker = str(out / "graph_params.yaml")
    try:
        wait_for(lambda: "\nround " in log.read_text() or job.poll() is not None, 240,
                 "rounds of training")
        assert job.poll() is None, log.read_text()[-3000:]
        nodes = processes_naming(marker)
        assert len(nodes) == 2, nodes            # the server and sim_with_agents
        job.send_signal(sig)                     # the wrapper's own pid: it exec'd the job
        code = job.wait(timeout=60)
        if sig == signal.SIGTERM:
            assert code == 130, log.read_text()[-3000:]   # like Ctrl-C: resumable
            assert "is resumable" in log.read_text()
        wait_for(lambda: not processes_naming(marker), 30, f"the nodes {nodes} to end")
    finally:
        for pid in processes_naming(marker) + ([job.pid] if job.poll() is None else []):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
