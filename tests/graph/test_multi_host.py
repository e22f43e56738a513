"""The graph across two hosts (network namespaces), over a link that loses packets.

The server runs on host a, the sim and the agents on host b, discovering each other by
unicast (ROS_STATIC_PEERS), over UDP only (shared memory would bypass the link), with
the lossy-link Fast DDS profile (1,400-byte datagrams). With 20 % of the packets lost each
way, training completes on the loopback run's model hash. Issue 21 measured that without
the profile no round completed at 5 % loss. An 8 s partition on a 10 Mbit/s link delays
training and keeps the hash too, and so does a run discovered through a Fast DDS
discovery server on host a (no multicast, no static peers) at 5 % loss.
"""
import time

import pytest

import feddpr_netns

from test_graph_training import in_process_hash, small_config

REASON = feddpr_netns.unavailable()


def two_uav_run(tmp_path):
    """Return the hosts' small configuration and its in-process (loopback) model hash."""
    cfg = small_config(**{"env.num_uavs": 2, "fl.min_clients": 2, "fl.rounds": 3,
                          "fl.eval_interval": 100})
    return cfg, in_process_hash(cfg, tmp_path / "in_process")


@pytest.mark.skipif(REASON is not None, reason=f"no namespaced hosts here: {REASON}")
def test_training_across_hosts_at_20_percent_loss_ends_on_the_loopback_hash(tmp_path):
    cfg, expected = two_uav_run(tmp_path)
    with feddpr_netns.HostPair(loss=0.2) as hosts:
        summary = feddpr_netns.train_across_hosts(hosts, cfg, tmp_path / "graph")
    assert summary["final_model_sha256"] == expected


@pytest.mark.skipif(REASON is not None, reason=f"no namespaced hosts here: {REASON}")
def test_a_partition_on_a_slow_link_delays_training_and_keeps_the_hash(tmp_path):
    cfg, expected = two_uav_run(tmp_path)
    cut = {}

    def partition_after_the_first_round(rounds_closed: int) -> None:
        if rounds_closed >= 1 and "at" not in cut:
            hosts.partition()
            cut["at"] = time.monotonic()
        elif "at" in cut and "healed" not in cut and time.monotonic() - cut["at"] >= 8.0:
            hosts.partition(cut=False)
            cut["healed"] = cut["rounds_during"] = rounds_closed

    with feddpr_netns.HostPair() as hosts:
        hosts.limit_rate("10mbit")           # a rate limit, the whole run long
        summary = feddpr_netns.train_across_hosts(hosts, cfg, tmp_path / "graph",
                                                  during=partition_after_the_first_round)
    assert "healed" in cut, "the run ended before the partition was healed"
    # nothing closed across the cut: the server needs both UAVs' uploads
    assert cut["rounds_during"] <= 2
    assert summary["final_model_sha256"] == expected


@pytest.mark.skipif(REASON is not None, reason=f"no namespaced hosts here: {REASON}")
def test_training_across_hosts_through_a_discovery_server_ends_on_the_loopback_hash(tmp_path):
    """No multicast and no static peers: every node is a client of the server on host a."""
    cfg, expected = two_uav_run(tmp_path)
    with feddpr_netns.HostPair(loss=0.05) as hosts:
        summary = feddpr_netns.train_across_hosts(hosts, cfg, tmp_path / "graph",
                                                  discovery_server=True)
    assert summary["final_model_sha256"] == expected
    server_log = (tmp_path / "graph" / "logs" / "discovery_server.log").read_text()
    assert "Server is running" in server_log and hosts.addresses["a"] in server_log, server_log
