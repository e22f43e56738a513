"""The agent node: one federated client (one UAV), a thin ROS adapter around ``LocalTrainer``.

Node ``agent`` in namespace ``/feddpr/uav_<j>`` (parameter ``uav_id`` = j):
  subscribes  state    feddpr_msgs/UavState   reliable, transient-local (the lockstep path)
  publishes   action   feddpr_msgs/UavAction  reliable
  calls       /feddpr/get_global_model, /feddpr/upload_update (the server's namespace is the
              parent of this node's)

Per episode e (round r = e // (I * E)): at step 0 the agent makes sure it holds theta_global(r)
(downloading it, in chunks, once the server has reached round r), then answers every state with
an action and feeds each reward to the trainer; when the episode is done it runs the local
update, and after the round's last episode it uploads (n_j, theta_j). All service calls are
asynchronous: while one is in flight, incoming states queue up. A lost server is retried
until it is back; an agent started mid-round rejoins at the next episode start.

``agents --uav-ids 1,2,3`` runs several agent nodes in one process on one executor; each node
computes exactly what it would alone.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from feddpr_msgs.msg import UavAction, UavState
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_sim.config import ConfigError
from feddpr_sim.hashing import param_checksum
from feddpr_sim.observation import ObservationLayout
from feddpr_sim.ros_params import declare_experiment_parameters, require, spin_nodes

from .client import LocalTrainer
from .model_transfer import DEFAULT_CHUNK_SIZE, ChunkAssembler, chunk_message
from .networks import build_layout

STATE_QOS = QoSProfile(depth=4, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ACTION_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
HOVER = np.zeros(2, dtype=np.float32)


class AgentNode(Node):
    def __init__(self, uav_id: int | None = None, **kwargs):
        overrides = kwargs.pop("parameter_overrides", [])
        if uav_id is not None:
            overrides.append(Parameter("uav_id", value=int(uav_id)))
        uav_id = uav_id or _uav_id_from_args()
        kwargs.setdefault("namespace", f"feddpr/uav_{uav_id}" if uav_id else "feddpr")
        super().__init__("agent", parameter_overrides=overrides, **kwargs)
        self.uav_id = int(self.declare_parameter("uav_id", 0).value)
        self.cfg = declare_experiment_parameters(self, sections=("env", "ppo", "fl", "method"))
        self.chunk_size = int(self.declare_parameter("chunk_size", DEFAULT_CHUNK_SIZE).value)
        self.retry_s = float(self.declare_parameter("server_retry_s", 0.05).value)
        self.call_timeout_s = float(self.declare_parameter("server_timeout_s", 10.0).value)
        require(1 <= self.uav_id <= self.cfg.env.num_uavs, "uav_id",
                f"must be in 1..env.num_uavs ({self.cfg.env.num_uavs}), got {self.uav_id}")
        require(self.chunk_size >= 1, "chunk_size", "must be >= 1 float")
        require(self.retry_s > 0 and self.call_timeout_s > 0, "server_timeout_s", "must be > 0")

        obs_dim = ObservationLayout(self.cfg.env).obs_dim
        self.layout = build_layout(obs_dim, self.cfg.ppo)
        self.trainer = LocalTrainer(self.cfg, self.layout, [self.uav_id - 1], self.cfg.fl.seed)
        self.episodes_per_round = self.cfg.fl.local_iterations * self.cfg.ppo.episodes_per_iteration

        base = self.get_namespace().rsplit("/", 1)[0] or "/"
        server_ns = base.rstrip("/")
        self.model_client = self.create_client(GetGlobalModel, f"{server_ns}/get_global_model")
        self.upload_client = self.create_client(UploadUpdate, f"{server_ns}/upload_update")
        self.action_pub = self.create_publisher(UavAction, "action", ACTION_QOS)
        self.create_subscription(UavState, "state", self.on_state, STATE_QOS)

        self.queue: deque[UavState] = deque()
        self.last_handled = (-1, -1)
        self.model_round = -1          # round of the global model the trainer started from
        self.recording = False         # this episode's transitions go to the trainer
        self.episodes_trained = 0      # episodes of the current round fed to the trainer
        self.pending_upload: dict | None = None
        self.last_upload: dict | None = None   # kept until a later round's model arrives
        self.call: dict | None = None  # the service call in flight
        self.finished = False
        self.download = ChunkAssembler(self.layout.total_size)
        self.wanted = {"round": 0, "chunk": 0}
        self.create_timer(self.retry_s, self.on_timer)
        self.get_logger().info(f"UAV {self.uav_id}: {self.cfg.method.name} client, "
                               f"{self.layout.total_size} parameters")

    # ------------------------------------------------------------------ states
    def on_state(self, msg: UavState) -> None:
        key = (int(msg.episode), int(msg.step))
        if key <= self.last_handled or msg.uav_id != self.uav_id:
            return  # a transient-local replay of a state already answered
        self.last_handled = key
        self.queue.append(msg)
        self.process()

    def process(self) -> None:
        while self.queue and self.call is None and not self.finished:
            if not self.answer_state(self.queue[0]):
                return
            self.queue.popleft()

    def answer_state(self, msg: UavState) -> bool:
        """Answer one state; False when it has to wait for a service call first."""
        episode, step = int(msg.episode), int(msg.step)
        target_round = episode // self.episodes_per_round
        if step == 0:
            if self.pending_upload is not None:
                self.send_upload_chunk()
                return False
            if self.model_round < target_round:
                self.start_download(target_round)
                return False
            self.recording = self.model_round == target_round
        elif self.recording:
            self.trainer.observe(np.array([msg.reward]), bool(msg.done))
        if msg.done:
            if self.recording:
                self.finish_episode(episode)
            self.recording = False
            return True
        action = self.trainer.act(np.asarray(msg.observation, np.float32)[None])[0] \
            if self.recording else HOVER  # joined mid-episode: hold position until the next one
        self.publish_action(episode, step, action)
        return True

    def finish_episode(self, episode: int) -> None:
        self.episodes_trained += 1
        if self.episodes_trained % self.cfg.ppo.episodes_per_iteration == 0:
            self.trainer.update()
        if episode % self.episodes_per_round == self.episodes_per_round - 1:
            params = self.trainer.local_params()[0]
            self.pending_upload = {"round": self.model_round, "params": params,
                                   "checksum": param_checksum(params), "chunk": 0,
                                   "num_samples": int(self.trainer.num_samples()[0])}
            self.send_upload_chunk()

    def publish_action(self, episode: int, step: int, action: np.ndarray) -> None:
        msg = UavAction(uav_id=self.uav_id, episode=episode, step=step)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "map"
        msg.acceleration = np.asarray(action, dtype=np.float32)
        self.action_pub.publish(msg)

    # ------------------------------------------------------------------ server calls
    def start_download(self, target_round: int) -> None:
        self.download.reset()
        self.wanted = {"round": target_round, "chunk": 0}
        self.request_model_chunk()

    def model_request(self):
        return GetGlobalModel.Request(uav_id=self.uav_id, chunk_index=self.wanted["chunk"],
                                      min_round=self.wanted["round"])

    def request_model_chunk(self) -> None:
        self.issue(self.model_client, self.model_request(), self.on_model_chunk, "download")

    def on_model_chunk(self, response) -> None:
        if not response.available:
            if response.reason.startswith("finished"):
                self.get_logger().info("the server says training is over")
                self.finished = True
            elif (self.last_upload is not None and response.round == self.last_upload["round"]
                  and not response.holds_upload):
                # A restarted server lost our accepted upload with its open round: resend it.
                self.get_logger().warning(f"server lost the upload of round {response.round}; "
                                          "sending it again")
                self.pending_upload = {**self.last_upload, "chunk": 0}
                self.send_upload_chunk()
            else:  # the server is still in an earlier round (or restarting): poll
                self.issue(self.model_client, self.model_request(), self.on_model_chunk,
                           "download", delay_s=self.retry_s)
            return
        vector, error = self.download.add(response.model, key=response.round)
        if error:
            self.get_logger().warning(f"download of round {response.round}: {error}; retrying")
            self.start_download(self.wanted["round"])
            return
        if vector is None:
            self.wanted["chunk"] = response.model.chunk_index + 1
            self.request_model_chunk()
            return
        self.trainer.start_round(int(response.round), vector, float(response.mu_global))
        self.model_round = int(response.round)
        self.episodes_trained = 0
        self.last_upload = None
        self.process()

    def send_upload_chunk(self) -> None:
        upload = self.pending_upload
        request = UploadUpdate.Request(uav_id=self.uav_id, round=upload["round"],
                                       num_samples=upload["num_samples"])
        request.model = chunk_message(upload["params"], upload["chunk"], self.chunk_size,
                                      upload["checksum"], self.layout)
        self.issue(self.upload_client, request, self.on_upload_reply, "upload")

    def on_upload_reply(self, response) -> None:
        upload = self.pending_upload
        if not response.accepted:
            # Refused for good (stale round, duplicate, ...): drop it, log why, carry on.
            self.get_logger().warning(f"upload of round {upload['round']} refused: "
                                      f"{response.reason}")
            self.pending_upload = None
        elif response.complete:
            self.last_upload, self.pending_upload = upload, None
        else:
            upload["chunk"] += 1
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
            self.get_logger().warning(f"{call['what']}: no reply in {self.call_timeout_s} s, "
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


def main(args=None) -> int:
    """``agent_node --ros-args -p uav_id:=3`` -- one client."""
    rclpy.init(args=args)
    try:
        node = AgentNode()
    except ConfigError as exc:
        print(f"[agent] {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    return spin_nodes([node])


def main_fleet(args=None) -> int:
    """``agents --uav-ids 1,2,3 [--ros-args ...]`` -- several clients on one executor."""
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
    rclpy.init(args=argv)
    try:
        nodes = [AgentNode(uav_id=j) for j in ids]
    except ConfigError as exc:
        print(f"[agents] {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    return spin_nodes(nodes)


if __name__ == "__main__":
    sys.exit(main())
