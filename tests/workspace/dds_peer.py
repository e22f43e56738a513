"""A second process on the DDS graph for tests: publishes FleetState, serves GetGlobalModel.

The served model has `chunk_index * 1000 + 1` float32 elements, so a test picks the response
size through the request; element i holds i * 0.5, the checksum is that vector's SHA-256.
"""
import hashlib
import sys

import numpy as np
import rclpy
from rclpy.node import Node

from feddpr_msgs.msg import FleetState, UavState
from feddpr_msgs.srv import GetGlobalModel


class Peer(Node):
    def __init__(self):
        super().__init__("dds_test_peer")
        self.publisher = self.create_publisher(FleetState, "fleet_state", 10)
        self.create_service(GetGlobalModel, "get_global_model", self.serve)
        self.step = 0
        self.create_timer(0.05, self.publish)

    def publish(self):
        msg = FleetState(episode=3, step=self.step, episode_steps=150, step_duration=1.0)
        msg.uavs = [UavState(uav_id=j, energy=168.0) for j in (1, 2)]
        self.publisher.publish(msg)
        self.step += 1

    def serve(self, request, response):
        data = np.arange(request.chunk_index * 1000 + 1, dtype=np.float32) * 0.5
        response.available = True
        response.round = 42
        response.model.num_parameters = data.size
        response.model.data = data
        response.model.checksum = hashlib.sha256(data.astype("<f4").tobytes()).hexdigest()
        return response


def main():
    rclpy.init(args=sys.argv)
    node = Peer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
