"""What a policy's output means to the world: ``ppo.action_space`` and ``ppo.shield`` (ROS-free).

The world takes a normalised acceleration per UAV, a ∈ [-1, 1]² (a fraction of the UAV's
maximum acceleration a_j, eq. (4)). The paper's policy outputs that directly
(``action_space: acceleration``). Ours, ``velocity``, reads the policy's output u ∈ [-1, 1]²
as a velocity command v* = u·V_max and turns it into the acceleration that reaches v* in one
step, a = clip((v* − v) / (a_j Δt), −1, 1), the way an autopilot's offboard velocity mode
does. A zero output then holds a hover, and the policy chooses where to be rather than how
hard to push. ``position`` reads u as a waypoint (u + 1)/2 · L and flies there at up to V_max,
braking into it, as the ``densest_dash`` floor flies (``scripted.approach_velocity``).
``dash_residual`` (residual policy learning) adds u·V_max to the velocity the densest_dash
script would command: a zero output flies the script, and the policy learns corrections to
it. The script's target is computed from the observation alone (the UEs' positions, the
coverage radius, the no-fly discs seen so far), so that output too needs nothing a vehicle
does not observe; this is the one adapter that keeps state within an episode (the target,
and the discs seen), reset by an observation whose time field is 0. ``dash_detour`` is the
same correction in transit only: within DETOUR_HOLD_M of the target the script holds the
hover alone, so the policy chooses the way there and nothing else.
``kmax_offset`` is residual learning of the ``kmax_dash`` script's choice: the output moves
the script's target by u·OFFSET_RANGE_M, and the UAV flies to the point within SNAP_RADIUS_M
of that whose disc holds the most observed UEs, counted up to K_max. A zero output flies the
script. The target is kept for the episode: the output chooses it at the first step and
again only when a disc seen later blocks it. ``decided`` marks the steps whose output chose,
the only ones whose action PPO credits (``LocalTrainer.update``).

``shield: obstacles`` (ours) replaces an action whose move would end in, or could no longer
brake before, one of the no-fly discs the UAV observes by the nearest action that is clear
(the same candidate set and clearance rule as the scripted floors, ``feddpr_sim.scripted``).
It reads nothing but the UAV's own observation (position, velocity, hardware, the K nearest
discs), so it is what a vehicle could run on board. PPO's log-probabilities stay those of
the policy's own output: the adapter is part of the environment as the learner sees it.

Everything here is a pure function of (output, observation), vectorised over UAVs.
"""

from __future__ import annotations

import numpy as np

from feddpr_core.config import EnvConfig, ExperimentConfig, PPOConfig
from feddpr_sim.observation import ObservationLayout
from feddpr_sim.physics import BASE_COVERAGE_RADIUS_M, BASE_MAX_ACCEL_MPS2
from feddpr_sim.scripted import (BRAKE_CLEARANCE_M, CANDIDATE_ACTIONS, OBSTACLE_MARGIN_M,
                                 WAYPOINT_TIME_S, approach_velocity, densest_point)


# dash_detour: within this distance of the script's target the correction is ignored
DETOUR_HOLD_M = 10.0
# kmax_offset: an output of ±1 moves the script's target this far on each axis, and the
# target is the best point within SNAP_RADIUS_M of where that lands
OFFSET_RANGE_M = 75.0
SNAP_RADIUS_M = 15.0
# action spaces whose output acts only at some steps (``decided``): PPO credits those alone
STICKY_ACTION_SPACES = ("kmax_offset",)


class ActionAdapter:
    """Maps policy outputs (J, 2) to world actions (J, 2) given the observations (J, obs_dim)."""

    def __init__(self, env_cfg: EnvConfig, action_space: str = "acceleration",
                 shield: str = "none"):
        if action_space not in PPOConfig.ACTION_SPACES:
            raise ValueError(f"ppo.action_space: {action_space!r} is not one of "
                             f"{list(PPOConfig.ACTION_SPACES)}")
        if shield not in PPOConfig.SHIELDS:
            raise ValueError(f"ppo.shield: {shield!r} is not one of {list(PPOConfig.SHIELDS)}")
        self.cfg = env_cfg
        self.action_space, self.shield = action_space, shield
        layout = ObservationLayout(env_cfg)
        self._position = layout["position"].slice
        self._velocity = layout["velocity"].slice
        self._hardware = layout["hardware"].slice
        self._obstacles = layout["obstacles"].slice
        self._time = layout["time"].slice
        self._ues = layout["ue_relative_position"].slice
        # dash_residual: per row, the script's target (complex [m]) and the discs seen
        self._targets: np.ndarray | None = None
        self._seen_discs: list[dict] = []
        # per row, whether the last call's output chose the target (sticky action spaces)
        self.decided: np.ndarray | None = None

    @classmethod
    def for_config(cls, cfg: ExperimentConfig) -> "ActionAdapter":
        return cls(cfg.env, cfg.ppo.action_space, cfg.ppo.shield)

    @property
    def sticky(self) -> bool:
        """True when the output acts only at the steps ``decided`` marks."""
        return self.action_space in STICKY_ACTION_SPACES

    @property
    def identity(self) -> bool:
        """True when world actions are the policy's outputs, clipped (the paper's setting)."""
        return self.action_space == "acceleration" and self.shield == "none"

    def state(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decode (position, velocity, a_max) from the observation's normalised fields.

        Position (J,) complex [m], velocity (J,) complex [m/s], a_max (J,) [m/s²].
        """
        obs = np.asarray(obs, dtype=np.float64)
        half = 0.5 * self.cfg.map_size_m
        pos = (obs[:, self._position] + 1.0) * half
        vel = obs[:, self._velocity] * self.cfg.max_speed_mps
        amax = (obs[:, self._hardware][:, 2] + 1.0) * BASE_MAX_ACCEL_MPS2
        return pos[:, 0] + 1j * pos[:, 1], vel[:, 0] + 1j * vel[:, 1], amax

    def obstacles(self, obs: np.ndarray, here: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (centres (J, K) complex [m], radii (J, K) [m]) of the observed discs.

        Padding has radius 0 and is never an obstacle.
        """
        zones = np.asarray(obs, dtype=np.float64)[:, self._obstacles].reshape(len(obs), -1, 3)
        centres = here[:, None] + (zones[..., 0] + 1j * zones[..., 1]) * self.cfg.map_size_m
        return centres, zones[..., 2] * self.cfg.obstacle_radius_max_m

    def __call__(self, output: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """World actions (J, 2) float32 in [-1, 1] for the policy outputs ``output`` (J, 2)."""
        if self.identity:
            return np.clip(np.asarray(output, dtype=np.float32), -1.0, 1.0)
        output = np.clip(np.asarray(output, dtype=np.float64), -1.0, 1.0)
        here, vel, amax = self.state(obs)
        dt = self.cfg.step_s
        if self.action_space == "acceleration":
            ideal = output[:, 0] + 1j * output[:, 1]
            want = vel + amax * dt * ideal
        else:                      # a wanted velocity, reached in one step where a_j allows
            if self.action_space == "position":
                want = self._towards_waypoint(output, here, amax)
            elif self.action_space == "kmax_offset":
                want = self.kmax_offset_velocity(output, obs, here, amax)
            elif self.action_space in ("dash_residual", "dash_detour"):
                correction = (output[:, 0] + 1j * output[:, 1]) * self.cfg.max_speed_mps
                want = self.dash_velocity(obs, here, amax)
                if self.action_space == "dash_detour":       # the script alone holds the hover
                    correction = np.where(np.abs(self._targets - here) > DETOUR_HOLD_M,
                                          correction, 0j)
                want = want + correction
            else:
                want = (output[:, 0] + 1j * output[:, 1]) * self.cfg.max_speed_mps
            ideal = (want - vel) / (dt * amax)
        ideal = np.clip(ideal.real, -1, 1) + 1j * np.clip(ideal.imag, -1, 1)
        if self.shield == "obstacles":
            ideal = self._shielded(ideal, want, here, vel, amax, obs)
        return np.stack([ideal.real, ideal.imag], axis=-1).astype(np.float32)

    def _towards_waypoint(self, output, here, amax) -> np.ndarray:
        """Return the velocity that flies to the waypoint (u + 1) / 2 · L and stops on it.

        It flies as the densest_dash floor flies (scripted.approach_velocity).
        """
        return approach_velocity(self.waypoint(output) - here, self.cfg.max_speed_mps, amax,
                                 WAYPOINT_TIME_S)

    def waypoint(self, output: np.ndarray) -> np.ndarray:
        """(J,) complex [m]: the point the output (J, 2) names under ``position``."""
        return (output[:, 0] + 1.0 + 1j * (output[:, 1] + 1.0)) * (0.5 * self.cfg.map_size_m)

    def output_for_waypoint(self, point_m: np.ndarray) -> np.ndarray:
        """Return the output (J, 2) float32 that names the points ``point_m`` (J, 2) [m]."""
        return np.clip(2.0 * np.asarray(point_m, np.float64) / self.cfg.map_size_m - 1.0,
                       -1, 1).astype(np.float32)

    def dash_velocity(self, obs: np.ndarray, here: np.ndarray, amax: np.ndarray) -> np.ndarray:
        """(J,) complex [m/s]: the velocity densest_dash commands, from the observations alone.

        The target is the densest_point of the observed UEs, clear of every disc this row has
        seen in the episode; it is chosen at the episode's first step (time field 0) and again
        whenever a disc seen later covers it, as the script's would be had it known the disc.
        """
        obs = np.asarray(obs, dtype=np.float64)
        self._update_targets(obs, here, lambda row, centres, radii: self._densest_target(
            obs[row], here[row], here[row], centres, radii, cap=None, within_m=None))
        return approach_velocity(self._targets - here, self.cfg.max_speed_mps, amax,
                                 WAYPOINT_TIME_S)

    def kmax_offset_velocity(self, output: np.ndarray, obs: np.ndarray, here: np.ndarray,
                             amax: np.ndarray) -> np.ndarray:
        """(J,) complex [m/s]: fly to the target the output chose (``kmax_offset``).

        Where the output chooses (``decided``), the target is the point within SNAP_RADIUS_M
        of the script's target moved by u·OFFSET_RANGE_M whose disc holds the most observed
        UEs up to K_max, nearest that point among equals (the best clear point anywhere, if
        none near it is clear).
        """
        obs = np.asarray(obs, dtype=np.float64)
        offset = (output[:, 0] + 1j * output[:, 1]) * OFFSET_RANGE_M

        def choose(row, centres, radii):
            script = self._densest_target(obs[row], here[row], here[row], centres, radii,
                                          cap=self.cfg.k_max, within_m=None)
            return self._densest_target(obs[row], here[row], script + offset[row], centres,
                                        radii, cap=self.cfg.k_max, within_m=SNAP_RADIUS_M)

        self._update_targets(obs, here, choose)
        return approach_velocity(self._targets - here, self.cfg.max_speed_mps, amax,
                                 WAYPOINT_TIME_S)

    def _update_targets(self, obs: np.ndarray, here: np.ndarray, choose) -> None:
        """Keep per row the discs seen this episode, and re-choose blocked targets.

        ``choose(row, centres (M, 2), radii (M,))`` gives a row's new target; it is called
        at the episode's first step (time field 0) and when a disc seen now blocks the target.
        ``obs`` is float64 already (both callers convert it for their ``choose``).
        """
        rows = len(obs)
        if self._targets is None or len(self._targets) != rows:
            self._targets = np.zeros(rows, dtype=complex)
            self._seen_discs = [{} for _ in range(rows)]
        self.decided = np.zeros(rows, dtype=bool)
        centres, radii = self.obstacles(obs, here)
        starting = obs[:, self._time][:, 0] == 0.0
        for row in range(rows):
            seen = self._seen_discs[row]
            if starting[row]:
                seen.clear()
            blocked = False
            for c, r in zip(centres[row], radii[row]):
                if r <= 0:
                    continue
                # a disc is known by its centre and radius, rounded below float32's noise
                seen.setdefault((round(c.real, 2), round(c.imag, 2), round(r, 2)), (c, r))
                blocked |= abs(self._targets[row] - c) - r < OBSTACLE_MARGIN_M
            if starting[row] or blocked:
                discs = list(seen.values())
                known_centres = np.array([[c.real, c.imag] for c, _ in discs]).reshape(-1, 2)
                known_radii = np.array([r for _, r in discs])
                self._targets[row] = choose(row, known_centres, known_radii)
                self.decided[row] = True

    def _densest_target(self, obs_row: np.ndarray, here: complex, near: complex,
                        centres: np.ndarray, radii: np.ndarray, cap: int | None,
                        within_m: float | None) -> complex:
        """Return the densest_point of one row's observed UEs, clear of the given discs.

        Ties go to the point nearest ``near``; with ``within_m``, only points that close to
        ``near`` compete, unless none of them is clear.
        """
        cfg = self.cfg
        ues = here + (obs_row[self._ues][0::2] + 1j * obs_row[self._ues][1::2]) * cfg.map_size_m
        radius = (obs_row[self._hardware][1] + 1.0) * BASE_COVERAGE_RADIUS_M
        point = densest_point(cfg.map_size_m, np.stack([ues.real, ues.imag], -1), radius,
                              centres, radii, np.array([near.real, near.imag]), cap,
                              within_m)
        return complex(point[0], point[1])

    def _shielded(self, ideal, want, here, vel, amax, obs) -> np.ndarray:
        """Return the wanted action if its move stays clear, else the best clear candidate.

        The wanted action where its move stays clear of every observed disc by
        BRAKE_CLEARANCE_M plus the braking distance at the new speed; else the clear candidate
        whose new velocity is nearest the wanted one; else the one with most clearance.
        """
        cfg, dt = self.cfg, self.cfg.step_s
        actions = np.concatenate([ideal[:, None], np.broadcast_to(
            CANDIDATE_ACTIONS, (len(ideal), len(CANDIDATE_ACTIONS)))], axis=1)          # (J, M)
        new_vel = vel[:, None] + (amax * dt)[:, None] * actions
        speed = np.abs(new_vel)
        new_vel = np.where(speed > cfg.max_speed_mps,
                           new_vel / np.maximum(speed, 1e-12) * cfg.max_speed_mps, new_vel)
        end = here[:, None] + new_vel * dt
        end = np.clip(end.real, 0, cfg.map_size_m) + 1j * np.clip(end.imag, 0, cfg.map_size_m)
        move = end - here[:, None]                                          # (J, M)
        centres, radii = self.obstacles(obs, here)                          # (J, K)
        to_c = (centres - here[:, None])[:, None, :]                        # (J, 1, K)
        m = move[:, :, None]
        t = np.clip((to_c * np.conj(m)).real / np.maximum(np.abs(m) ** 2, 1e-12), 0, 1)
        gap = np.abs(to_c - t * m) - radii[:, None, :]                      # (J, M, K)
        gap = np.where(radii[:, None, :] > 0, gap, np.inf)
        clearance = gap.min(axis=2)
        safe = clearance > BRAKE_CLEARANCE_M + 0.5 * np.abs(new_vel) ** 2 / amax[:, None]
        miss = np.abs(new_vel - want[:, None])
        best = np.where(safe[:, 0], 0,
                        np.where(safe.any(axis=1), np.argmin(np.where(safe, miss, np.inf), 1),
                                 np.argmax(clearance, axis=1)))
        return actions[np.arange(len(ideal)), best]

    def output_for(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Return the policy output that asks for the world action ``action`` (J, 2) in this state.

        The inverse map, for cloning a script's actions (feddpr_agents.imitation).
        """
        action = np.asarray(action, dtype=np.float64)
        if self.action_space == "acceleration":
            return action.astype(np.float32)
        if self.action_space == "position":
            raise ValueError("under ppo.action_space position a script's action names no "
                             "waypoint: use output_for_waypoint")
        if self.action_space == "kmax_offset":
            raise ValueError("under ppo.action_space kmax_offset a zero output already flies "
                             "the kmax_dash script: start from ppo.init_from none")
        here, vel, amax = self.state(obs)
        reached = vel + amax * self.cfg.step_s * (action[:, 0] + 1j * action[:, 1])
        if self.action_space in ("dash_residual", "dash_detour"):
            reached = reached - self.dash_velocity(obs, here, amax)
        u = reached / self.cfg.max_speed_mps
        return np.clip(np.stack([u.real, u.imag], axis=-1), -1, 1).astype(np.float32)
