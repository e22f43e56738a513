"""The simulation node: a thin ROS adapter over ``episode_loop.EpisodeLoop``.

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
            reported inactive. ``twin_pacing:=agents``: agents train online with the
            vehicles in the loop (a tick steps once every live agent answered; the server's
            round_status is followed as in lockstep); ``clock`` (default): every tick steps,
            and an episode starts once every UAV also has a controller (a publisher on
            its ``uav_<j>/action``: the pilot, or your own).

What is flown and when it steps (the modes above, the deadline, the end of a run) is the
ROS-free ``EpisodeLoop``; this node hands it the actions, measured states, round_status, the
graph's liveness and its timers' ticks, and publishes what it asks (``SimOutputs``; the
messages themselves are built in sim_messages.py).

End of a run: in lockstep mode the node exits 0 once the server's round_status says
training is complete (the agents exit too); with ``max_episodes`` it exits 0 after that many.
Parameters: ``ros2 param describe`` gives each one's meaning and constraint; the config keys
(env.*, fl.*) are read-only, and rate_hz, step_deadline_s, monitoring_every_steps and
stall_warning_s take effect when set (an invalid value is refused with the reason).
"""

from __future__ import annotations

import collections
import json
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

from feddpr_core import qos
from feddpr_core.hashing import OBSERVATION_SECTIONS, config_hash
from feddpr_core.lean_wait import PUMP_SLICE_S, SubscriptionWaiter
from feddpr_core.ros_params import (NodeParameters, at_least, declare_experiment_parameters,
                                    declare_lockstep_spin, declare_run_id, end_run,
                                    float_array, log_at, one_of, run_node,
                                    without_qos_events)
from feddpr_core.uav_ids import fleet_uav_ids

from .episode_loop import MODES, TWIN_PACINGS, EpisodeLoop
from .sim_messages import FleetMessages, fill_step_state, uav_namespace
from .step_state import step_state

DEFAULT_NAMESPACE = "feddpr"
LOCKSTEP_CHANNELS = ("any", "fleet")

# How often the lockstep timer looks at the graph (agents gone or back, new state listeners)
# and at the step deadline.
LOCKSTEP_TIMER_S = 0.05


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
        max_episodes = int(params.declare(
            "max_episodes", 0, "episodes to run before the node exits 0 (0 = unlimited)",
            at_least(0), constraint=">= 0"))
        self.stall_warning_s = float(params.declare(
            "stall_warning_s", 30.0, "s, lockstep: how long a wait lasts before the log says "
            "whom it waits for", at_least(0.0, " s", strict=True), live=True,
            apply=lambda v: setattr(self, "stall_warning_s", float(v)), constraint="> 0 s"))
        self.lockstep_spin_s = declare_lockstep_spin(params)
        run_id = declare_run_id(params)
        measured_deadline_s = params.declare(
            "measured_deadline_s", 1.0, "s, twin: a vehicle's measured state older than "
            "this leaves it in place, inactive", at_least(0.0, " s", strict=True),
            constraint="> 0 s")
        twin_pacing = params.declare(
            "twin_pacing", "clock", "twin: clock (every tick steps, each vehicle holding its "
            "last action: a trained model flies) | agents (a tick steps once every live agent "
            "answered: agents train online with the vehicles in the loop)",
            one_of(TWIN_PACINGS), constraint=" | ".join(TWIN_PACINGS))
        self.step_timing_file = params.declare(
            "step_timing_file", "", "lockstep: append each episode's step timing to this "
            "file as a JSON line ('' = the log line only)")

        env = self.cfg.env
        self.drops = DropCounter(self.get_logger())
        # the episodes, the world and the rules of stepping (ROS-free, tested alone)
        self.action_topics = [self.resolve_topic_name(f"{uav_namespace(u)}/action")
                              for u in fleet_uav_ids(env.num_uavs)]
        self.loop = EpisodeLoop(self.cfg, self.mode, self, run_id=run_id,
                                max_episodes=max_episodes,
                                fleet_answers_only=self.fleet_answers_only,
                                measured_deadline_s=measured_deadline_s,
                                twin_pacing=twin_pacing, action_topics=self.action_topics,
                                fleet_action_topic=self.resolve_topic_name("fleet_action"))
        self.world, self.run = self.loop.world, self.loop.run
        self.uav_ids = self.loop.uav_ids
        self.uav_id_tuple = tuple(self.uav_ids)
        self.messages = FleetMessages(self.cfg, self.world, self.uav_ids, self.world_frame,
                                      self.altitude_m)

        lockstep = self.loop.lockstep      # training, or a twin paced by training agents
        self.fleet_pub = self.create_publisher(FleetState, "fleet_state", qos.COMMAND)
        self.fleet_obs_pub = self.create_publisher(FleetObservation, "fleet_observation",
                                                   qos.LOCKSTEP_OBSERVATION)
        # One message object for every step (publish copies it out): only the step's fields
        # change.
        self.fleet_obs_msg = FleetObservation(
            obs_dim=self.world.obs_dim, uav_ids=list(self.uav_ids),
            config_hash=config_hash(self.cfg, OBSERVATION_SECTIONS))
        self.fleet_obs_msg.header.frame_id = self.world_frame
        self.episode_pub = self.create_publisher(EpisodeMetrics, "episode_metrics",
                                                 qos.EPISODE_METRICS)
        self.state_pubs, self.odom_pubs, self.aoi_pubs, self.marker_pubs = [], [], [], []
        quiet = without_qos_events()
        pub, sub = quiet["publisher"], quiet["subscription"]
        action_qos = qos.COMMAND if lockstep else qos_profile_sensor_data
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
            self.create_subscription(
                UavAction, f"{ns}/action",
                lambda msg, row=row: self.loop.take_uav_action(row, msg.uav_id, msg.episode,
                                                               msg.step, msg.acceleration),
                action_qos, **sub)
        fleet_action_sub = self.create_subscription(FleetAction, "fleet_action",
                                                    self.on_fleet_action, action_qos, **sub)
        self.fleet_waiter = SubscriptionWaiter(self, fleet_action_sub, self.lockstep_spin_s)
        # sim_with_agents: the agent groups (ClientGroup) sharing this node's thread, their
        # UAV ids (as in their FleetAction) and the answers they handed over directly
        self.colocated_groups: list = []
        self.colocated_ids: set[tuple] = set()
        self.colocated_answers: collections.deque = collections.deque()
        self.colocated_wake = self.create_guard_condition(self.pump)
        self._driving = False
        self.state_listeners = np.zeros(len(self.uav_ids), dtype=int)
        self.stamp = None        # the header stamp of the step being published
        self.create_service(ResetEpisode, "reset_episode", self.on_reset)
        if self.mode == "twin":
            for row, uav_id in enumerate(self.uav_ids):
                self.create_subscription(
                    Odometry, f"{uav_namespace(uav_id)}/measured_odom",
                    lambda msg, row=row: self.on_measured(row, msg), qos_profile_sensor_data)

        self.loop.reset_episode(0)
        if self.mode == "lockstep":
            # Liveness, listeners, deadlines: the steps themselves are driven by the actions.
            self.step_timer = self.create_timer(LOCKSTEP_TIMER_S, self.on_lockstep_timer)
        else:
            self.step_timer = self.create_timer(1.0 / self.rate_hz, self.on_realtime_timer)
        if lockstep:   # the server's rounds: where a resumed run starts, when training ends
            self.create_subscription(
                RoundStatus, "round_status",
                lambda msg: self.loop.take_round_status(msg.run_id, msg.config, msg.finished,
                                                        msg.round, msg.method),
                qos.ROUND_STATUS)
        self.get_logger().info(
            f"{self.mode} simulation of {env.num_uavs} UAVs, {env.map_size_m:.0f} m areas, "
            f"{env.episode_steps} steps per episode, seed {self.cfg.fl.seed}")

    @property
    def finished(self) -> bool:
        return self.loop.finished

    # ------------------------------------------------------------------ inputs
    def on_measured(self, row: int, msg: Odometry) -> None:
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        self.loop.take_measured(row, p.x, p.y, v.x, v.y)

    def set_rate(self, rate_hz: float) -> None:
        """Apply a live ``rate_hz``: realtime steps at the new rate from now on."""
        self.rate_hz = float(rate_hz)
        if self.mode != "lockstep":
            self.destroy_timer(self.step_timer)
            self.step_timer = self.create_timer(1.0 / self.rate_hz, self.on_realtime_timer)

    def on_reset(self, request, response):
        self.loop.reset_episode(int(request.episode))
        response.success, response.message = True, "ok"
        return response

    def on_fleet_action(self, msg: FleetAction) -> None:
        """Take the actions of one agent process for one step (the lockstep training channel)."""
        if tuple(msg.uav_ids) in self.colocated_ids:
            return  # the DDS copy of an answer handed over directly (accept_colocated)
        self.handle_fleet_action(msg)
        if self.mode == "lockstep":
            self.pump()

    def handle_fleet_action(self, msg: FleetAction) -> None:
        self.loop.take_fleet_action(tuple(msg.uav_ids), msg.episode, msg.step,
                                    np.frombuffer(msg.acceleration, dtype=np.float32))

    def on_lockstep_timer(self) -> None:
        if self.finished:
            return
        self.refresh_agents()
        self.refresh_listeners()
        self.loop.lockstep_tick(self.step_deadline_s, self.stall_warning_s)

    def on_realtime_timer(self) -> None:
        if self.finished:
            return
        if self.loop.lockstep:
            self.refresh_agents()
        elif self.loop.awaiting_vehicles:   # a twin on the clock, at an episode's start
            self.loop.set_controlled(np.array([self.count_publishers(t) > 0
                                               for t in self.action_topics]))
        self.refresh_listeners()
        self.loop.realtime_tick(self.step_deadline_s)

    def refresh_agents(self) -> None:
        """Tell the loop which agents are on the graph (a publisher on their action topic).

        Queried from the timer, not per action: ten graph queries per incoming action cost
        milliseconds.
        """
        self.loop.set_alive(np.array([self.count_publishers(t) > 0 for t in self.action_topics]))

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

    # ------------------------------------------------------------------ composed agents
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

    def pump(self) -> None:
        """After a step, take the answers on ``fleet_action`` directly until the episode ends.

        Uses SubscriptionWaiter.pump; then hands back to the executor.
        """
        if self.colocated_groups:
            self.drive_colocated()
            return
        self.fleet_waiter.pump(self.handle_fleet_action, self.loop.can_step)

    def drive_colocated(self) -> None:
        """Lockstep with agent groups in this process and on this thread (sim_with_agents).

        This works as rclcpp's intra-process delivery works for composed nodes: each step is
        handed to the groups directly (publish_observations -> ClientGroup.accept_observation),
        they answer (``process``) and hand their answers back (accept_colocated), and so on,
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
            while self.loop.can_step() and time.monotonic() < until:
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

    # ------------------------------------------------------------------ SimOutputs
    def log(self, level: str, text: str) -> None:
        log_at(self.get_logger(), level, text)

    def drop(self, reason: str, detail: str) -> None:
        self.drops.drop(reason, detail)

    def end(self, text: str, code: int = 0) -> None:
        end_run(self, text, code=code)

    def episode_done(self, timing: dict | None) -> None:
        """Publish the episode's metrics; log its lockstep step timing (and the bench's line)."""
        loop = self.loop
        self.episode_pub.publish(self.messages.episode_metrics(
            loop.episode, loop.active, self.get_clock().now().to_msg()))
        if timing is None:
            return
        lat = timing["latency_ms"]
        self.get_logger().info(
            f"episode {timing['episode']} step latency: median {lat['median']:.3f} ms, p90 "
            f"{lat['p90']:.3f} ms, max {lat['max']:.3f} ms over {timing['steps']} steps; "
            f"step period: median {timing['period_ms']['median']:.3f} ms")
        if self.step_timing_file:
            with open(self.step_timing_file, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(timing) + "\n")

    def publish_observations(self) -> None:
        """Publish the lockstep channel: one message with every UAV's observation and reward.

        Agent groups on this thread get it directly (as rclcpp's intra-process delivery
        does); it goes through DDS where anyone else may need it: without such groups, while
        others listen, and at every episode start, so the transient-local history always
        holds the latest one for an agent that joins later.
        """
        loop, world = self.loop, self.world
        step, done = world.step_index, world.done
        groups = self.colocated_groups
        self.stamp = None
        # exact positions, the step's energy and data, and at step 0 the areas' maps, for a
        # learner that plans its own flight
        state = (step_state(world, None if step == 0 else loop.last_info)
                 if self.cfg.fl.sends_step_state else None)
        if not groups or step == 0 or \
                self.fleet_obs_pub.get_subscription_count() > len(groups):
            self.stamp = self.get_clock().now().to_msg()
            msg = self.fleet_obs_msg
            msg.episode, msg.step, msg.done = loop.episode, step, done
            msg.run_id = self.run.run_id
            msg.header.stamp = self.stamp
            msg.active = loop.active.tolist()
            msg.reward = float_array(loop.last_reward, "d")
            msg.observation = float_array(loop.obs, "f")
            if state is not None:
                fill_step_state(msg, state, self.uav_ids)
            self.fleet_obs_pub.publish(msg)
        if groups:
            # the values the message carries (float32 observations, float64 rewards), copied
            rewards = np.array(loop.last_reward, dtype=np.float64)
            obs = np.array(loop.obs, dtype=np.float32)
            for group in groups:
                group.accept_observation((loop.episode, step), self.uav_id_tuple, bool(done),
                                         rewards, obs, state)
            if not self._driving:
                self.colocated_wake.trigger()

    def publish_monitoring(self) -> None:
        """Publish the per-UAV states and the monitoring topics of the current step."""
        world, env = self.world, self.cfg.env
        step, done = world.step_index, world.done
        now = self.stamp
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
            fleet = FleetState(episode=self.loop.episode, step=step,
                               episode_steps=env.episode_steps, step_duration=env.step_s,
                               done=done, uavs=list(states.values()))
            fleet.header.stamp, fleet.header.frame_id = now, self.world_frame
            self.fleet_pub.publish(fleet)
        if watched:
            self.publish_watched({row: states[row] for row in watched})

    def monitoring_listened(self, row: int) -> bool:
        return any(pub.get_subscription_count() for pub in
                   (self.odom_pubs[row], self.aoi_pubs[row], self.marker_pubs[row]))

    def uav_state(self, row: int, stamp) -> UavState:
        loop = self.loop
        return self.messages.uav_state(row, stamp, loop.episode, loop.active, loop.last_reward,
                                       loop.obs, loop.last_info)

    def publish_watched(self, states: dict) -> None:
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
            report = self.messages.aoi_report(row, state, self.loop.last_info)
            if want_aoi:
                self.aoi_pubs[row].publish(report)
            if want_markers:
                self.marker_pubs[row].publish(self.messages.markers(row, state, report))


def main(args=None) -> int:
    return run_node(SimNode, "uav_mec_sim", args)


if __name__ == "__main__":
    sys.exit(main())
