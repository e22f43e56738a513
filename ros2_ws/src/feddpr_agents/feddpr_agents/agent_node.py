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
asynchronous (the members of a process upload together): while any is in flight, incoming
states queue up. A lost server is retried until it is back, and the uploads a restarted
server lost are sent again; an agent started mid-round rejoins at the next episode start.
Once the server answers that training is over, the process exits 0.

``agents [--uav-ids 1,2,3]`` (default: every UAV) runs several agent nodes in one process
on one executor, their clients trained as one batched computation; each computes exactly
what it would alone.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from feddpr_msgs.msg import FleetAction, FleetObservation, RoundStatus, UavAction
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_sim import qos
from feddpr_sim.config import ConfigError
from feddpr_sim.credentials import CredentialError, load_uav_key, upload_signature
from feddpr_sim.hashing import OBSERVATION_SECTIONS, config_hash, param_checksum
from feddpr_sim.observation import ObservationLayout
from feddpr_sim.run_identity import RunFollower
from feddpr_sim.ros_params import (NodeParameters, SubscriptionWaiter, at_least,
                                   check_server_config, declare_experiment_parameters,
                                   declare_lockstep_spin, declare_run_id,
                                   end_run, end_run_on_write_error, float_array, run_node,
                                   without_qos_events)

from .client import LocalTrainer
from .client_state import ClientStateStore
from .model_guard import DEFAULT_MAX_CHANGE, global_model_fault
from .model_transfer import DEFAULT_CHUNK_SIZE, ChunkAssembler, chunk_message
from .networks import build_layout
from .retry import reply_deadline_s

DEFAULT_NAMESPACE = "feddpr"
# The configuration sections an agent uses (all of them), checked against the server's.
SECTIONS = ("env", "ppo", "fl", "method")
# How long a client refused for its configuration waits for the server's round_status, which
# names the keys that differ, before it exits with the bare refusal.
REFUSAL_WAIT_S = 5.0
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
            "max_model_change", DEFAULT_MAX_CHANGE, "largest ||theta_new - theta_last|| / "
            "max(||theta_last||, 1) of a global model this agent trains from; a model that "
            "moved more, or is not finite, is refused and the round sat out (model_guard.py)",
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
    """The federated clients of the agent nodes of one process.

    They are trained as one batched ``LocalTrainer``: a step is answered once every member's
    state for it has arrived, with one batched action; each episode ends in one batched
    update. Client j's numbers are
    bit-identical to training it alone, so a group changes speed, not results. Every member
    asks the server for its model (the server counts each client's copy, as in process), but
    only the first member's request carries the data (``shared_copy``, the other members'
    requests go together once it has arrived); every member uploads its own model, all at
    once.
    """

    def __init__(self, nodes: list[AgentNode]):
        self.nodes = nodes
        lead = self.lead = nodes[0]
        self.cfg, self.retry_s, self.call_timeout_s = lead.cfg, lead.retry_s, lead.call_timeout_s
        self.chunk_size = lead.chunk_size
        self.uav_ids = [n.uav_id for n in nodes]
        self.upload_keys = {n.uav_id: n.upload_key for n in nodes}
        self.state_store = (ClientStateStore(lead.state_dir, self.uav_ids) if lead.state_dir
                            else None)
        # the run followed: the launcher's, else the first server heard (run_identity.py)
        self.run = RunFollower(lead.run_id)
        obs_dim = ObservationLayout(self.cfg.env).obs_dim
        self.layout = build_layout(obs_dim, self.cfg.ppo)
        self.trainer = LocalTrainer(self.cfg, self.layout, [j - 1 for j in self.uav_ids],
                                    self.cfg.fl.seed)
        self.episodes_per_round = (self.cfg.fl.local_iterations
                                   * self.cfg.ppo.episodes_per_iteration)

        server_ns = (lead.get_namespace().rsplit("/", 1)[0] or "/").rstrip("/")
        # The process's lockstep channel, server calls and timer live on a hidden node of
        # their own, spun on the main thread; the agent nodes (their parameter services)
        # spin on a second thread (spin_nodes), so a wait between two lockstep steps does
        # not look at 6 services per agent. Measured with 10 agents: their services on the
        # lockstep executor made a round 26-30 % slower; here they cost nothing measurable.
        channel = self.channel = Node(f"_agents_{self.uav_ids[0]}", namespace=server_ns,
                                      context=lead.context, start_parameter_services=False)
        channel.group = self
        self.model_client = channel.create_client(GetGlobalModel, f"{server_ns}/get_global_model",
                                                  qos_profile=qos.SERVICES)
        self.upload_client = channel.create_client(UploadUpdate, f"{server_ns}/upload_update",
                                                   qos_profile=qos.SERVICES)
        # One run, one configuration: the server refuses a model to a client configured
        # otherwise, and its round_status names the keys that differ.
        self.config_hash = config_hash(self.cfg)
        self.sim_config_hash = config_hash(self.cfg, OBSERVATION_SECTIONS)
        self.server_status = None
        self.said_sim_mismatch = False
        self.refused = None        # (reason, when): refused for our configuration, not yet said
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
        self.last_handled = (-1, -1)
        self.rows_for: dict[tuple, np.ndarray | None] = {}   # uav_ids of a message -> our rows
        # (episode, step) -> (done, rewards (C,), observations (C, obs_dim)) of every member
        self.pending: dict[tuple[int, int], tuple[bool, np.ndarray, np.ndarray]] = {}
        self.model_round = -1          # round of the global model the trainer started from
        self.last_global: np.ndarray | None = None   # that model (model_guard's reference)
        self.refused_round = -1        # a round whose global model was refused: sat out
        self.recording = False         # this episode's transitions go to the trainer
        self.episodes_trained = 0      # episodes of the current round fed to the trainer
        self.uploads: dict[int, dict] = {}           # uav_id -> its upload still to send
        self.last_uploads: dict[int, dict] = {}      # kept until a later round's model arrives
        # Service calls in flight: the members' uploads go together (each its chunks in order),
        # so do the members' shared copies once the first member's model has arrived.
        self.calls: list[ServiceCall] = []
        self.finished = False
        self.actions_published = 0
        self.held_answer = False       # the current step's answer waits for the sim's reader
        # sim_with_agents: the SimNode on this thread (add_colocated)
        self.colocated_sim = None
        self.download = ChunkAssembler(self.layout.total_size)
        self.wanted = {"round": 0, "chunk": 0}    # the first member's download, chunk by chunk
        self.downloaded: np.ndarray | None = None  # the process's one copy of theta_global(r)
        self.downloaded_from = (-1, "")           # its (round, checksum)
        self.mu_global = 0.0                      # its mu_global(r)
        self.copies_due: set[int] = set()         # members whose shared copy is still owed
        for node in nodes:
            node.group = self
        channel.create_timer(self.retry_s, self.on_timer)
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
        if self.run.contradicts(msg.run_id):
            self.say_foreign(msg.run_id, "fleet observations")
            return
        if msg.config_hash and msg.config_hash != self.sim_config_hash:
            if not self.said_sim_mismatch:
                self.said_sim_mismatch = True
                self.logger.warning(
                    f"ignoring fleet observations of a sim configured otherwise (env and fl "
                    f"{msg.config_hash[:12]}, ours {self.sim_config_hash[:12]})")
            return
        ids = tuple(msg.uav_ids)
        obs = np.frombuffer(msg.observation, dtype=np.float32).reshape(len(ids), msg.obs_dim)
        self.accept_observation((int(msg.episode), int(msg.step)), ids, bool(msg.done),
                                np.frombuffer(msg.reward, dtype=np.float64), obs)

    def accept_observation(self, key: tuple[int, int], ids: tuple, done: bool,
                           rewards: np.ndarray, obs: np.ndarray) -> None:
        """One step of the fleet, queued for process().

        Rewards (n,), observations (n, obs_dim) of UAVs ``ids``, from the topic or, composed
        with the sim, handed over directly.
        """
        if key <= self.last_handled:
            return  # a transient-local replay, or the topic's copy of a step handed over
        if ids not in self.rows_for:
            missing = sorted(set(self.uav_ids) - set(ids))
            if missing:
                self.logger.warning(f"fleet observation without UAVs {missing}; ignored")
                return
            rows = np.array([ids.index(j) for j in self.uav_ids])
            # every UAV of the message, in order (one group for the fleet): no row selection
            self.rows_for[ids] = None if rows.tolist() == list(range(len(ids))) else rows
        rows = self.rows_for[ids]
        self.last_handled = key
        if rows is not None:
            obs, rewards = obs[rows], rewards[rows]
        self.pending[key] = (done, rewards, obs)

    def pump(self) -> None:
        """After answering a step, take the next observations on ``fleet_observation`` directly.

        Take them (SubscriptionWaiter.pump) while no service call is pending, then hand back to
        the executor. Composed with the sim on one thread, the sim drives instead.
        """
        if self.colocated_sim is not None:
            self.colocated_sim.pump()
            return
        self.waiter.pump(self.on_taken, lambda: not self.calls and not self.finished)

    def can_answer(self) -> bool:
        """Answer whether a step is queued and nothing (a service call) holds it back."""
        return bool(self.pending) and not self.calls and not self.finished

    def on_taken(self, msg: FleetObservation) -> None:
        self.take_observation(msg)
        self.process()

    def process(self) -> None:
        while self.pending and not self.calls and not self.finished:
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
                self.send_uploads()
                return False
            if self.model_round < target_round and self.refused_round != target_round:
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

    def finish_episode(self, episode: int) -> None:
        self.episodes_trained += 1
        if self.episodes_trained % self.cfg.ppo.episodes_per_iteration == 0:
            self.trainer.update()
        if episode % self.episodes_per_round == self.episodes_per_round - 1:
            params, counts = self.trainer.local_params(), self.trainer.num_samples()
            if self.state_store is not None:   # nothing changes it before the next round
                if not self.save_state(self.model_round + 1):
                    return
            for row, uav_id in enumerate(self.uav_ids):
                checksum, samples = param_checksum(params[row]), int(counts[row])
                key = self.upload_keys[uav_id]
                signature = "" if key is None else upload_signature(
                    key, self.run.run_id, uav_id, self.model_round, samples, checksum)
                self.uploads[uav_id] = {"uav_id": uav_id, "round": self.model_round,
                                        "params": params[row], "chunk": 0,
                                        "checksum": checksum, "num_samples": samples,
                                        "run_id": self.run.run_id, "signature": signature}
            self.send_uploads()

    # ------------------------------------------------------------------ server calls
    def say_foreign(self, run_id: str, what: str) -> None:
        line = self.run.refusal(run_id, what)
        if line:
            self.logger.warning(line)

    def on_round_status(self, msg) -> None:
        if not self.run.follows(msg.run_id):
            self.say_foreign(msg.run_id, "round_status")
            return
        self.server_status = msg
        if self.finished and self.refused is None:
            return
        if not check_server_config(self.lead, self.cfg, msg, SECTIONS):   # names the keys
            self.finished, self.refused = True, None
            self.drop_calls("download")
        elif self.refused is not None:
            self.say_refusal()

    def refuse_configuration(self, reason: str) -> None:
        """Stop: the server refused our configuration; name the keys its round_status gives.

        The refusal can arrive before the server's round_status (which has the keys): it is
        then said when the status comes, or after REFUSAL_WAIT_S without it.
        """
        self.finished = True
        self.drop_calls("download")
        self.refused = (reason, time.monotonic())
        if self.server_status is not None:
            self.on_round_status(self.server_status)

    def say_refusal(self) -> None:
        reason, _ = self.refused
        self.refused = None
        end_run(self.lead, f"UAVs {self.uav_ids}: {reason}", code=2)

    def start_download(self, target_round: int) -> None:
        self.drop_calls("download")
        self.download.reset()
        self.downloaded = None
        self.downloaded_from = (-1, "")
        self.copies_due = set()
        self.wanted = {"round": target_round, "chunk": 0}
        self.request_model_chunk()

    def request_model_chunk(self, delay_s: float = 0.0) -> None:
        """Request the first member's download, one chunk at a time."""
        request = GetGlobalModel.Request(uav_id=self.uav_ids[0],
                                         chunk_index=self.wanted["chunk"],
                                         min_round=self.wanted["round"], shared_copy=False,
                                         config_hash=self.config_hash)
        self.issue(self.model_client, request, self.on_model_chunk, "download", delay_s)

    def request_shared_copy(self, uav_id: int, delay_s: float = 0.0) -> None:
        """Another member's copy: the server counts it and sends its checksum, no data."""
        request = GetGlobalModel.Request(uav_id=uav_id, chunk_index=0,
                                         min_round=self.wanted["round"], shared_copy=True,
                                         config_hash=self.config_hash)
        self.issue(self.model_client, request,
                   lambda response, uav_id=uav_id: self.on_shared_copy(uav_id, response),
                   "download", delay_s)

    def model_unavailable(self, uav_id: int, response) -> bool:
        """Handle a reply without a model (True) or say there is one (False)."""
        if not self.run.follows(response.run_id):
            # another run's server answered (a second server on the domain): ask again
            self.say_foreign(response.run_id, "model replies")
            self.ask_again(uav_id)
            return True
        if response.config_hash and response.config_hash != self.config_hash:
            # the server's own hash says it (its reply's reason is config_mismatch too)
            self.refuse_configuration(f"config_mismatch: the server runs configuration "
                                      f"{response.config_hash[:12]}, these UAVs "
                                      f"{self.config_hash[:12]}")
            return True
        if response.available:
            return False
        lost = self.last_uploads.get(uav_id)
        if response.reason.startswith("finished"):
            self.finished = True
            self.drop_calls("download")
            end_run(self.lead, f"UAVs {self.uav_ids}: the server says training is over")
        elif lost is not None and response.round == lost["round"] and not response.holds_upload:
            # A restarted server lost the accepted uploads of its open round (it checkpoints
            # after aggregating): resend every member's; the download starts over after them.
            resend = {uid: {**up, "chunk": 0, "in_flight": False}
                      for uid, up in self.last_uploads.items()
                      if up["round"] == response.round and uid not in self.uploads}
            self.logger.warning(f"server lost the uploads of round {response.round}; sending "
                                f"UAVs {sorted(resend)}'s again")
            self.drop_calls("download")
            self.uploads.update(resend)
            self.send_uploads()
        else:
            self.ask_again(uav_id)  # the server is still in an earlier round (or restarting)
        return True

    def ask_again(self, uav_id: int) -> None:
        """Ask again for UAV ``uav_id``'s model after ``retry_s``: its chunk, or its copy."""
        if uav_id == self.uav_ids[0] and self.downloaded is None:
            self.request_model_chunk(delay_s=self.retry_s)
        else:
            self.request_shared_copy(uav_id, delay_s=self.retry_s)

    def on_model_chunk(self, response) -> None:
        if self.model_unavailable(self.uav_ids[0], response):
            return
        vector, error = self.download.add(response.model, key=(self.uav_ids[0], response.round))
        if error:
            self.logger.warning(f"download of round {response.round}: {error}; retrying")
            self.start_download(self.wanted["round"])
            return
        if vector is None:
            self.wanted["chunk"] = response.model.chunk_index + 1
            self.request_model_chunk()
            return
        fault = global_model_fault(vector, self.last_global, self.lead.max_model_change)
        if fault:
            # Trained from, it would give NaN actions or a wrecked policy: hover through the
            # round instead (the server closes it without us, at its deadline) and take the
            # next round's model.
            self.refused_round = int(response.round)
            self.logger.error(f"UAVs {self.uav_ids}: global model of round {response.round} "
                              f"refused: {fault}; sitting the round out")
            self.process()
            return
        self.downloaded = vector.copy()
        self.downloaded_from = (int(response.round), response.model.checksum)
        self.mu_global = float(response.mu_global)
        self.copies_due = set(self.uav_ids[1:])
        for uav_id in self.uav_ids[1:]:
            self.request_shared_copy(uav_id)
        self.maybe_start_round()

    def on_shared_copy(self, uav_id: int, response) -> None:
        if self.model_unavailable(uav_id, response):
            return
        if (int(response.round), response.model.checksum) != self.downloaded_from:
            self.logger.warning("members were offered different global models; "
                                "downloading again")
            self.start_download(self.wanted["round"])
            return
        self.copies_due.discard(uav_id)
        self.maybe_start_round()

    def maybe_start_round(self) -> None:
        if self.copies_due or self.downloaded is None:
            return
        round_index = self.downloaded_from[0]
        if self.state_store is not None:
            saved = self.state_store.load(self.run.run_id, round_index)
            if saved is not None:       # a restart: go on from where this round started
                self.trainer.load_state_dict(saved)
            elif not self.save_state(round_index):
                return
        self.trainer.start_round(round_index, self.downloaded, self.mu_global)
        self.last_global = self.downloaded
        self.model_round = round_index
        self.episodes_trained = 0
        self.last_uploads = {}
        self.downloaded = None          # the trainer holds it now
        self.process()

    def save_state(self, round_index: int) -> bool:
        """Keep the clients' state for ``round_index``; on a full disk stop (exit 1)."""
        try:
            self.state_store.save(self.run.run_id, round_index, self.trainer.state_dict())
            return True
        except OSError as exc:
            self.finished = True
            self.drop_calls("download")
            where = self.state_store.directory
            end_run_on_write_error(self.lead, f"the clients' state in {where}", exc)
            return False

    def send_uploads(self) -> None:
        """Send every member's upload that is not under way, all at once."""
        for upload in self.uploads.values():
            if not upload.get("in_flight"):
                self.send_upload_chunk(upload)

    def send_upload_chunk(self, upload: dict, delay_s: float = 0.0) -> None:
        request = UploadUpdate.Request(uav_id=upload["uav_id"], round=upload["round"],
                                       num_samples=upload["num_samples"],
                                       run_id=upload["run_id"], signature=upload["signature"],
                                       config_hash=self.config_hash)
        request.model = chunk_message(upload["params"], upload["chunk"], self.chunk_size,
                                      upload["checksum"], self.layout)
        upload["in_flight"] = True
        self.issue(self.upload_client, request,
                   lambda response, upload=upload: self.on_upload_reply(upload, response),
                   "upload", delay_s)

    def on_upload_reply(self, upload: dict, response) -> None:
        upload["in_flight"] = False
        uav_id = upload["uav_id"]
        if self.uploads.get(uav_id) is not upload:
            return  # superseded (resent after a server restart)
        if self.run.contradicts(response.run_id):
            # another run's server answered first (its refusal is not ours): send again
            self.say_foreign(response.run_id, "upload replies")
            self.send_upload_chunk(upload, delay_s=self.retry_s)
            return
        if not response.accepted:
            # Refused for good (stale round, duplicate, ...): drop it, log why, carry on.
            self.logger.warning(f"UAV {uav_id}'s upload of round {upload['round']} "
                                f"refused: {response.reason}")
            del self.uploads[uav_id]
        elif response.complete:
            self.last_uploads[uav_id] = self.uploads.pop(uav_id)
        else:
            upload["chunk"] += 1
            self.send_upload_chunk(upload)
            return
        if not self.calls:
            self.process()

    def issue(self, client, request, on_reply, what: str, delay_s: float = 0.0) -> None:
        """Call a service without blocking the executor.

        on_timer sends it after ``delay_s`` and re-sends it while the server is unreachable.
        """
        call = ServiceCall(client, request, on_reply, what, retry_at=time.monotonic() + delay_s)
        self.calls.append(call)
        if delay_s == 0.0:
            self.send_call(call)

    def drop_calls(self, what: str) -> None:
        """Forget the calls of one kind in flight (their replies are ignored)."""
        for call in [c for c in self.calls if c.what == what]:
            self.calls.remove(call)
            call.forget_reply()

    def send_call(self, call: "ServiceCall") -> None:
        if not call.client.service_is_ready():
            call.retry_at = time.monotonic() + self.retry_s
            return
        future = call.client.call_async(call.request)
        call.future, call.sent_at = future, time.monotonic()
        future.add_done_callback(lambda f, call=call: self.on_call_done(call, f))

    def on_call_done(self, call: "ServiceCall", future) -> None:
        if call not in self.calls or future is not call.future or future.cancelled():
            return
        if future.exception() is not None:
            call.future, call.retry_at = None, time.monotonic() + self.retry_s
            return
        self.calls.remove(call)
        call.on_reply(future.result())

    def on_timer(self) -> None:
        self.send_held_answer()
        now = time.monotonic()
        if self.refused is not None and now - self.refused[1] > REFUSAL_WAIT_S:
            self.say_refusal()          # no round_status came to name the keys
        for call in list(self.calls):
            if call.future is None:
                if now >= call.retry_at:
                    self.send_call(call)
            elif not call.future.done() and \
                    now - call.sent_at > reply_deadline_s(self.call_timeout_s, call.attempts):
                # The server vanished mid-call, or its reply is slow: ask again, and give the
                # next reply more time (retry.py).
                waited = reply_deadline_s(self.call_timeout_s, call.attempts)
                call.attempts += 1
                self.logger.warning(
                    f"{call.what}: no reply in {waited:g} s; sending it again (attempt "
                    f"{call.attempts + 1}, waiting up to "
                    f"{reply_deadline_s(self.call_timeout_s, call.attempts):g} s)")
                call.forget_reply()
                self.send_call(call)


@dataclass(eq=False)   # identity, not field equality: a call is one request in flight
class ServiceCall:
    client: Any
    request: Any
    on_reply: Callable[[Any], None]
    what: str                      # "download" or "upload"
    future: Any = None
    sent_at: float = 0.0
    retry_at: float = 0.0
    attempts: int = 0              # resends after a reply did not come in time

    def forget_reply(self) -> None:
        if self.future is not None and not self.future.done():
            self.future.cancel()
            self.client.remove_pending_request(self.future)
        self.future = None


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
