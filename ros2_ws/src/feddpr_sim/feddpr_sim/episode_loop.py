"""The sim node's episode loop as a ROS-free state machine (``EpisodeLoop``).

It owns the ``FleetWorld`` and says which episode is flown, when it is reset, when a step is
taken and with which actions, and when the run ends:

- ``lockstep`` (training): episode e is reset with ``episode_seed(fl.seed, e)``; a step is
  taken when the ``LockstepBarrier`` says so (every live agent answered, or the step deadline
  passed mid-episode); the next episode starts as soon as one ends; a resumed server's round
  moves the loop to that round's first episode; the server's "finished" ends the run.
- ``realtime``: a tick steps the world; each UAV holds its last action.
- ``twin``: as realtime, but positions and velocities are the vehicles' measured ones
  (``MeasuredFleet``), and each episode starts where the vehicles are, once every one is
  heard from. With ``twin_pacing`` ``agents`` (training online, vehicles in the loop) a tick
  takes the step only once every live agent has answered it, as in lockstep (the step
  deadline mid-episode, none at an episode start, while agents train and talk to the
  server), so the agents learn from the actions the vehicles flew; with ``clock`` (flying a
  trained model) every tick steps, each vehicle holding its last action.

Its inputs are the actions (``take_uav_action``, ``take_fleet_action``), the measured states,
the server's round_status, who is on the graph (``set_alive``) and the ticks of a timer; the
clock is injected. Its outputs go through ``SimOutputs``, which the node implements: a step's
messages read the world as it is at that moment, so they are published synchronously, not
queued.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from feddpr_core.config import ExperimentConfig, server_config_refusal
from feddpr_core.run_identity import RunFollower

from .lockstep import LockstepBarrier
from .twin import MeasuredFleet
from .world import FleetWorld, episode_seed

MODES = ("lockstep", "realtime", "twin")
TWIN_PACINGS = ("clock", "agents")
# The configuration sections the sim uses, checked against the server's.
SECTIONS = ("env", "fl")
# How often the twin says which vehicles its episode start waits for.
TWIN_WAIT_LOG_S = 10.0


class SimOutputs(Protocol):
    """What the episode loop asks of its node."""

    def publish_observations(self) -> None:
        """Publish the current step's observations and rewards (the lockstep channel)."""

    def publish_monitoring(self) -> None:
        """Publish the current step's states and monitoring topics, to whoever listens."""

    def episode_done(self, timing: dict | None) -> None:
        """Publish the finished episode's metrics; ``timing``: its lockstep step timing."""

    def log(self, level: str, text: str) -> None:
        """Log ``text`` at ``level`` (info, warning, error)."""

    def drop(self, reason: str, detail: str) -> None:
        """Count a dropped action (or measured state) and say the first of each reason."""

    def end(self, text: str, code: int = 0) -> None:
        """End the process with exit ``code``, saying why."""


def first_episode_of_round(round_index: int, server_config: Mapping[str, Any]) -> int | None:
    """Return the first episode of the server's round ``round_index``, from its config.

    A round trains ``ExperimentConfig.episodes_per_round`` episodes (fl.local_iterations x
    ppo.episodes_per_iteration; one for the target critic): the sim does not declare the ppo
    section, so it reads the server's configuration from round_status.config, parsed, over
    the defaults. None if the status carries no valid configuration (one published by hand).
    """
    from feddpr_core.config import ConfigError, load_config

    if "fl.local_iterations" not in server_config:
        return None           # no server's configuration (a status published by hand)
    try:
        per_round = load_config(overrides=dict(server_config)).episodes_per_round
    except (ConfigError, ValueError, KeyError, TypeError):
        return None
    return int(round_index) * per_round


def step_timing(episode: int, latency_s: list[float], period_s: list[float]) -> dict | None:
    """Return an episode's lockstep step timing (ms), or None without two timed steps.

    latency = from publishing step k's observations to having every action for it (k >= 1:
    step 0 waits for downloads and updates); period = from publishing step k to publishing
    step k + 1 (k >= 1), i.e. latency + the world step + publishing.
    """
    if not latency_s or not period_s:
        return None
    ms = sorted(x * 1e3 for x in latency_s)
    return {"episode": episode, "steps": len(ms),
            "latency_ms": {"median": statistics.median(ms),
                           "p90": ms[int(0.9 * (len(ms) - 1))], "max": ms[-1]},
            "period_ms": {"median": statistics.median(period_s) * 1e3}}


class EpisodeLoop:
    """The world, its episodes and the rules of stepping, for one sim node."""

    def __init__(self, cfg: ExperimentConfig, mode: str, outputs: SimOutputs, *,
                 run_id: str = "", max_episodes: int = 0, fleet_answers_only: bool = False,
                 measured_deadline_s: float = 1.0, twin_pacing: str = "clock",
                 action_topics: Sequence[str] | None = None,
                 fleet_action_topic: str = "fleet_action",
                 clock: Callable[[], float] = time.monotonic):
        """Build the world and the barrier.

        ``action_topics`` (UAV j's at j - 1) and ``fleet_action_topic`` are the names the
        drop messages give; the node passes them resolved.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if twin_pacing not in TWIN_PACINGS:
            raise ValueError(f"twin_pacing must be one of {TWIN_PACINGS}, got {twin_pacing!r}")
        env = cfg.env
        self.cfg, self.mode, self.out, self.clock = cfg, mode, outputs, clock
        # The lockstep rules (an answer per agent and step, the deadline, the server's
        # rounds) hold in training and in a twin paced by its agents; only training steps on
        # the answers themselves, the twin on its real-time ticks.
        self.steps_on_answers = mode == "lockstep"
        self.lockstep = self.steps_on_answers or (mode == "twin" and twin_pacing == "agents")
        self.max_episodes = int(max_episodes)
        self.fleet_answers_only = bool(fleet_answers_only)
        self.run = RunFollower(run_id)
        self.world = FleetWorld(env)
        self.uav_ids = [int(u) for u in self.world.uav_ids]
        self.row_of = {uav_id: row for row, uav_id in enumerate(self.uav_ids)}
        self.rows_for: dict[tuple, np.ndarray] = {}   # uav_ids of a fleet action -> rows
        j = env.num_uavs
        # Lockstep: UAVs answered on fleet_action (an agent process) take no answer on their
        # uav_<j>/action topic from then on, so another publisher there cannot inject one.
        self.answered_on_fleet_action = np.zeros(j, dtype=bool)
        # where the drop messages say an action came from
        self.action_topics = (list(action_topics) if action_topics is not None
                              else [f"uav_{u}/action" for u in self.uav_ids])
        self.fleet_action_topic = fleet_action_topic
        # When to step: the actions of the open step and who is live (lockstep.py)
        self.barrier = LockstepBarrier(j, lockstep=self.lockstep, now=clock())
        self.measured = MeasuredFleet(j, measured_deadline_s) if mode == "twin" else None
        self.awaiting_vehicles = False
        self.controlled = np.zeros(j, dtype=bool)   # twin: a publisher on each action topic
        self.said_waiting_at = -math.inf
        self.active = np.ones(j, dtype=bool)
        self.last_reward = np.zeros(j)
        self.last_info = None
        self.obs: np.ndarray | None = None
        self.episode = 0
        self.episodes_started = 0
        self.finished = False
        self.step_latency_s: list[float] = []   # publish of a step -> its last action
        self.step_period_s: list[float] = []    # publish of step k -> of step k+1 (k >= 1)

    def can_step(self) -> bool:
        """Answer whether the open step can still be taken (not finished, episode not done)."""
        return not self.finished and not self.world.done

    # ------------------------------------------------------------------ episodes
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
        self.publish()

    def next_episode(self) -> None:
        if self.max_episodes and self.episodes_started >= self.max_episodes:
            if not self.finished:
                self.out.end(f"{self.max_episodes} episodes done")
            self.finished = True
            return
        self.reset_episode(self.episode + 1)

    def take_round_status(self, run_id: str, server_config: str, finished: bool,
                          round_index: int, method: str) -> None:
        """Lockstep: follow the run's server; end the run once it says training is complete.

        Nothing will step the world again (the agents exit too): the sim exits 0. Only the
        run's own server counts (RunFollower).
        """
        if not self.run.follows(run_id):
            line = self.run.refusal(run_id, "round_status")
            if line:
                self.out.log("warning", line)
            return
        config = json.loads(server_config) if server_config else {}   # parsed once a status
        refusal = server_config_refusal(self.cfg, config, SECTIONS)
        if refusal:
            self.finished = True
            self.out.end(refusal, code=2)
            return
        if finished:
            self.out.end(f"training complete ({method}, {round_index} rounds): "
                         "the simulation ends")
            return
        first = first_episode_of_round(round_index, config)
        if first is not None and self.world.step_index == 0 and self.episode < first:
            # A resumed server is at round r: its episodes are the ones to fly, as they
            # would have been without the interruption (same seeds, same hash).
            self.out.log("info", f"the server is at round {round_index}: starting at its "
                         f"first episode, {first}")
            self.reset_episode(first)

    # ------------------------------------------------------------------ the twin
    def take_measured(self, row: int, x_m: float, y_m: float, vx_mps: float,
                      vy_mps: float) -> None:
        if not self.measured.update(row, self.clock(), x_m, y_m, vx_mps, vy_mps):
            self.out.drop("non-finite measured state", f"UAV {self.uav_ids[row]}")

    def place_measured_vehicles(self) -> bool:
        """Twin: start the episode where the vehicles are, once each is heard from.

        The episode's no-fly zones are drawn clear of them. Returns False while some vehicle
        has not reported yet (the episode waits).
        """
        position, velocity, fresh = self.measured.for_step(self.world.position_m, self.clock())
        if not fresh.all():
            return False
        self.world.reset(episode_seed(self.cfg.fl.seed, self.episode), start_m=position)
        speed = np.maximum(np.hypot(velocity[:, 0], velocity[:, 1]), 1e-12)
        velocity *= np.minimum(1.0, self.cfg.env.max_speed_mps / speed)[:, None]
        self.obs = self.world.set_state(velocity_mps=velocity)
        return True

    # ------------------------------------------------------------------ actions
    def take_uav_action(self, row: int, uav_id: int, episode: int, step: int,
                        acceleration) -> None:
        """One UAV's action from its ``uav_<j>/action`` topic."""
        if uav_id != self.uav_ids[row]:
            self.out.drop("wrong uav id", f"uav_id {uav_id} on {self.action_topics[row]}")
            return
        action = np.asarray(acceleration, dtype=np.float32)
        if action.shape != (2,):
            self.out.drop("non-finite", f"UAV {self.uav_ids[row]} sent {action.tolist()}")
            return
        if self.lockstep and (self.fleet_answers_only or self.answered_on_fleet_action[row]):
            self.out.drop("not its agent's channel", f"UAV {self.uav_ids[row]}'s agent "
                          f"answers on {self.fleet_action_topic}")
            return
        if self.accept_actions(np.array([row]), episode, step, action[None]) and \
                self.steps_on_answers:
            self.try_advance()

    def take_fleet_action(self, ids: tuple, episode: int, step: int,
                          actions: np.ndarray) -> None:
        """One agent process's actions (flat float32, 2 per UAV of ``ids``) for one step."""
        if actions.size != 2 * len(ids):
            self.out.drop("malformed", f"{len(ids)} UAV ids but {actions.size} acceleration "
                          f"values on {self.fleet_action_topic}")
            return
        rows = self.rows_for.get(ids)
        if rows is None:
            known = [uav_id in self.row_of for uav_id in ids]
            for uav_id, ok in zip(ids, known):
                if not ok:
                    self.out.drop("wrong uav id", f"uav_id {uav_id} on {self.fleet_action_topic}")
            if not all(known):
                actions = actions.reshape(-1, 2)[np.array(known, dtype=bool)].ravel()
                ids = tuple(u for u, ok in zip(ids, known) if ok)
            rows = np.array([self.row_of[u] for u in ids], dtype=int)
            if all(known):
                self.rows_for[ids] = rows
        if rows.size and self.accept_actions(rows, episode, step, actions.reshape(-1, 2)):
            self.answered_on_fleet_action[rows] = True
            if self.steps_on_answers:
                self.try_advance()

    def accept_actions(self, rows: np.ndarray, episode: int, step: int,
                       actions: np.ndarray) -> bool:
        """Hand the actions (n, 2) of UAV rows ``rows`` for (episode, step) to the barrier.

        Realtime: the episode and step fields are not checked; a UAV holds its last command,
        as an autopilot holds its last setpoint (driven from `ros2 topic pub`).
        """
        refused, stale = self.barrier.accept(rows, episode, step, actions)
        if stale:
            self.out.drop(stale, f"UAVs {[self.uav_ids[r] for r in rows]} answered "
                          f"episode {episode} step {step}, current is episode "
                          f"{self.episode} step {self.world.step_index}")
            return False
        for r in refused:
            self.out.drop("non-finite", f"UAV {self.uav_ids[r]} sent "
                          f"{actions[list(rows).index(r)].tolist()}")
        return len(refused) < len(rows)

    # ------------------------------------------------------------------ stepping
    def set_controlled(self, controlled: np.ndarray) -> None:
        """Record which UAVs have a publisher on their action topic (a twin on the clock)."""
        self.controlled = np.asarray(controlled, dtype=bool)

    def set_alive(self, alive: np.ndarray) -> None:
        """Record which agents are on the graph (a publisher on their action topic)."""
        back, gone = self.barrier.set_alive(alive)
        for row in back:
            self.out.log("info", f"UAV {self.uav_ids[row]}'s agent is back on the graph")
        for row in gone:
            self.out.log("warning", f"UAV {self.uav_ids[row]}'s agent is gone from the graph: "
                         "the UAV hovers, reported inactive")

    def try_advance(self, deadline_passed: bool = False) -> None:
        if not self.can_step():
            return
        decision = self.barrier.decide(deadline_passed)
        if decision is None:
            return
        if decision.late.size:
            self.out.log("warning", f"step deadline: UAVs "
                         f"{[self.uav_ids[r] for r in decision.late]} hover this step")
        if self.world.step_index > 0:
            self.step_latency_s.append(self.clock() - self.barrier.opened_at)
        self.advance(active=decision.active)

    def lockstep_tick(self, deadline_s: float, stall_warning_s: float) -> None:
        """Lockstep timer: the next episode, the step deadline, and whom a stall waits for."""
        if self.finished:
            return
        if self.world.done:
            self.next_episode()
            return
        # At step 0 agents may be training or waiting on the server: only a step in the
        # middle of an episode has a deadline; a lost agent is seen on the graph at once.
        self.try_advance(deadline_passed=self.barrier.deadline_passed(
            self.world.step_index, self.clock(), deadline_s))
        self.warn_if_stalled(stall_warning_s)

    def warn_if_stalled(self, warning_s: float) -> None:
        """Say whom the lockstep waits for once it has waited ``warning_s``.

        And again every ``warning_s`` after: a step without a deadline (step 0, or before
        the start) can wait for ever, and the log is where a user looks.
        """
        if not self.can_step():
            return
        stall = self.barrier.stall(self.clock(), warning_s)
        if stall is None:
            return
        uavs = [self.uav_ids[r] for r in stall.rows]
        if stall.appearing:
            self.out.log("warning", f"waited {stall.waited_s:.0f} s for the agents of UAVs "
                         f"{uavs} to appear on the graph (no publisher on their action topic); "
                         "the first episode starts with every agent")
        else:
            self.out.log("warning", f"episode {self.episode} step {self.world.step_index} has "
                         f"waited {stall.waited_s:.0f} s for UAVs {uavs}: their agents are on "
                         "the graph but have not answered (at an episode start an agent may "
                         "be waiting on the server)")

    def realtime_tick(self, deadline_s: float = 5.0) -> None:
        """Realtime and twin timer: one step (the twin's step 0 waits for every vehicle).

        A twin on the clock also waits at step 0 for a controller of every UAV.

        A twin paced by its agents steps only once each live agent answered, or past
        ``deadline_s`` mid-episode.
        """
        if self.awaiting_vehicles:
            # a twin on the clock starts an episode only with every UAV controlled, or a
            # pilot still importing torch would see its first steps flown without it
            uncontrolled = [] if self.lockstep else [
                u for u, ok in zip(self.uav_ids, self.controlled) if not ok]
            if not uncontrolled and self.place_measured_vehicles():
                self.awaiting_vehicles = False
                self.publish()
            else:
                now = self.clock()
                if now - self.said_waiting_at >= TWIN_WAIT_LOG_S:
                    self.said_waiting_at = now
                    silent = [u for u, ok in zip(self.uav_ids, self.measured.fresh(now))
                              if not ok]
                    waits = [f"the measured state of UAVs {silent}"] if silent else []
                    if uncontrolled:
                        waits.append(f"a controller of UAVs {uncontrolled} (a publisher on "
                                     "uav_<j>/action: the pilot, the agents or your own)")
                    self.out.log("info", f"twin: episode {self.episode} waits for "
                                 + " and ".join(waits))
            return
        if self.world.done:
            self.next_episode()
            return
        if self.lockstep:
            self.try_advance(deadline_passed=self.barrier.deadline_passed(
                self.world.step_index, self.clock(), deadline_s))
            return
        self.advance(active=np.ones(len(self.uav_ids), dtype=bool))

    def advance(self, active: np.ndarray) -> None:
        if self.measured is not None:
            position, velocity, active = self.measured.for_step(self.world.position_m,
                                                                self.clock())
            result = self.world.step_measured(position, velocity, active=active)
            self.barrier.taken()   # the vehicles flew the actions (their bridges took them)
        else:
            result = self.world.step(self.barrier.taken(), active=active)
        self.active = active
        self.obs, self.last_reward, self.last_info = result.obs, result.reward, result.info
        self.publish()
        if result.done:
            latency, self.step_latency_s = self.step_latency_s, []
            period, self.step_period_s = self.step_period_s, []
            self.out.episode_done(step_timing(self.episode, latency, period)
                                  if self.lockstep else None)
            if self.lockstep:
                self.next_episode()   # the next episode starts at once, not on the next timer

    def publish(self) -> None:
        """Publish the current step, open it for answers, then the monitoring topics."""
        self.out.publish_observations()
        published = self.clock()
        if self.world.step_index >= 2 and self.lockstep:
            self.step_period_s.append(published - self.barrier.opened_at)
        self.barrier.open(self.episode, self.world.step_index, published)
        self.out.publish_monitoring()
