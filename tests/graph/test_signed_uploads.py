"""Signed uploads over the graph: only a UAV's key uploads for it (issue 21, point 1).

Issue 21 saw a foreign node upload for UAV 2 every round with a correct checksum, accepted.
With a keyring the server takes an upload only when it is signed with that UAV's key over
the run, round, sample count and checksum it claims.
"""
import os

import numpy as np

from ros_testing import call_service, ros_node, wait_until

import feddpr_graph
from feddpr_graph import GraphOptions

from test_graph_training import GRAPH_S, HandStartedGraph, in_process_hash, small_config


def make_keys(directory, num_uavs):
    from feddpr_core.credentials import generate_keys, write_keys

    keys = generate_keys(num_uavs)
    write_keys(directory, keys)
    return keys


def test_a_launched_run_is_signed_by_default_and_ends_on_the_in_process_hash(tmp_path):
    """The launcher makes the run's keys (<out>/keys, owner-only) and gives each node its own."""
    cfg = small_config()
    options = GraphOptions(domain_id=int(os.environ["ROS_DOMAIN_ID"]), sim_with_agents=True)
    summary = feddpr_graph.run_graph(cfg, tmp_path / "graph", options, say=lambda m: None)
    assert summary["refused_uploads"] == []
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    assert "uploads must be signed" in (tmp_path / "graph/logs/fl_server.log").read_text()
    keys = sorted(p.name for p in (tmp_path / "graph/keys").iterdir())
    assert keys == ["server_keyring.json", "uav_1.key", "uav_2.key", "uav_3.key"]
    assert {(p.stat().st_mode & 0o777) for p in (tmp_path / "graph/keys").iterdir()} == {0o600}


def test_only_the_uavs_own_key_over_what_it_claims_is_accepted(tmp_path):
    from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
    from feddpr_core.model_transfer import chunk_message
    from feddpr_core.credentials import upload_signature
    from feddpr_core.hashing import param_checksum

    cfg = small_config(**{"env.num_uavs": 2, "fl.min_clients": 2})
    keys = make_keys(tmp_path / "keys", 2)
    graph = HandStartedGraph(cfg, tmp_path / "graph", keys_dir=tmp_path / "keys")
    graph.start("fl_server")
    try:
        with ros_node("foreign_uploader") as node:
            get = node.create_client(GetGlobalModel, "/feddpr/get_global_model")
            upload = node.create_client(UploadUpdate, "/feddpr/upload_update")
            wait_until(lambda: get.service_is_ready() and upload.service_is_ready(), GRAPH_S,
                       node.spin_once, "the server's services")

            def call(client, request):
                return call_service(node, client, request, GRAPH_S, resend_s=5.0)

            reply = call(get, GetGlobalModel.Request(uav_id=1, chunk_index=0))
            run_id = reply.run_id
            assert run_id == (tmp_path / "graph/run_id").read_text().strip()
            total = reply.model.num_parameters
            theta = np.zeros(total, np.float32)
            theta += np.float32(0.01)
            checksum = param_checksum(theta)

            def send(signature, uav_id=1, claimed_run=run_id, num_samples=20):
                request = UploadUpdate.Request(uav_id=uav_id, round=0, num_samples=num_samples,
                                               run_id=claimed_run, signature=signature)
                request.model = chunk_message(theta, 0, total, checksum)
                return call(upload, request)

            signed = upload_signature(keys[1], run_id, 1, 0, 20, checksum)
            refused = {
                "unsigned": send(""),
                "bad_signature": send(upload_signature(keys[2], run_id, 1, 0, 20, checksum)),
                "foreign_run": send(signed, claimed_run="0" * 16),
            }
            refused["bad_signature (inflated count)"] = send(signed, num_samples=40)
            for code, answer in refused.items():
                assert not answer.accepted and answer.reason.startswith(code.split()[0]), (
                    code, answer.reason)
            accepted = send(signed)
            assert accepted.accepted and accepted.complete, accepted.reason
    finally:
        graph.stop_all()
    log = graph.nodes["fl_server"].log_path.read_text()
    assert "refused upload of UAV 1: unsigned" in log
