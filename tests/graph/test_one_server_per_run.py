"""One run, one server: a second server on the domain can neither end a run nor feed it.

Probed in issue 21: a second server started on a completed run directory told the agents
"training is over" and the real run stalled; its finished round_status made the launcher
stop. Every node now follows one run id (the launcher names it) and ignores the statuses,
models and upload replies of any other.
"""
from ros_testing import ros_node, wait_until

import feddpr_graph

from test_graph_training import GRAPH_S, HandStartedGraph, options, small_config


def test_a_run_completes_on_its_hash_beside_a_server_of_a_finished_run(tmp_path):
    from feddpr_msgs.msg import RoundStatus
    from feddpr_server.trainer import run_training
    from feddpr_core import qos

    cfg = small_config(**{"fl.rounds": 8})   # long enough for every node to hear both
    finished = run_training(cfg, tmp_path / "finished", resume=False)
    # the stale server: up on the finished run, answering "finished" to every call
    stale = HandStartedGraph(cfg, tmp_path / "finished")
    stale.start("fl_server")
    try:
        with ros_node("watch_the_stale_server") as node:
            statuses = []
            node.create_subscription(RoundStatus, "/feddpr/round_status", statuses.append,
                                     qos.ROUND_STATUS)
            wait_until(lambda: any(s.finished for s in statuses), GRAPH_S, node.spin_once,
                       "the stale server's finished round_status")
        said = []
        summary = feddpr_graph.run_graph(cfg, tmp_path / "graph",
                                         options(sim_with_agents=True), say=said.append)
    finally:
        stale.stop_all()
    assert summary["complete"]
    assert summary["final_model_sha256"] == finished["final_model_sha256"]
    stale_id = (tmp_path / "finished" / "run_id").read_text().strip()
    ours = (tmp_path / "graph" / "run_id").read_text().strip()
    assert stale_id != ours
    # the stale server was heard (by the launcher, the sim or the agents: which ones
    # discovered it before the run ended is up to discovery) and ignored
    heard = "\n".join(said) + (tmp_path / "graph/logs/sim_with_agents.log").read_text()
    assert f"of another run (run id {stale_id}" in heard, heard[-3000:]
    assert f"this node follows {ours}" in heard or f"this run is {ours}" in heard
