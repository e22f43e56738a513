"""The agent node's lockstep answer, on this test run's own ROS_DOMAIN_ID."""
import numpy as np

from ros_testing import ros_node, wait_until

WAIT_S = 30.0


def test_an_answer_waits_for_the_sims_reader_then_reaches_it():
    """An answer waits for the sim's reader, then reaches it.

    fleet_action is volatile: an answer published before discovery has matched the sim's
    reader would be lost for good (the sim would wait for it forever at step 0). The agent
    holds it until a reader is matched, then its timer sends it.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from feddpr_agents.agent_node import AgentNode, ClientGroup
    from feddpr_msgs.msg import FleetAction

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        agent = AgentNode(uav_id=1, context=context)
        group = ClientGroup([agent])
        executor.add_node(group.channel)     # the group's channel, timer and publisher
        assert group.action_pub.get_subscription_count() == 0
        group.publish_actions(episode=0, step=5, actions=np.full((1, 2), 0.25, np.float32))
        assert group.held_answer and group.actions_published == 0

        with ros_node("fake_sim") as sim:
            answers = []
            sim.create_subscription(FleetAction, "/feddpr/fleet_action", answers.append,
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

            def spin():
                executor.spin_once(timeout_sec=0.02)
                sim.spin_once(0.02)

            wait_until(lambda: answers, WAIT_S, spin, "the held answer at the sim")
        assert not group.held_answer and group.actions_published == 1
        (answer,) = answers
        assert (answer.episode, answer.step, list(answer.uav_ids)) == (0, 5, [1])
        assert np.frombuffer(answer.acceleration, np.float32).tolist() == [0.25, 0.25]
    finally:
        executor.shutdown()
        context.try_shutdown()
