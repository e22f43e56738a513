"""One run, one configuration: a node started with other parameters than the server's stops.

Probed in issue 21: an agent with ``ppo.learning_rate:=0.2`` or a sim with ``env.k_max:=2``
trained on silently to another hash. Now the server refuses the agent its model, every node
compares its configuration with the server's round_status, and a mismatched node exits 2
naming each key that differs.
"""
import time

import pytest

from ros_testing import wait_until

from test_graph_training import GRAPH_S, HandStartedGraph, small_config


@pytest.mark.parametrize("node, key, value, server_value", [
    ("uav_1", "ppo.learning_rate", "0.2", "0.02"),
    ("uav_mec_sim", "env.k_max", "2", "10"),
])
def test_a_node_started_with_another_configuration_exits_2_naming_the_key(
        tmp_path, node, key, value, server_value):
    cfg = small_config(**{"env.num_uavs": 2, "fl.min_clients": 2, "fl.rounds": 3})
    graph = HandStartedGraph(cfg, tmp_path / "graph")
    name = next(n for n in graph.nodes if n == node or n.startswith(node + "/"))
    graph.nodes[name].cmd += ["-p", f"{key}:={value}"]
    try:
        for started in graph.nodes:
            graph.start(started)
        process = graph.nodes[name]
        deadline = time.monotonic() + GRAPH_S
        wait_until(lambda: not process.alive(), GRAPH_S, lambda: time.sleep(0.1),
                   f"{name} to stop")
        assert time.monotonic() < deadline
        assert process.proc.returncode == 2, process.tail(20)
        log = process.log_path.read_text()
        assert f"{key}: {float(value) if '.' in value else int(value)!r} here, " \
               f"{float(server_value) if '.' in server_value else int(server_value)!r} " \
               "at the server" in log, log[-2000:]
        summary = tmp_path / "graph" / "summary.json"
        assert not summary.exists() or '"complete": true' not in summary.read_text()
    finally:
        graph.stop_all()
