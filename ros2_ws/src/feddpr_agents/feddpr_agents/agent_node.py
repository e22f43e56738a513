"""The agent node: one federated client (one UAV), a thin ROS adapter around ``LocalTrainer``.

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

Per episode e (round r = e // (I * E)): at step 0 the agent makes sure it holds theta_global(r)
(downloading it, in chunks, once the server has reached round r), then answers every state with
an action and feeds each reward to the trainer; when the episode is done it runs the local
update, and after the round's last episode it uploads (n_j, theta_j). All service calls are
asynchronous: while one is in flight, incoming states queue up. A lost server is retried
until it is back; an agent started mid-round rejoins at the next episode start.

``agents --uav-ids 1,2,3`` runs several agent nodes in one process on one executor, their
clients trained as one batched computation; each computes exactly what it would alone.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from feddpr_msgs.msg import FleetAction, FleetObservation, UavAction
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_sim.hashing import param_checksum
from feddpr_sim.observation import ObservationLayout
from feddpr_sim.ros_params import (SubscriptionWaiter, declare_experiment_parameters,
                                   float_array, require, run_node, without_qos_events)

from .client import LocalTrainer
from .model_transfer import DEFAULT_CHUNK_SIZE, ChunkAssembler, chunk_message
from .networks import build_layout

STATE_QOS = QoSProfile(depth=4, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ACTION_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class AgentNode(Node):
    """One UAV's agent: its parameters and its action publisher. The federated client behind
    it is a ``ClientGroup`` (of one, or of every agent in the process), which also holds the
    process's lockstep channel."""

    def __init__(self, uav_id: int | None = None, **kwargs):
        overrides = kwargs.pop("parameter_overrides", [])
        if uav_id is not None:
            overrides.append(Parameter("uav_id", value=int(uav_id)))
        uav_id = uav_id or _uav_id_from_args()
        kwargs.setdefault("namespace", f"feddpr/uav_{uav_id}" if uav_id else "feddpr")
        super().__init__("agent", parameter_overrides=overrides, start_parameter_services=False, **kwargs)
        self.uav_id = int(self.declare_parameter("uav_id", 0).value)
        self.cfg = declare_experiment_parameters(self, sections=("env", "ppo", "fl", "method"))
        self.chunk_size = int(self.declare_parameter("chunk_size", DEFAULT_CHUNK_SIZE).value)
        self.retry_s = float(self.declare_parameter("server_retry_s", 0.05).value)
        self.lockstep_spin_s = float(self.declare_parameter("lockstep_spin_s", 0.0).value)
        self.call_timeout_s = float(self.declare_parameter("server_timeout_s", 10.0).value)
        require(1 <= self.uav_id <= self.cfg.env.num_uavs, "uav_id",
                f"must be in 1..env.num_uavs ({self.cfg.env.num_uavs}), got {self.uav_id}")
        require(self.chunk_size >= 1, "chunk_size", "must be >= 1 float")
        require(0.0 <= self.lockstep_spin_s <= 0.01, "lockstep_spin_s",
                "must be in [0, 0.01] s (0 = block at once)")
        require(self.retry_s > 0 and self.call_timeout_s > 0, "server_timeout_s", "must be > 0")
        quiet = without_qos_events()
        self.action_pub = self.create_publisher(UavAction, "action", ACTION_QOS,
                                                **quiet["publisher"])
        self.group: ClientGroup | None = None


class ClientGroup:
    """The federated clients of the agent nodes of one process, trained as one batched
    ``LocalTrainer``: a step is answered once every member's state for it has arrived, with
    one batched action; each episode ends in one batched update. Client j's numbers are
    bit-identical to training it alone, so a group changes speed, not results. Every member
    asks the server for its model (the server counts each client's copy, as in process), but
    only the first member's request carries the data (``shared_copy``); every member uploads
    its own model.
    """

    def __init__(self, nodes: list[AgentNode]):
        self.nodes = nodes
        lead = self.lead = nodes[0]
        self.cfg, self.retry_s, self.call_timeout_s = lead.cfg, lead.retry_s, lead.call_timeout_s
        self.chunk_size = lead.chunk_size
        self.uav_ids = [n.uav_id for n in nodes]
        obs_dim = ObservationLayout(self.cfg.env).obs_dim
        self.layout = build_layout(obs_dim, self.cfg.ppo)
        self.trainer = LocalTrainer(self.cfg, self.layout, [j - 1 for j in self.uav_ids],
                                    self.cfg.fl.seed)
        self.episodes_per_round = self.cfg.fl.local_iterations * self.cfg.ppo.episodes_per_iteration

        server_ns = (lead.get_namespace().rsplit("/", 1)[0] or "/").rstrip("/")
        self.model_client = lead.create_client(GetGlobalModel, f"{server_ns}/get_global_model")
        self.upload_client = lead.create_client(UploadUpdate, f"{server_ns}/upload_update")
        quiet = without_qos_events()
        self.action_pub = lead.create_publisher(FleetAction, f"{server_ns}/fleet_action",
                                                ACTION_QOS, **quiet["publisher"])
        # One message object for every step (publish copies it out): only the step's fields
        # change, which halves the Python cost of an answer.
        self.action_msg = FleetAction(uav_ids=list(self.uav_ids))
        self.action_msg.header.frame_id = "map"
        observations = lead.create_subscription(
            FleetObservation, f"{server_ns}/fleet_observation", self.on_fleet_observation,
            STATE_QOS, **quiet["subscription"])
        self.waiter = SubscriptionWaiter(lead, observations, lead.lockstep_spin_s)
        self.last_handled = (-1, -1)
        self.rows_for: dict[tuple, np.ndarray] = {}   # uav_ids of a message -> our rows in it
        # (episode, step) -> (done, rewards (C,), observations (C, obs_dim)) of every member
        self.pending: dict[tuple[int, int], tuple[bool, np.ndarray, np.ndarray]] = {}
        self.model_round = -1          # round of the global model the trainer started from
        self.recording = False         # this episode's transitions go to the trainer
        self.episodes_trained = 0      # episodes of the current round fed to the trainer
        self.uploads: deque[dict] = deque()          # member uploads still to send
        self.last_uploads: dict[int, dict] = {}      # kept until a later round's model arrives
        self.call: dict | None = None  # the one service call in flight
        self.finished = False
        self.download = ChunkAssembler(self.layout.total_size)
        self.wanted = {"round": 0, "chunk": 0, "member": 0}
        self.downloaded: list[np.ndarray] = []    # the process's one copy of theta_global(r)
        self.downloaded_from = (-1, "")           # its (round, checksum)
        for node in nodes:
            node.group = self
        lead.create_timer(self.retry_s, self.on_timer)
        lead.get_logger().info(f"UAVs {self.uav_ids}: {self.cfg.method.name} clients, "
                               f"{self.layout.total_size} parameters each")

    @property
    def logger(self):
        return self.lead.get_logger()

    # ------------------------------------------------------------------ states
    def on_fleet_observation(self, msg: FleetObservation) -> None:
        self.take_observation(msg)
        self.process()
        self.pump()

    def take_observation(self, msg: FleetObservation) -> None:
        key = (int(msg.episode), int(msg.step))
        if key <= self.last_handled:
            return  # a transient-local replay of a step already seen
        ids = tuple(msg.uav_ids)
        rows = self.rows_for.get(ids)
        if rows is None:
            missing = sorted(set(self.uav_ids) - set(ids))
            if missing:
                self.logger.warning(f"fleet observation without UAVs {missing}; ignored")
                return
            rows = self.rows_for[ids] = np.array([ids.index(j) for j in self.uav_ids])
        self.last_handled = key
        obs = np.frombuffer(msg.observation, dtype=np.float32).reshape(len(ids), msg.obs_dim)
        rewards = np.frombuffer(msg.reward, dtype=np.float64)
        self.pending[key] = (bool(msg.done), rewards[rows], obs[rows])

    def pump(self) -> None:
        """After answering a step, take the next observations on ``fleet_observation`` directly
        (SubscriptionWaiter.pump) while no service call is pending, then hand back to the
        executor."""
        self.waiter.pump(self.on_taken, lambda: self.call is None and not self.finished)

    def on_taken(self, msg: FleetObservation) -> None:
        self.take_observation(msg)
        self.process()

    def process(self) -> None:
        while self.pending and self.call is None and not self.finished:
            key = min(self.pending)
            if not self.answer(key, *self.pending[key]):
                return
            del self.pending[key]

    def answer(self, key: tuple[int, int], done: bool, rewards: np.ndarray,
               obs: np.ndarray) -> bool:
        """Answer one step of every member; False when it has to wait for a service call."""
        episode, step = key
        target_round = episode // self.episodes_per_round
        if step == 0:
            if self.uploads:
                self.send_upload_chunk()
                return False
            if self.model_round < target_round:
                self.start_download(target_round)
                return False
            self.recording = self.model_round == target_round
        elif self.recording:
            self.trainer.observe(rewards, done)
        if done:
            if self.recording:
                self.finish_episode(episode)
            self.recording = False
            return True
        if self.recording:
            actions = self.trainer.act(obs)
        else:  # joined mid-episode: hold position until the next episode starts
            actions = np.zeros((len(self.nodes), 2), dtype=np.float32)
        self.publish_actions(episode, step, actions)
        return True

    def publish_actions(self, episode: int, step: int, actions: np.ndarray) -> None:
        msg = self.action_msg
        msg.episode, msg.step = episode, step
        msg.header.stamp = self.lead.get_clock().now().to_msg()
        msg.acceleration = float_array(actions, "f")
        self.action_pub.publish(msg)

    def finish_episode(self, episode: int) -> None:
        self.episodes_trained += 1
        if self.episodes_trained % self.cfg.ppo.episodes_per_iteration == 0:
            self.trainer.update()
        if episode % self.episodes_per_round == self.episodes_per_round - 1:
            params, counts = self.trainer.local_params(), self.trainer.num_samples()
            for row, uav_id in enumerate(self.uav_ids):
                self.uploads.append({"uav_id": uav_id, "round": self.model_round,
                                     "params": params[row], "chunk": 0,
                                     "checksum": param_checksum(params[row]),
                                     "num_samples": int(counts[row])})
            self.send_upload_chunk()

    # ------------------------------------------------------------------ server calls
    def start_download(self, target_round: int) -> None:
        self.download.reset()
        self.downloaded = []
        self.downloaded_from = (-1, "")
        self.wanted = {"round": target_round, "chunk": 0, "member": 0}
        self.request_model_chunk()

    def model_request(self):
        return GetGlobalModel.Request(uav_id=self.uav_ids[self.wanted["member"]],
                                      chunk_index=self.wanted["chunk"],
                                      min_round=self.wanted["round"],
                                      shared_copy=bool(self.downloaded))

    def request_model_chunk(self, delay_s: float = 0.0) -> None:
        self.issue(self.model_client, self.model_request(), self.on_model_chunk, "download",
                   delay_s)

    def on_model_chunk(self, response) -> None:
        uav_id = self.uav_ids[self.wanted["member"]]
        if not response.available:
            lost = self.last_uploads.get(uav_id)
            if response.reason.startswith("finished"):
                self.logger.info("the server says training is over")
                self.finished = True
            elif lost is not None and response.round == lost["round"] and not response.holds_upload:
                # A restarted server lost this accepted upload with its open round: resend it.
                self.logger.warning(f"server lost UAV {uav_id}'s upload of round "
                                    f"{response.round}; sending it again")
                self.uploads.append({**lost, "chunk": 0})
                self.send_upload_chunk()
            else:  # the server is still in an earlier round (or restarting): poll
                self.request_model_chunk(delay_s=self.retry_s)
            return
        if self.downloaded:
            # Another member's copy: the server counts it and sends its checksum, no data.
            first_round, checksum = self.downloaded_from
            if response.round != first_round or response.model.checksum != checksum:
                self.logger.warning("members were offered different global models; "
                                    "downloading again")
                self.start_download(self.wanted["round"])
                return
        else:
            vector, error = self.download.add(response.model, key=(uav_id, response.round))
            if error:
                self.logger.warning(f"download of round {response.round}: {error}; retrying")
                self.start_download(self.wanted["round"])
                return
            if vector is None:
                self.wanted["chunk"] = response.model.chunk_index + 1
                self.request_model_chunk()
                return
            self.downloaded.append(vector.copy())
            self.downloaded_from = (response.round, response.model.checksum)
        if self.wanted["member"] + 1 < len(self.nodes):   # the next member's copy
            self.wanted.update(chunk=0, member=self.wanted["member"] + 1)
            self.request_model_chunk()
            return
        self.trainer.start_round(int(response.round), self.downloaded[0],
                                 float(response.mu_global))
        self.model_round = int(response.round)
        self.episodes_trained = 0
        self.last_uploads = {}
        self.process()

    def send_upload_chunk(self) -> None:
        upload = self.uploads[0]
        request = UploadUpdate.Request(uav_id=upload["uav_id"], round=upload["round"],
                                       num_samples=upload["num_samples"])
        request.model = chunk_message(upload["params"], upload["chunk"], self.chunk_size,
                                      upload["checksum"], self.layout)
        self.issue(self.upload_client, request, self.on_upload_reply, "upload")

    def on_upload_reply(self, response) -> None:
        upload = self.uploads[0]
        if not response.accepted:
            # Refused for good (stale round, duplicate, ...): drop it, log why, carry on.
            self.logger.warning(f"UAV {upload['uav_id']}'s upload of round {upload['round']} "
                                f"refused: {response.reason}")
            self.uploads.popleft()
        elif response.complete:
            self.last_uploads[upload["uav_id"]] = self.uploads.popleft()
        else:
            upload["chunk"] += 1
        if self.uploads:
            self.send_upload_chunk()
            return
        self.process()

    def issue(self, client, request, on_reply, what: str, delay_s: float = 0.0) -> None:
        """Call a service without blocking the executor; on_timer sends it after ``delay_s``
        and re-sends it while the server is unreachable."""
        self.call = {"client": client, "request": request, "on_reply": on_reply, "what": what,
                     "future": None, "sent_at": 0.0, "retry_at": time.monotonic() + delay_s}
        if delay_s == 0.0:
            self.send_call()

    def send_call(self) -> None:
        call = self.call
        if not call["client"].service_is_ready():
            call["retry_at"] = time.monotonic() + self.retry_s
            return
        future = call["client"].call_async(call["request"])
        call["future"], call["sent_at"] = future, time.monotonic()
        future.add_done_callback(lambda f, call=call: self.on_call_done(call, f))

    def on_call_done(self, call: dict, future) -> None:
        if self.call is not call or future.cancelled():
            return
        if future.exception() is not None:
            call["future"], call["retry_at"] = None, time.monotonic() + self.retry_s
            return
        self.call = None
        call["on_reply"](future.result())

    def on_timer(self) -> None:
        call = self.call
        if call is None:
            return
        now = time.monotonic()
        if call["future"] is None:
            if now >= call["retry_at"]:
                self.send_call()
        elif not call["future"].done() and now - call["sent_at"] > self.call_timeout_s:
            # The server vanished mid-call: forget the reply and ask again.
            self.logger.warning(f"{call['what']}: no reply in {self.call_timeout_s} s, "
                                      "retrying")
            call["future"].cancel()
            call["client"].remove_pending_request(call["future"])
            self.send_call()


def _uav_id_from_args() -> int | None:
    """The uav_id given as ``-p uav_id:=N`` on the command line, for the default namespace."""
    args = sys.argv
    for i, arg in enumerate(args):
        if arg.startswith("uav_id:="):
            try:
                return int(arg.split(":=", 1)[1])
            except ValueError:
                return None
    return None


def grouped(nodes: list[AgentNode]) -> list[AgentNode]:
    ClientGroup(nodes)
    return nodes


def main(args=None) -> int:
    """``agent_node --ros-args -p uav_id:=3`` -- one client."""
    return run_node(lambda: grouped([AgentNode()]), "agent", args)


def main_fleet(args=None) -> int:
    """``agents --uav-ids 1,2,3 [--ros-args ...]`` -- several clients, one batched trainer."""
    argv = list(sys.argv if args is None else args)
    ids: list[int] = []
    if "--uav-ids" in argv:
        i = argv.index("--uav-ids")
        try:
            ids = [int(v) for v in argv[i + 1].split(",") if v]
        except (IndexError, ValueError):
            ids = []
        del argv[i:i + 2]
    if not ids:
        print("[agents] usage: agents --uav-ids 1,2,3 [--ros-args ...]", file=sys.stderr)
        return 2
    return run_node(lambda: grouped([AgentNode(uav_id=j) for j in ids]), "agents", argv)


if __name__ == "__main__":
    sys.exit(main())
