"""The simulation node: a thin ROS adapter around ``feddpr_sim.world.FleetWorld``.

Topics (relative names; the node lives in the ``/feddpr`` namespace by default):
  publishes  fleet_observation      feddpr_msgs/FleetObservation reliable, transient-local,
                                     depth 4: every step, the lockstep training channel
             fleet_state            feddpr_msgs/FleetState   reliable, depth 10 (at reset, at
                                     the end and every monitoring_every_steps steps)
             (fleet_state, odom, aoi and markers are built and published only while they
             have a subscriber: building them costs more than a training step)
             episode_metrics        feddpr_msgs/EpisodeMetrics reliable, transient-local, 100
             uav_<j>/state          feddpr_msgs/UavState     reliable, volatile, depth 1: every
                                     step while it has a subscriber (a new subscriber gets
                                     the current step within LOCKSTEP_TIMER_S, or at the
                                     next real-time step), else at the fleet_state cadence
             uav_<j>/odom           nav_msgs/Odometry        sensor data (best effort)
             uav_<j>/aoi            feddpr_msgs/AoiReport    sensor data
             uav_<j>/markers        visualization_msgs/MarkerArray  sensor data
  subscribes fleet_action           feddpr_msgs/FleetAction  reliable, depth 10 (agent processes)
             uav_<j>/action         feddpr_msgs/UavAction    reliable, depth 10 (any controller;
                                     best effort in realtime mode)
             round_status           feddpr_msgs/RoundStatus  (lockstep: from the server)
Services:    reset_episode          feddpr_msgs/ResetEpisode

Modes:
  lockstep  the world advances when every live UAV's action for the current step has arrived,
            so training over DDS loses no step and stays deterministic. A UAV whose agent is
            gone from the graph (no publisher on its action topic), or silent past
            ``step_deadline_s`` mid-episode, hovers and is reported inactive until it answers
            again. Episode e is reset with ``episode_seed(fl.seed, e)``, as in process; the
            next episode starts as soon as one ends. Actions come on ``fleet_action`` (one
            message per agent process and step) or ``uav_<j>/action`` (not for a UAV once
            answered on ``fleet_action``, nor ever with ``lockstep_channel:=fleet``, which
            the launcher sets: nobody else can then answer for it); after each
            step the node waits briefly on ``fleet_action`` itself (``SubscriptionWaiter``)
            instead of going back through the executor (polling ``lockstep_spin_s`` before
            it blocks; 0 by default, the launcher sets 0.5 ms where every lockstep process
            has a core), and logs the step latency per episode. Agents composed into the
            sim's process and thread (``sim_with_agents``) get each step directly and are
            driven step by step from here (drive_colocated).
  realtime  a timer steps the world at ``rate_hz``; each UAV holds its last action,
            whatever episode and step it names, so a shell can fly one:
              ros2 topic pub -r 2 /feddpr/uav_1/action feddpr_msgs/msg/UavAction \
                "{uav_id: 1, acceleration: [0.5, 0.0]}"
  twin      the digital twin: as realtime, but real or emulated vehicles fly (through
            feddpr_bridge, which takes the actions) and each step takes their measured
            state from ``uav_<j>/measured_odom`` (task-area frame) instead of the world's
            kinematics; UEs, AoI, coverage, energy and rewards are the model's (twin.py).
            A vehicle not heard from within ``measured_deadline_s`` stays put and is
            reported inactive.

End of a run: in lockstep mode the node exits 0 once the server's round_status says
training is complete (the agents exit too); with ``max_episodes`` it exits 0 after that many.
Parameters: ``ros2 param describe`` gives each one's meaning and constraint; the config keys
(env.*, fl.*) are read-only, and rate_hz, step_deadline_s, monitoring_every_steps and
stall_warning_s take effect when set (an invalid value is refused with the reason).
"""

from __future__ import annotations

import collections
import json
import statistics
import sys
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from visualization_msgs.msg import MarkerArray

from feddpr_msgs.msg import (AoiReport, EpisodeMetrics, FleetAction, FleetObservation,
                             FleetState, RoundStatus, UavAction, UavState)
from feddpr_msgs.srv import ResetEpisode

from .ros_params import (PUMP_SLICE_S, NodeParameters, SubscriptionWaiter,
                         at_least, check_server_config, declare_experiment_parameters,
                         declare_lockstep_spin, declare_run_id,
                         end_run, float_array, one_of, run_node, without_qos_events)
from . import qos
from .lockstep import LockstepBarrier
from .hashing import OBSERVATION_SECTIONS, config_hash
from .run_identity import RunFollower
from .sim_messages import FleetMessages, uav_namespace
from .twin import MeasuredFleet
from .world import FleetWorld, episode_seed

DEFAULT_NAMESPACE = "feddpr"
MODES = ("lockstep", "realtime", "twin")
LOCKSTEP_CHANNELS = ("any", "fleet")

# How often the lockstep timer looks at the graph (agents gone or back, new state listeners)
# and at the step deadline.
LOCKSTEP_TIMER_S = 0.05


def first_episode_of_round(status) -> int | None:
    """Return the first episode of the server's round ``status.round``, from its config.

    A round trains fl.local_iterations x ppo.episodes_per_iteration episodes (the sim does not
    declare the ppo section, so it reads both from round_status.config). None if the status
    carries no configuration (a status published by hand).
    """
    try:
        config = json.loads(status.config)
        return int(status.round) * (int(config["fl.local_iterations"])
                                    * int(config["ppo.episodes_per_iteration"]))
    except (ValueError, KeyError, TypeError):
        return None


class DropCounter:
    """Counts dropped messages per reason; logs the first of each kind only."""

    def __init__(self, logger):
        self.logger = logger
        self.counts: dict[str, int] = {}

    def drop(self, reason: str, detail: str) -> None:
        first = reason not in self.counts
        self.counts[reason] = self.counts.get(reason, 0) + 1
        if first:
            self.logger.warning(f"dropping action ({reason}): {detail}; further drops of this "
                                "kind are counted, not logged")


class SimNode(Node):
    def __init__(self, **kwargs):
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("uav_mec_sim", **kwargs)
        self.cfg = declare_experiment_parameters(self, sections=("env", "fl"))
        params = NodeParameters(self)
        self.mode = params.declare("mode", "lockstep", "lockstep (training: a step per answer "
                                   "of every agent) | realtime (a step per 1/rate_hz s) | "
                                   "twin (realtime, positions measured by feddpr_bridge)",
                                   one_of(MODES), constraint=" | ".join(MODES))
        self.fleet_answers_only = params.declare(
            "lockstep_channel", "any", "lockstep: where a UAV's answers may come from: any "
            "(fleet_action, or uav_<j>/action until it is answered on fleet_action) | fleet "
            "(fleet_action only; uav_<j>/action then only tells a live agent)",
            one_of(LOCKSTEP_CHANNELS), constraint=" | ".join(LOCKSTEP_CHANNELS)) == "fleet"
        self.rate_hz = float(params.declare(
            "rate_hz", 1.0, "Hz, realtime steps per second", at_least(0.0, " Hz", strict=True),
            live=True, apply=self.set_rate, constraint="> 0 Hz"))
        self.step_deadline_s = float(params.declare(
            "step_deadline_s", 5.0, "s, lockstep: a live agent silent this long mid-episode "
            "hovers for the step", at_least(0.0, " s", strict=True), live=True,
            apply=lambda v: setattr(self, "step_deadline_s", float(v)), constraint="> 0 s"))
        self.world_frame = params.declare("world_frame", "map", "frame_id of every message "
                                          "(REP 105 map frame)",
                                          lambda v: None if v else "must not be empty")
        self.altitude_m = float(params.declare("altitude_m", 100.0, "m, flight altitude "
                                               "shown in poses (the model is planar)"))
        self.monitoring_every = int(params.declare(
            "monitoring_every_steps", 1, "steps between fleet_state/odom/aoi/markers messages "
            "(0 = only at reset and end)", at_least(0), live=True,
            apply=lambda v: setattr(self, "monitoring_every", int(v)), constraint=">= 0"))
        self.max_episodes = int(params.declare(
            "max_episodes", 0, "episodes to run before the node exits 0 (0 = unlimited)",
            at_least(0), constraint=">= 0"))
        self.stall_warning_s = float(params.declare(
            "stall_warning_s", 30.0, "s, lockstep: how long a wait lasts before the log says "
            "whom it waits for", at_least(0.0, " s", strict=True), live=True,
            apply=lambda v: setattr(self, "stall_warning_s", float(v)), constraint="> 0 s"))
        self.lockstep_spin_s = declare_lockstep_spin(params)
        self.run = RunFollower(declare_run_id(params))
        measured_deadline_s = params.declare(
            "measured_deadline_s", 1.0, "s, twin: a vehicle's measured state older than "
            "this leaves it in place, inactive", at_least(0.0, " s", strict=True),
            constraint="> 0 s")
        self.step_timing_file = params.declare(
            "step_timing_file", "", "lockstep: append each episode's step timing to this "
            "file as a JSON line ('' = the log line only)")

        env = self.cfg.env
        self.world = FleetWorld(env)
        self.uav_ids = [int(u) for u in self.world.uav_ids]
        self.messages = FleetMessages(self.cfg, self.world, self.uav_ids, self.world_frame,
                                      self.altitude_m)
        self.drops = DropCounter(self.get_logger())

        self.fleet_pub = self.create_publisher(FleetState, "fleet_state", qos.COMMAND)
        self.fleet_obs_pub = self.create_publisher(FleetObservation, "fleet_observation",
                                                   qos.LOCKSTEP_OBSERVATION)
        # One message object for every step (publish copies it out): only the step's fields
        # change. Built below, once the world (and so obs_dim) exists.
        self.fleet_obs_msg = None
        self.row_of = {uav_id: row for row, uav_id in enumerate(self.uav_ids)}
        self.rows_for: dict[tuple, np.ndarray] = {}   # uav_ids of a FleetAction -> rows
        # Lockstep: UAVs answered on fleet_action (an agent process) take no answer on their
        # uav_<j>/action topic from then on, so another publisher there cannot inject one.
        self.answered_on_fleet_action = np.zeros(len(self.uav_ids), dtype=bool)
        self.episode_pub = self.create_publisher(EpisodeMetrics, "episode_metrics",
                                                 qos.EPISODE_METRICS)
        self.state_pubs, self.odom_pubs, self.aoi_pubs, self.marker_pubs = [], [], [], []
        quiet = without_qos_events()
        pub, sub = quiet["publisher"], quiet["subscription"]
        for row, uav_id in enumerate(self.uav_ids):
            ns = uav_namespace(uav_id)
            self.state_pubs.append(self.create_publisher(UavState, f"{ns}/state",
                                                         qos.UAV_STATE, **pub))
            self.odom_pubs.append(self.create_publisher(Odometry, f"{ns}/odom",
                                                        qos_profile_sensor_data, **pub))
            self.aoi_pubs.append(self.create_publisher(AoiReport, f"{ns}/aoi",
                                                       qos_profile_sensor_data, **pub))
            self.marker_pubs.append(self.create_publisher(MarkerArray, f"{ns}/markers",
                                                          qos_profile_sensor_data, **pub))
            self.create_subscription(UavAction, f"{ns}/action",
                                     lambda msg, row=row: self.on_action(row, msg),
                                     qos.COMMAND if self.mode == "lockstep"
                                     else qos_profile_sensor_data, **sub)
        self.action_topics = [self.resolve_topic_name(f"{uav_namespace(u)}/action")
                              for u in self.uav_ids]
        fleet_action_sub = self.create_subscription(
            FleetAction, "fleet_action", self.on_fleet_action,
            qos.COMMAND if self.mode == "lockstep" else qos_profile_sensor_data, **sub)
        self.fleet_action_topic = fleet_action_sub.topic_name
        self.fleet_waiter = SubscriptionWaiter(self, fleet_action_sub, self.lockstep_spin_s)
        # sim_with_agents: the agent groups (ClientGroup) sharing this node's thread, their
        # UAV ids (as in their FleetAction) and the answers they handed over directly
        self.colocated_groups: list = []
        self.colocated_ids: set[tuple] = set()
        self.uav_id_tuple = tuple(self.uav_ids)
        self.colocated_answers: collections.deque = collections.deque()
        self.colocated_wake = self.create_guard_condition(self.pump)
        self._driving = False
        self.state_listeners = np.zeros(len(self.uav_ids), dtype=int)
        # publish of a step -> its last action, this episode
        self.step_latency_s: list[float] = []
        self.step_period_s: list[float] = []    # publish of step k -> publish of step k+1 (k >= 1)
        self.create_service(ResetEpisode, "reset_episode", self.on_reset)
        self.measured, self.awaiting_vehicles = None, False
        if self.mode == "twin":
            self.measured = MeasuredFleet(env.num_uavs, measured_deadline_s)
            for row, uav_id in enumerate(self.uav_ids):
                self.create_subscription(
                    Odometry, f"{uav_namespace(uav_id)}/measured_odom",
                    lambda msg, row=row: self.on_measured(row, msg), qos_profile_sensor_data)

        j = env.num_uavs
        # When to step: the actions of the open step and who is live (ROS-free, tested alone)
        self.barrier = LockstepBarrier(j, lockstep=self.mode == "lockstep", now=time.monotonic())
        self.active = np.ones(j, dtype=bool)
        self.last_reward = np.zeros(j)
        self.last_info = None
        self.episode = 0
        self.episodes_started = 0
        self.finished = False
        self.reset_episode(0)
        if self.mode == "lockstep":
            # Liveness, listeners, deadlines: the steps themselves are driven by the actions.
            self.step_timer = self.create_timer(LOCKSTEP_TIMER_S, self.on_lockstep_timer)
            self.create_subscription(RoundStatus, "round_status", self.on_round_status,
                                     qos.ROUND_STATUS)
        else:
            self.step_timer = self.create_timer(1.0 / self.rate_hz, self.on_realtime_timer)
        self.get_logger().info(
            f"{self.mode} simulation of {j} UAVs, {env.map_size_m:.0f} m areas, "
            f"{env.episode_steps} steps per episode, seed {self.cfg.fl.seed}")

    # ------------------------------------------------------------------ episode control
    def reset_episode(self, episode: int) -> None:
        self.episode = episode
        self.episodes_started += 1
        self.obs = self.world.reset(episode_seed(self.cfg.fl.seed, episode))
        self.last_reward[:] = 0.0
        self.last_info = None
        self.barrier.reset()   # hover-free start: no held action from the last episode
        if self.measured is not None:
            self.awaiting_vehicles = True   # twin: step 0 is where every vehicle is heard
            return
        self.publish_state()

    def on_measured(self, row: int, msg: Odometry) -> None:
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        if not self.measured.update(row, time.monotonic(), p.x, p.y, v.x, v.y):
            self.drops.drop("non-finite measured state", f"UAV {self.uav_ids[row]}")

    def place_measured_vehicles(self) -> bool:
        """Twin: start the episode where the vehicles are, once each is heard from.

        The episode's no-fly zones are drawn clear of them. Returns False while some vehicle
        has not reported yet (the episode waits).
        """
        position, velocity, fresh = self.measured.for_step(self.world.position_m,
                                                           time.monotonic())
        if not fresh.all():
            return False
        self.world.reset(episode_seed(self.cfg.fl.seed, self.episode), start_m=position)
        speed = np.maximum(np.hypot(velocity[:, 0], velocity[:, 1]), 1e-12)
        velocity *= np.minimum(1.0, self.cfg.env.max_speed_mps / speed)[:, None]
        self.obs = self.world.set_state(velocity_mps=velocity)
        return True

    def set_rate(self, rate_hz: float) -> None:
        """Apply a live ``rate_hz``: realtime steps at the new rate from now on."""
        self.rate_hz = float(rate_hz)
        if self.mode != "lockstep":
            self.destroy_timer(self.step_timer)
            self.step_timer = self.create_timer(1.0 / self.rate_hz, self.on_realtime_timer)

    def on_round_status(self, msg: RoundStatus) -> None:
        """Lockstep: end the run once the server says training is complete.

        Nothing will step the world again (the agents exit too): the sim exits 0. Only the
        run's own server counts (RunFollower).
        """
        if not self.run.follows(msg.run_id):
            line = self.run.refusal(msg.run_id, "round_status")
            if line:
                self.get_logger().warning(line)
            return
        if not check_server_config(self, self.cfg, msg, ("env", "fl")):
            self.finished = True
            return
        if msg.finished:
            end_run(self, f"training complete ({msg.method}, {msg.round} rounds): "
                          "the simulation ends")
            return
        first = first_episode_of_round(msg)
        if first is not None and self.world.step_index == 0 and self.episode < first:
            # A resumed server is at round r: its episodes are the ones to fly, as they
            # would have been without the interruption (same seeds, same hash).
            self.get_logger().info(f"the server is at round {msg.round}: starting at its "
                                   f"first episode, {first}")
            self.reset_episode(first)

    def on_reset(self, request, response):
        self.reset_episode(int(request.episode))
        response.success, response.message = True, "ok"
        return response

    # ------------------------------------------------------------------ actions
    def on_action(self, row: int, msg: UavAction) -> None:
        uav_id = self.uav_ids[row]
        if msg.uav_id != uav_id:
            self.drops.drop("wrong uav id", f"uav_id {msg.uav_id} on {self.action_topics[row]}")
            return
        action = np.asarray(msg.acceleration, dtype=np.float32)
        if action.shape != (2,):
            self.drops.drop("non-finite", f"UAV {uav_id} sent {action.tolist()}")
            return
        if self.mode == "lockstep" and (self.fleet_answers_only
                                        or self.answered_on_fleet_action[row]):
            self.drops.drop("not its agent's channel",
                            f"UAV {uav_id}'s agent answers on {self.fleet_action_topic}")
            return
        if self.accept_actions(np.array([row]), msg.episode, msg.step, action[None]):
            if self.mode == "lockstep":
                self.try_advance()

    def on_fleet_action(self, msg: FleetAction) -> None:
        """Take the actions of one agent process for one step (the lockstep training channel)."""
        if tuple(msg.uav_ids) in self.colocated_ids:
            return  # the DDS copy of an answer handed over directly (accept_colocated)
        self.handle_fleet_action(msg)
        if self.mode == "lockstep":
            self.pump()

    def add_colocated(self, group) -> None:
        """Compose an agent group (feddpr_agents ClientGroup) onto this node's thread.

        It gets each step directly (accept_observation), answers when the drive loop asks
        (process) and hands its answers back (accept_colocated).
        """
        self.colocated_groups.append(group)
        self.colocated_ids.add(tuple(group.uav_ids))
        group.colocated_sim = self

    def accept_colocated(self, msg: FleetAction) -> None:
        """Take the answer an agent group on this thread hands over directly.

        This is as rclcpp's intra-process delivery does for composed nodes; the group publishes
        it on fleet_action too while anyone else listens there. Handled by the drive loop,
        started here if the answer came from an executor callback (a server reply, say):
        through a guard condition, never from inside the agents' own call.
        """
        self.colocated_answers.append(msg)
        if not self._driving:
            self.colocated_wake.trigger()

    def handle_fleet_action(self, msg: FleetAction) -> None:
        ids = tuple(msg.uav_ids)
        actions = np.frombuffer(msg.acceleration, dtype=np.float32)
        if actions.size != 2 * len(ids):
            self.drops.drop("malformed", f"{len(ids)} UAV ids but {actions.size} acceleration "
                            f"values on {self.fleet_action_topic}")
            return
        rows = self.rows_for.get(ids)
        if rows is None:
            known = [uav_id in self.row_of for uav_id in ids]
            for uav_id, ok in zip(ids, known):
                if not ok:
                    self.drops.drop("wrong uav id",
                                    f"uav_id {uav_id} on {self.fleet_action_topic}")
            if not all(known):
                actions = actions.reshape(-1, 2)[np.array(known, dtype=bool)].ravel()
                ids = tuple(u for u, ok in zip(ids, known) if ok)
            rows = np.array([self.row_of[u] for u in ids], dtype=int)
            if all(known):
                self.rows_for[ids] = rows
        if rows.size and self.accept_actions(rows, msg.episode, msg.step,
                                             actions.reshape(-1, 2)):
            self.answered_on_fleet_action[rows] = True
            if self.mode == "lockstep":
                self.try_advance()

    def accept_actions(self, rows: np.ndarray, episode: int, step: int,
                       actions: np.ndarray) -> bool:
        """Hand the actions (n, 2) of UAV rows ``rows`` for (episode, step) to the barrier.

        Realtime: the episode and step fields are not checked; a UAV holds its last command,
        as an autopilot holds its last setpoint (driven from `ros2 topic pub`).
        """
        refused, stale = self.barrier.accept(rows, episode, step, actions)
        if stale:
            self.drops.drop(stale, f"UAVs {[self.uav_ids[r] for r in rows]} answered "
                            f"episode {episode} step {step}, current is episode "
                            f"{self.episode} step {self.world.step_index}")
            return False
        for r in refused:
            self.drops.drop("non-finite", f"UAV {self.uav_ids[r]} sent "
                            f"{actions[list(rows).index(r)].tolist()}")
        return len(refused) < len(rows)

    def pump(self) -> None:
        """After a step, take the answers on ``fleet_action`` directly until the episode ends.

        Uses SubscriptionWaiter.pump; then hands back to the executor.
        """
        if self.colocated_groups:
            self.drive_colocated()
            return
        self.fleet_waiter.pump(self.handle_fleet_action,
                               lambda: not self.finished and not self.world.done)

    def drive_colocated(self) -> None:
        """Lockstep with agent groups in this process and on this thread (sim_with_agents).

        This works as rclcpp's intra-process delivery works for composed nodes: each step is
        handed to the groups directly (publish_state -> ClientGroup.accept_observation), they
        answer (``process``) and hand their answers back (accept_colocated), and so on,
        without waits, thread switches or DDS. The topics carry the same messages whenever
        anyone else listens (and every episode start), so what a ROS user sees and the numbers
        are those of any other layout. Hands back to the executor when nobody can answer (an
        agent waiting on the server, a remote agent), and after PUMP_SLICE_S at the latest so
        timers and services run; the executor's callbacks (or a guard condition) start it
        again.
        """
        if self._driving:
            return
        self._driving = True
        try:
            until = time.monotonic() + PUMP_SLICE_S
            while not self.finished and not self.world.done and time.monotonic() < until:
                for group in self.colocated_groups:
                    group.process()
                if self.colocated_answers:
                    self.handle_fleet_action(self.colocated_answers.popleft())
                    continue
                msg = self.fleet_waiter.take(0.0)   # a remote agent process's answer
                if msg is None:
                    return
                self.on_fleet_action(msg)   # (its pump() returns at once: we are driving)
        finally:
            self._driving = False
        # Out of time with work handed over but not done (it travels through no topic): go on
        # after the executor's turn.
        if self.colocated_answers or any(g.can_answer() for g in self.colocated_groups):
            self.colocated_wake.trigger()

    def refresh_agents(self) -> np.ndarray:
        """Return which agents are on the graph (a publisher on their action topic).

        Queried from the timer, not per action: ten graph queries per incoming action cost
        milliseconds.
        """
        alive = np.array([self.count_publishers(t) > 0 for t in self.action_topics])
        back, gone = self.barrier.set_alive(alive)
        for row in back:
            self.get_logger().info(f"UAV {self.uav_ids[row]}'s agent is back on the graph")
        for row in gone:
            self.get_logger().warning(f"UAV {self.uav_ids[row]}'s agent is gone from the graph: "
                                      "the UAV hovers, reported inactive")
        return alive

    def refresh_listeners(self) -> None:
        """Give each new listener of uav_<j>/state the current step at once.

        uav_<j>/state is published every step only while someone listens (counted here, from
        the timer, not per step).
        """
        listeners = np.array([p.get_subscription_count() for p in self.state_pubs])
        new = np.flatnonzero(listeners > self.state_listeners)
        self.state_listeners = listeners
        if new.size:
            now = self.get_clock().now().to_msg()
            for row in new:
                self.state_pubs[row].publish(self.uav_state(row, now))

    def try_advance(self, deadline_passed: bool = False) -> None:
        if self.finished or self.world.done:
            return
        decision = self.barrier.decide(deadline_passed)
        if decision is None:
            return
        if decision.late.size:
            self.get_logger().warning(
                f"step deadline: UAVs {[self.uav_ids[r] for r in decision.late]} "
                "hover this step")
        if self.world.step_index > 0:
            self.step_latency_s.append(time.monotonic() - self.barrier.opened_at)
        self.advance(active=decision.active)

    def on_lockstep_timer(self) -> None:
        if self.finished:
            return
        self.refresh_agents()
        self.refresh_listeners()
        if self.world.done:
            self.next_episode()
            return
        # At step 0 agents may be training or waiting on the server: only a step in the
        # middle of an episode has a deadline; a lost agent is seen on the graph at once.
        self.try_advance(deadline_passed=self.barrier.deadline_passed(
            self.world.step_index, time.monotonic(), self.step_deadline_s))
        self.warn_if_stalled()

    def warn_if_stalled(self) -> None:
        """Say whom the lockstep waits for once it has waited stall_warning_s.

        And again every stall_warning_s after: a step without a deadline (step 0, or before
        the start) can wait for ever, and the log is where a user looks.
        """
        if self.finished or self.world.done:
            return
        stall = self.barrier.stall(time.monotonic(), self.stall_warning_s)
        if stall is None:
            return
        uavs = [self.uav_ids[r] for r in stall.rows]
        if stall.appearing:
            self.get_logger().warning(f"waited {stall.waited_s:.0f} s for the agents of UAVs "
                                      f"{uavs} to appear on the graph (no publisher on their "
                                      "action topic); the first episode starts with every "
                                      "agent")
        else:
            self.get_logger().warning(
                f"episode {self.episode} step {self.world.step_index} has waited "
                f"{stall.waited_s:.0f} s for UAVs {uavs}: their agents are on the graph but "
                "have not answered (at an episode start an agent may be waiting on the server)")

    def on_realtime_timer(self) -> None:
        self.refresh_listeners()
        if self.awaiting_vehicles:
            if self.place_measured_vehicles():
                self.awaiting_vehicles = False
                self.publish_state()
            else:
                silent = [u for u, ok in zip(self.uav_ids, self.measured.fresh(time.monotonic()))
                          if not ok]
                self.get_logger().info(f"twin: episode {self.episode} waits for the measured "
                                       f"state of UAVs {silent}", throttle_duration_sec=10.0)
            return
        if self.world.done:
            self.next_episode()
            return
        self.advance(active=np.ones(len(self.uav_ids), dtype=bool))

    def next_episode(self) -> None:
        if self.max_episodes and self.episodes_started >= self.max_episodes:
            if not self.finished:
                end_run(self, f"{self.max_episodes} episodes done")
            self.finished = True
            return
        self.reset_episode(self.episode + 1)

    def advance(self, active: np.ndarray) -> None:
        if self.measured is not None:
            position, velocity, active = self.measured.for_step(self.world.position_m,
                                                                time.monotonic())
            result = self.world.step_measured(position, velocity, active=active)
        else:
            result = self.world.step(self.barrier.taken(), active=active)
        self.active = active
        self.obs, self.last_reward, self.last_info = result.obs, result.reward, result.info
        self.publish_state()
        if result.done:
            self.publish_episode_metrics()
            self.log_step_latency()
            if self.mode == "lockstep":
                self.next_episode()   # the next episode starts at once, not on the next timer

    def log_step_latency(self) -> None:
        """Log the sim-side lockstep timing of the episode; also a JSON line (the bench's).

        latency = from publishing step k's observations to having every action for it
        (k >= 1: step 0 waits for downloads and updates); period = from publishing step k to
        publishing step k + 1 (k >= 1), i.e. latency + the world step + publishing.
        """
        lat, self.step_latency_s = self.step_latency_s, []
        period, self.step_period_s = self.step_period_s, []
        if self.mode != "lockstep" or not lat or not period:
            return
        ms = sorted(x * 1e3 for x in lat)
        timing = {"episode": self.episode, "steps": len(ms),
                  "latency_ms": {"median": statistics.median(ms),
                                 "p90": ms[int(0.9 * (len(ms) - 1))], "max": ms[-1]},
                  "period_ms": {"median": statistics.median(period) * 1e3}}
        self.get_logger().info(
            f"episode {self.episode} step latency: median {timing['latency_ms']['median']:.3f}"
            f" ms, p90 {timing['latency_ms']['p90']:.3f} ms, max {ms[-1]:.3f} ms over "
            f"{len(ms)} steps; step period: median {timing['period_ms']['median']:.3f} ms")
        if self.step_timing_file:
            with open(self.step_timing_file, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(timing) + "\n")

    def publish_episode_metrics(self) -> None:
        self.episode_pub.publish(self.messages.episode_metrics(
            self.episode, self.active, self.get_clock().now().to_msg()))

    # ------------------------------------------------------------------ publishing
    def publish_state(self) -> None:
        world, env = self.world, self.cfg.env
        step, done = world.step_index, world.done
        # The lockstep channel first: one message with every UAV's observation and reward.
        # Agent groups on this thread get it directly (as rclcpp's intra-process delivery
        # does); it goes through DDS where anyone else may need it: without such groups,
        # while others listen, and at every episode start, so the transient-local history
        # always holds the latest one for an agent that joins later.
        groups = self.colocated_groups
        if not groups or step == 0 or \
                self.fleet_obs_pub.get_subscription_count() > len(groups):
            now = self.get_clock().now().to_msg()
            lockstep = self.fleet_obs_msg
            if lockstep is None:
                lockstep = self.fleet_obs_msg = FleetObservation(
                    obs_dim=int(self.obs.shape[1]), uav_ids=list(self.uav_ids),
                    config_hash=config_hash(self.cfg, OBSERVATION_SECTIONS))
                lockstep.header.frame_id = self.world_frame
            lockstep.episode, lockstep.step, lockstep.done = self.episode, step, done
            lockstep.run_id = self.run.run_id
            lockstep.header.stamp = now
            lockstep.active = self.active.tolist()
            lockstep.reward = float_array(self.last_reward, "d")
            lockstep.observation = float_array(self.obs, "f")
            self.fleet_obs_pub.publish(lockstep)
        else:
            now = None
        if groups:
            # the values the message carries (float32 observations, float64 rewards), copied
            ids = self.uav_id_tuple
            rewards = np.array(self.last_reward, dtype=np.float64)
            obs = np.array(self.obs, dtype=np.float32)
            for group in groups:
                group.accept_observation((self.episode, step), ids, bool(done), rewards, obs)
            if not self._driving:
                self.colocated_wake.trigger()
        published = time.monotonic()
        if step >= 2 and self.mode == "lockstep":
            self.step_period_s.append(published - self.barrier.opened_at)
        self.barrier.open(self.episode, step, published)
        # Then the per-UAV states and the monitoring topics: every step for the UAVs someone
        # listens to, at the monitoring cadence (and at reset and end) for whatever has a
        # subscriber. Nothing is built for topics nobody subscribes to: building the Python
        # messages (markers above all: ~25 markers and 100 points per UAV) costs ~24 ms per
        # monitoring step for 10 UAVs, which doubled a training round at a cadence of 10.
        monitoring = step == 0 or done or (self.monitoring_every
                                           and step % self.monitoring_every == 0)
        if now is None and (monitoring or self.state_listeners.any()):
            now = self.get_clock().now().to_msg()
        if not monitoring:
            for row in np.flatnonzero(self.state_listeners):
                self.state_pubs[row].publish(self.uav_state(row, now))
            return
        fleet_listened = self.fleet_pub.get_subscription_count() > 0
        watched = ([row for row in range(len(self.uav_ids)) if self.monitoring_listened(row)]
                   if self.monitoring_every else [])
        states = {}
        for row in range(len(self.uav_ids)):
            if fleet_listened or row in watched or self.state_pubs[row].get_subscription_count():
                states[row] = self.uav_state(row, now)
                self.state_pubs[row].publish(states[row])
        if fleet_listened:
            fleet = FleetState(episode=self.episode, step=step, episode_steps=env.episode_steps,
                               step_duration=env.step_s, done=done, uavs=list(states.values()))
            fleet.header.stamp, fleet.header.frame_id = now, self.world_frame
            self.fleet_pub.publish(fleet)
        if watched:
            self.publish_monitoring({row: states[row] for row in watched})

    def monitoring_listened(self, row: int) -> bool:
        return any(pub.get_subscription_count() for pub in
                   (self.odom_pubs[row], self.aoi_pubs[row], self.marker_pubs[row]))

    def uav_state(self, row: int, stamp) -> UavState:
        return self.messages.uav_state(row, stamp, self.episode, self.active, self.last_reward,
                                       self.obs, self.last_info)

    def publish_monitoring(self, states: dict) -> None:
        """Publish odometry, AoI report and markers of the UAV rows in ``states``.

        ``states`` maps row -> UavState; each topic is published only if it has a subscriber.
        """
        for row, state in states.items():
            if self.odom_pubs[row].get_subscription_count():
                self.odom_pubs[row].publish(self.messages.odometry(state))
            want_aoi = self.aoi_pubs[row].get_subscription_count() > 0
            want_markers = self.marker_pubs[row].get_subscription_count() > 0
            if not (want_aoi or want_markers):
                continue
            report = self.messages.aoi_report(row, state, self.last_info)
            if want_aoi:
                self.aoi_pubs[row].publish(report)
            if want_markers:
                self.marker_pubs[row].publish(self.messages.markers(row, state, report))


def main(args=None) -> int:
    return run_node(SimNode, "uav_mec_sim", args)


if __name__ == "__main__":
    sys.exit(main())
