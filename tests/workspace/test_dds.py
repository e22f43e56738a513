"""Live DDS between two processes on an isolated domain: a topic and a service."""
import hashlib
from pathlib import Path

import numpy as np
import pytest

from ros_testing import python_cmd, ros_node, started_process, wait_until

PEER = Path(__file__).with_name("dds_peer.py")
DISCOVERY_S = 30.0


@pytest.fixture(scope="module")
def peer(tmp_path_factory):
    log = tmp_path_factory.mktemp("dds") / "peer.log"
    with started_process(python_cmd(str(PEER)), log) as proc:
        yield proc
    assert proc.returncode is not None


def test_subscriber_receives_fleet_state_from_another_process(peer):
    from feddpr_msgs.msg import FleetState

    received = []
    with ros_node("dds_test_listener") as node:
        node.create_subscription(FleetState, "fleet_state", received.append, 10)
        wait_until(lambda: node.count_publishers("fleet_state") > 0, DISCOVERY_S,
                   node.spin_once, "the peer's fleet_state publisher")
        wait_until(lambda: len(received) >= 3, DISCOVERY_S, node.spin_once,
                   "3 FleetState messages")
        assert peer.poll() is None
        names = dict(node.get_topic_names_and_types())
        assert names["/fleet_state"] == ["feddpr_msgs/msg/FleetState"]
    steps = [m.step for m in received]
    assert steps == sorted(steps)
    assert received[0].episode == 3 and [u.uav_id for u in received[0].uavs] == [1, 2]


@pytest.mark.parametrize("num_floats", [1001, 130_001, 2_000_001],
                         ids=["4KB", "520KB-over-shm-segment", "8MB"])
def test_service_response_arrives_intact_across_processes(peer, num_floats):
    from feddpr_msgs.srv import GetGlobalModel

    with ros_node("dds_test_client") as node:
        client = node.create_client(GetGlobalModel, "get_global_model")
        wait_until(client.service_is_ready, DISCOVERY_S, node.spin_once, "get_global_model")
        future = client.call_async(GetGlobalModel.Request(uav_id=1,
                                                          chunk_index=(num_floats - 1) // 1000))
        wait_until(future.done, DISCOVERY_S, node.spin_once, "the service response")
        response = future.result()
        services = dict(node.get_service_names_and_types())
        assert services["/get_global_model"] == ["feddpr_msgs/srv/GetGlobalModel"]
    data = np.asarray(response.model.data, dtype=np.float32)
    assert response.round == 42 and data.size == num_floats
    np.testing.assert_array_equal(data, np.arange(num_floats, dtype=np.float32) * 0.5)
    assert hashlib.sha256(data.astype("<f4").tobytes()).hexdigest() == response.model.checksum
