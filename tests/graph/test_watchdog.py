"""The launcher fails a stuck graph instead of waiting for ever, and says where it stuck.

Issue 21 saw runs stall for ever (a frozen peer, a foreign action stream). A frozen server
(SIGSTOP) is the simplest stuck graph: no node exits, no round closes.
"""
import os
import signal
import time

import pytest

import feddpr_graph
from feddpr_graph import GraphError, GraphOptions

from test_graph_training import small_config


def test_a_frozen_server_fails_the_run_after_the_watchdog_naming_the_nodes(tmp_path):
    # So many rounds that the run cannot end before the launcher sees its first one, however
    # late the launcher discovers the server (CI once saw only the finished status).
    cfg = small_config(**{"env.num_uavs": 2, "fl.min_clients": 2, "fl.rounds": 100_000})
    options = GraphOptions(domain_id=int(os.environ["ROS_DOMAIN_ID"]), sim_with_agents=True,
                           watchdog_s=8.0)
    out = tmp_path / "run"
    frozen = {}

    def freeze_the_server_after_its_first_round(message: str) -> None:
        # run_graph says "round 1/50 ..." once the graph is up and a round has closed
        if message.startswith("round ") and "at" not in frozen:
            os.killpg(options.processes[0].proc.pid, signal.SIGSTOP)      # fl_server
            frozen["at"] = time.monotonic()

    with pytest.raises(GraphError) as error:
        feddpr_graph.run_graph(cfg, out, options, say=freeze_the_server_after_its_first_round)
    assert "at" in frozen, "the server was never frozen"
    took = time.monotonic() - frozen["at"]
    assert 8.0 <= took < 8.0 + 30.0                      # after the watchdog, not for ever
    message = str(error.value)
    assert "no round closed for 8 s" in message and "graph is stuck" in message
    assert "-- fl_server" in message and "-- sim_with_agents" in message
    assert all(not node.alive() for node in options.processes)   # nothing left running
