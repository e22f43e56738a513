"""The agent node against a fake sim and a fake server, on this test run's own ROS_DOMAIN_ID."""
from contextlib import contextmanager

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


OURS, THEIRS = "0123456789abcdef", "fedcba9876543210"


@contextmanager
def agent_against_a_fake_server(serve, run_id=""):
    """Run one agent group from step 0 of episode 0 against ``serve(request) -> response``.

    Yields (group, spin, requests); the group's first model request goes to the fake server.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from feddpr_agents.agent_node import AgentNode, ClientGroup
    from feddpr_msgs.srv import GetGlobalModel

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        overrides = [Parameter("run_id", value=run_id)] if run_id else []
        agent = AgentNode(uav_id=1, context=context, parameter_overrides=overrides)
        group = ClientGroup([agent])
        executor.add_node(group.channel)
        with ros_node("fake_server") as server:
            requests = []

            def on_request(request, response):
                requests.append(request)
                return serve(request, response, group)

            server.create_service(GetGlobalModel, "/feddpr/get_global_model", on_request)

            def spin():
                executor.spin_once(timeout_sec=0.02)
                server.spin_once(0.02)

            obs = np.zeros((1, group.layout.obs_dim), np.float32)
            group.accept_observation((0, 0), (1,), False, np.zeros(1), obs)
            group.process()
            yield group, spin, requests
    finally:
        executor.shutdown()
        context.try_shutdown()


def model_reply(response, group, params, run_id=OURS):
    from feddpr_core.model_transfer import chunk_message
    from feddpr_core.hashing import param_checksum

    response.available, response.reason, response.round = True, "ok", 0
    response.total_rounds, response.run_id = 5, run_id
    response.model = chunk_message(params, 0, params.size, param_checksum(params),
                                   group.layout)
    return response


def test_a_non_finite_global_model_is_refused_and_the_round_sat_out():
    def serve(request, response, group):
        params = np.zeros(group.layout.total_size, np.float32)
        params[5] = np.nan
        return model_reply(response, group, params)

    with agent_against_a_fake_server(serve) as (group, spin, requests):
        wait_until(lambda: group.session.refused_round == 0, WAIT_S, spin, "the model's refusal")
        # it hovers through round 0 (the step-0 answer is all zeros) and trains nothing
        assert group.session.model_round == -1 and group.session.trainer.round_index == -1
        assert group.held_answer or group.actions_published == 1
        assert np.frombuffer(group.action_msg.acceleration, np.float32).tolist() == [0.0, 0.0]
        # and does not ask again for the refused round
        asked = len(requests)
        group.accept_observation((1, 0), (1,), False, np.zeros(1),
                                 np.zeros((1, group.layout.obs_dim), np.float32))
        group.process()
        for _ in range(10):
            spin()
        assert len(requests) == asked


def test_a_model_from_another_runs_server_is_not_trained_from():
    answered = []

    def serve(request, response, group):
        answered.append(request)
        params = np.full(group.layout.total_size, 0.01, np.float32)
        # a second server on the domain answers first; then the run's own
        return model_reply(response, group, params, THEIRS if len(answered) == 1 else OURS)

    with agent_against_a_fake_server(serve, run_id=OURS) as (group, spin, requests):
        wait_until(lambda: group.session.model_round == 0, WAIT_S, spin, "the run's own model")
        assert len(requests) == 2          # the foreign reply was asked again
        assert group.session.run.run_id == OURS
