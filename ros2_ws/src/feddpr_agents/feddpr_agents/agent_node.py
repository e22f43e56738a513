"""The agent node: one federated client (one UAV), a thin ROS adapter over ``ClientSession``.

Node ``agent`` in namespace ``/feddpr/uav_<j>`` (parameter ``uav_id`` = j):
  publishes   action   feddpr_msgs/UavAction  reliable: its presence tells the sim that UAV j
              has a live agent (the lockstep deadline applies to it); the actions themselves
              travel on the lockstep channel below
  calls       /feddpr/get_global_model, /feddpr/upload_update (the server's namespace is the
              parent of this node's)
The agents of one process (a ``ClientGroup``) share the lockstep channel, on the lead node:
  subscribes  /feddpr/fleet_observation  feddpr_msgs/FleetObservation  reliable, transient-local
  publishes   /feddpr/fleet_action       feddpr_msgs/FleetAction       reliable
one message each way per step for the whole process, instead of one per UAV (what a step
costs in rclpy is per message: docs/architecture.md, "The lockstep channel").

What a client does from round to round (fetch theta_global, answer every step, train, upload,
retry) is ``session.ClientSession``, a ROS-free state machine; this module hands it the
messages, replies and ticks and performs what it asks. Once the server answers that training
is over, the process exits 0.

``agents [--uav-ids 1,2,3]`` (default: every UAV) runs several agent nodes in one process
on one executor, their clients trained as one batched computation; each computes exactly
what it would alone.
"""

from __future__ import annotations

import os
import sys

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from feddpr_msgs.msg import FleetAction, FleetObservation, RoundStatus, UavAction
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_core import qos
from feddpr_core.config import ConfigError
from feddpr_core.credentials import CredentialError, load_uav_key
from feddpr_core.lean_wait import SubscriptionWaiter
from feddpr_core.model_chunks import DEFAULT_CHUNK_SIZE
from feddpr_core.model_transfer import chunk_message
from feddpr_core.ros_params import (NodeParameters, at_least,
                                    declare_experiment_parameters, declare_lockstep_spin,
                                    declare_run_id, end_run, end_run_on_write_error, float_array,
                                    log_at, run_node, without_qos_events)
from feddpr_sim.sim_messages import read_step_state

from .model_guard import default_max_change
from .session import (MODEL_SERVICE, SECTIONS, UPLOAD_SERVICE, Answer, Call, ClientSession,
                      EndOnWriteError, Forget, Log, Send, SessionOptions)

DEFAULT_NAMESPACE = "feddpr"
# "off": agent nodes without parameter services (ros2 param cannot reach them); the
# benchmark's anchor for what the services cost (scripts/bench.py).
PARAMETER_SERVICES_ENV = "FEDDPR_AGENT_PARAMETER_SERVICES"

# refused at start with a sentence and exit code 2 (run_node)
CONFIG_ERRORS = (ConfigError, CredentialError)


class AgentNode(Node):
    """One UAV's agent: its parameters and its action publisher.

    The federated client behind it is a ``ClientGroup`` (of one, or of every agent in the
    process), which also holds the process's lockstep channel.
    """

    def __init__(self, uav_id: int | None = None, **kwargs):
        overrides = kwargs.pop("parameter_overrides", [])
        if uav_id is not None:
            overrides.append(Parameter("uav_id", value=int(uav_id)))
        uav_id = uav_id or _uav_id_from_args()
        kwargs.setdefault("namespace", f"{DEFAULT_NAMESPACE}/uav_{uav_id}" if uav_id
                          else DEFAULT_NAMESPACE)
        services = os.environ.get(PARAMETER_SERVICES_ENV, "on")
        if services not in ("on", "off"):
            raise ConfigError(f"{PARAMETER_SERVICES_ENV}={services!r}: must be on or off")
        super().__init__("agent", parameter_overrides=overrides,
                         start_parameter_services=services == "on", **kwargs)
        self.cfg = declare_experiment_parameters(self, sections=SECTIONS)
        params = NodeParameters(self)
        j = self.cfg.env.num_uavs
        self.uav_id = int(params.declare(
            "uav_id", 0, "1-based UAV this agent flies (-p uav_id:=N)",
            lambda v: None if isinstance(v, int) and 1 <= v <= j else
            f"which UAV this agent flies: pass -p uav_id:=N with N in 1..{j} (got {v!r})",
            constraint=f"1 <= uav_id <= env.num_uavs ({j})"))
        self.chunk_size = int(params.declare(
            "chunk_size", DEFAULT_CHUNK_SIZE, "floats per model chunk on the services",
            at_least(1), constraint=">= 1"))
        self.retry_s = float(params.declare(
            "server_retry_s", 0.05, "s between retries while the server is unreachable",
            at_least(0.0, " s", strict=True), constraint="> 0 s"))
        self.call_timeout_s = float(params.declare(
            "server_timeout_s", 10.0, "s a service call may take before it is sent again "
            "(each resend of it waits twice as long, up to 8 times this)",
            at_least(0.0, " s", strict=True), constraint="> 0 s"))
        self.lockstep_spin_s = declare_lockstep_spin(params)
        self.run_id = declare_run_id(params)
        self.max_model_change = float(params.declare(
            "max_model_change", default_max_change(self.cfg.fl.learner),
            "largest ||theta_new - theta_last|| / max(||theta_last||, 1) of a global model "
            "this agent trains from; a model that moved more, or is not finite, is refused and "
            "the round sat out (model_guard.py; 1 for PPO, 10 for the target critic by default)",
            at_least(0.0, strict=True), constraint="> 0"))
        keys_dir = params.declare("keys_dir", "", "directory of the UAVs' upload keys, "
                                  "uav_<j>.key (scripts/feddpr keys); '' = unsigned uploads")
        self.state_dir = params.declare(
            "state_dir", "", "directory for the clients' start-of-round state, so that a "
            "restarted agent goes on exactly ('' = not kept)")
        # CredentialError (exit 2, with the file it wanted) before anything is trained
        self.upload_key = load_uav_key(keys_dir, self.uav_id) if keys_dir else None
        quiet = without_qos_events()
        self.action_pub = self.create_publisher(UavAction, "action", qos.COMMAND,
                                                **quiet["publisher"])
        self.group: ClientGroup | None = None
        self.spin_in_background = True   # parameter services only: off the lockstep thread


class ClientGroup:
    """The ROS side of the agent nodes of one process: their ``ClientSession`` (session.py).

    It holds the process's lockstep channel and server clients, hands the session each step,
    reply and tick, and performs what the session asks (answers, service calls, logs, the
    end of the run).
    """

    def __init__(self, nodes: list[AgentNode]):
        self.nodes = nodes
        lead = self.lead = nodes[0]
        self.cfg, self.chunk_size = lead.cfg, lead.chunk_size
        self.uav_ids = [n.uav_id for n in nodes]
        self.session = ClientSession(self.cfg, self.uav_ids, SessionOptions(
            run_id=lead.run_id, retry_s=lead.retry_s, call_timeout_s=lead.call_timeout_s,
            max_model_change=lead.max_model_change, state_dir=lead.state_dir,
            upload_keys={n.uav_id: n.upload_key for n in nodes}))
        self.layout = self.session.layout

        server_ns = (lead.get_namespace().rsplit("/", 1)[0] or "/").rstrip("/")
        # The process's lockstep channel, server calls and timer live on a hidden node of
        # their own, spun on the main thread; the agent nodes (their parameter services)
        # spin on a second thread (spin_nodes), so a wait between two lockstep steps does
        # not look at 6 services per agent. Measured with 10 agents: their services on the
        # lockstep executor made a round 26-30 % slower; here they cost nothing measurable.
        channel = self.channel = Node(f"_agents_{self.uav_ids[0]}", namespace=server_ns,
                                      context=lead.context, start_parameter_services=False)
        channel.group = self
        self.clients = {
            MODEL_SERVICE: channel.create_client(GetGlobalModel, f"{server_ns}/get_global_model",
                                                 qos_profile=qos.SERVICES),
            UPLOAD_SERVICE: channel.create_client(UploadUpdate, f"{server_ns}/upload_update",
                                                  qos_profile=qos.SERVICES)}
        self.futures: dict = {}        # Call -> the future of its request in flight
        channel.create_subscription(RoundStatus, f"{server_ns}/round_status",
                                    self.on_round_status, qos.ROUND_STATUS)
        quiet = without_qos_events()
        self.action_pub = channel.create_publisher(FleetAction, f"{server_ns}/fleet_action",
                                                   qos.COMMAND, **quiet["publisher"])
        # One message object for every step (publish copies it out): only the step's fields
        # change, which halves the Python cost of an answer.
        self.action_msg = FleetAction(uav_ids=list(self.uav_ids))
        self.action_msg.header.frame_id = "map"
        observations = channel.create_subscription(
            FleetObservation, f"{server_ns}/fleet_observation", self.on_fleet_observation,
            qos.LOCKSTEP_OBSERVATION, **quiet["subscription"])
        self.waiter = SubscriptionWaiter(channel, observations, lead.lockstep_spin_s)
        self.actions_published = 0
        self.held_answer = False       # the current step's answer waits for the sim's reader
        # sim_with_agents: the SimNode on this thread (add_colocated)
        self.colocated_sim = None
        for node in nodes:
            node.group = self
        channel.create_timer(lead.retry_s, self.on_timer)
        lead.get_logger().info(f"UAVs {self.uav_ids}: {self.cfg.method.name} clients, "
                               f"{self.layout.total_size} parameters each")

    @property
    def logger(self):
        return self.lead.get_logger()

    # ------------------------------------------------------------------ the session's inputs
    def on_fleet_observation(self, msg: FleetObservation) -> None:
        self.take_observation(msg)
        self.process()
        self.pump()

    def take_observation(self, msg: FleetObservation) -> None:
        ids = tuple(msg.uav_ids)
        obs = np.frombuffer(msg.observation, dtype=np.float32).reshape(len(ids), msg.obs_dim)
        state = read_step_state(msg) if self.session.wants_step_state else None
        self.session.take_fleet_observation(
            msg.run_id, msg.config_hash, (int(msg.episode), int(msg.step)), ids, bool(msg.done),
            np.frombuffer(msg.reward, dtype=np.float64), obs, state)
        self.perform()

    def accept_observation(self, key: tuple[int, int], ids: tuple, done: bool,
                           rewards: np.ndarray, obs: np.ndarray, state=None) -> None:
        """One step handed over by the sim composed with us (sim_with_agents)."""
        self.session.accept_observation(key, ids, done, rewards, obs, state)
        self.perform()

    def process(self) -> None:
        self.session.process()
        self.perform()

    def can_answer(self) -> bool:
        return self.session.can_answer()

    def pump(self) -> None:
        """After answering a step, take the next observations on ``fleet_observation`` directly.

        Take them (SubscriptionWaiter.pump) while no service call is pending, then hand back to
        the executor. Composed with the sim on one thread, the sim drives instead.
        """
        if self.colocated_sim is not None:
            self.colocated_sim.pump()
            return
        self.waiter.pump(self.on_taken, self.session.idle)

    def on_taken(self, msg: FleetObservation) -> None:
        self.take_observation(msg)
        self.process()

    def on_round_status(self, msg: RoundStatus) -> None:
        self.session.take_round_status(msg.run_id, msg.config)
        self.perform()

    def on_timer(self) -> None:
        self.send_held_answer()
        self.session.tick()
        self.perform()

    def on_call_done(self, call: Call, future) -> None:
        if self.futures.get(call) is not future or future.cancelled():
            return   # forgotten, or resent since
        del self.futures[call]
        if future.exception() is not None:
            self.session.call_failed(call)
        else:
            self.session.reply(call, future.result())
        self.perform()

    # ------------------------------------------------------------------ its effects
    def perform(self) -> None:
        """Do what the session asked, in order."""
        for effect in self.session.take_effects():
            if isinstance(effect, Answer):
                self.publish_actions(effect.episode, effect.step, effect.actions)
            elif isinstance(effect, Send):
                self.send_call(effect.call)
            elif isinstance(effect, Forget):
                self.forget_reply(effect.call)
            elif isinstance(effect, Log):
                log_at(self.logger, effect.level, effect.text)
            elif isinstance(effect, EndOnWriteError):
                end_run_on_write_error(self.lead, effect.what, effect.error)
            else:
                end_run(self.lead, effect.text, code=effect.code)

    def send_call(self, call: Call) -> None:
        if call not in self.session.calls:
            return      # dropped before it went out
        client = self.clients[call.service]
        if not client.service_is_ready():
            self.session.unreachable(call)
            return
        request = client.srv_type.Request(**call.fields)
        if call.upload is not None:
            upload = call.upload
            request.model = chunk_message(upload["params"], upload["chunk"], self.chunk_size,
                                          upload["checksum"], self.layout)
        future = self.futures[call] = client.call_async(request)
        future.add_done_callback(lambda f, call=call: self.on_call_done(call, f))

    def forget_reply(self, call: Call) -> None:
        future = self.futures.pop(call, None)
        if future is not None and not future.done():
            future.cancel()
            self.clients[call.service].remove_pending_request(future)

    def publish_actions(self, episode: int, step: int, actions: np.ndarray) -> None:
        msg = self.action_msg
        msg.episode, msg.step = episode, step
        msg.acceleration = float_array(actions, "f")
        self.held_answer = True
        self.send_held_answer()

    def publish_answer(self) -> None:
        self.action_msg.header.stamp = self.channel.get_clock().now().to_msg()
        self.action_pub.publish(self.action_msg)

    def send_held_answer(self) -> None:
        """Publish the step's answer once the sim's reader is matched.

        fleet_action is volatile: an answer published before discovery has matched the sim's
        subscription never reaches it, and the sim waits for it (at step 0 without a
        deadline). Seen once with 12 processes starting on 2 cores: the sim already saw the
        agent's ``action`` publisher, not yet its ``fleet_action`` one. Until then the timer
        retries.
        """
        if not self.held_answer:
            return
        if self.colocated_sim is not None:
            # composed with the sim: hand it over; publish only for other listeners
            self.held_answer = False
            self.actions_published += 1
            if self.action_pub.get_subscription_count() > 1:
                self.publish_answer()
            self.colocated_sim.accept_colocated(self.action_msg)
            return
        if self.action_pub.get_subscription_count() == 0:
            return
        self.held_answer = False
        self.publish_answer()
        self.actions_published += 1


def _uav_id_from_args() -> int | None:
    """Return the uav_id given as ``-p uav_id:=N`` on the command line.

    Used for the default namespace.
    """
    args = sys.argv
    for i, arg in enumerate(args):
        if arg.startswith("uav_id:="):
            try:
                return int(arg.split(":=", 1)[1])
            except ValueError:
                return None
    return None


def grouped(nodes: list[AgentNode]) -> list[Node]:
    """Return the agent nodes as one ClientGroup.

    The list is [its channel node (main thread), *the agent nodes (spun in the background:
    spin_in_background)].
    """
    group = ClientGroup(nodes)
    return [group.channel, *nodes]


def main(args=None) -> int:
    """``agent_node --ros-args -p uav_id:=3`` -- one client."""
    return run_node(lambda: grouped([AgentNode()]), "agent", args, errors=CONFIG_ERRORS)


def _uav_ids_option(argv: list[str], program: str) -> list[int] | None:
    """Return the ``--uav-ids 1,2,3`` option, removed from argv.

    It is [] when absent (every UAV of the configuration), None (after printing the usage)
    when malformed.
    """
    if "--uav-ids" not in argv:
        return []
    i = argv.index("--uav-ids")
    try:
        ids = [int(v) for v in argv[i + 1].split(",") if v]
    except (IndexError, ValueError):
        ids = []
    del argv[i:i + 2]
    if not ids:
        print(f"[{program}] usage: {program} [--uav-ids 1,2,3] [--namespace NS] [--ros-args ...]"
              " (default: every UAV, 1..env.num_uavs, in /feddpr)", file=sys.stderr)
        return None
    return ids


def _namespace_option(argv: list[str]) -> str:
    """Return the ``--namespace NS`` option (removed from argv) or the default, feddpr.

    A multi-node process cannot take ``-r __ns:=``, which would put all its nodes in one
    namespace: the graph's namespace NS gives the agents NS/uav_<j> and the sim NS.
    """
    if "--namespace" not in argv:
        return DEFAULT_NAMESPACE
    i = argv.index("--namespace")
    namespace = argv[i + 1].strip("/") if i + 1 < len(argv) else ""
    del argv[i:i + 2]
    return namespace or DEFAULT_NAMESPACE


def fleet_agents(ids: list[int], namespace: str = "feddpr") -> list[Node]:
    """Build the agent nodes of UAVs ``ids`` (empty: 1..env.num_uavs) as one ClientGroup.

    With ``ids`` empty, the first node's parameters say how many UAVs there are. Returns
    grouped()'s list: the group's channel node, then the agent nodes.
    """
    def agent(j: int) -> AgentNode:
        return AgentNode(uav_id=j, namespace=f"{namespace}/uav_{j}")

    if ids:
        return grouped([agent(j) for j in ids])
    first = agent(1)
    return grouped([first, *(agent(j) for j in range(2, first.cfg.env.num_uavs + 1))])


def main_fleet(args=None) -> int:
    """``agents [--uav-ids 1,2,3] [--ros-args ...]`` -- several clients, one batched trainer.

    The clients default to every UAV.
    """
    argv = list(sys.argv if args is None else args)
    ids = _uav_ids_option(argv, "agents")
    if ids is None:
        return 2
    namespace = _namespace_option(argv)
    return run_node(lambda: fleet_agents(ids, namespace), "agents", argv,
                    errors=CONFIG_ERRORS)


def main_sim_with_agents(args=None) -> int:
    """``sim_with_agents [--uav-ids 1,...,J] [--ros-args ...]`` -- sim and agents, one process.

    The sim node and the agent nodes of UAVs 1..J (default: every UAV) composed in one
    process (as in a ROS 2 component container), on one executor and thread. Same nodes,
    topics and numbers as in separate processes; the sim drives the step loop
    (SimNode.drive_colocated) and the lockstep messages between it and the agents are handed
    over directly, as rclcpp's intra-process delivery does, published on the topics while
    anyone else listens (docs/architecture.md, "Process layouts").
    """
    from feddpr_sim.sim_node import SimNode

    argv = list(sys.argv if args is None else args)
    ids = _uav_ids_option(argv, "sim_with_agents")
    if ids is None:
        return 2
    namespace = _namespace_option(argv)

    def make_nodes():
        sim = SimNode(namespace=namespace)
        agents = fleet_agents(ids, namespace)
        # One thread for all: the sim hands the group each step and takes its answer directly
        # (no thread hand-off, no GIL contention); the executor runs the rest (timers,
        # service replies) and restarts the sim's drive loop.
        sim.add_colocated(agents[0].group)     # agents[0]: the group's channel node
        return [sim, *agents]

    return run_node(make_nodes, "sim_with_agents", argv, errors=CONFIG_ERRORS)


if __name__ == "__main__":
    sys.exit(main())
