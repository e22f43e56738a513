"""Training through a Fast DDS discovery server (issue 21, point 6).

``--discovery-server`` makes every node a client of one server (``fastdds discovery``)
instead of finding the others by multicast: the way across networks without multicast.
"""
import os

import feddpr_graph
from feddpr_graph import GraphOptions

from test_graph_training import in_process_hash, small_config


def test_a_graph_run_through_a_local_discovery_server_ends_on_the_in_process_hash(tmp_path):
    cfg = small_config()
    options = GraphOptions(domain_id=int(os.environ["ROS_DOMAIN_ID"]), sim_with_agents=True,
                           discovery_server="local")
    summary = feddpr_graph.run_graph(cfg, tmp_path / "graph", options, say=lambda m: None)
    assert options.discovery_server.startswith("127.0.0.1:")
    assert [node.name for node in options.processes][0] == "discovery_server"
    assert all(not node.alive() for node in options.processes)
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    # The server ran for the whole run. Its clients do no multicast discovery: with
    # ROS_DISCOVERY_SERVER naming a port where no server listens, two nodes on this host
    # never see each other (measured), so this run was discovered through the server.
    server_log = (tmp_path / "graph/logs/discovery_server.log").read_text()
    assert "Server is running" in server_log, server_log
