"""FleetWorld: the J task areas of the paper's section 2, stepped together with numpy.

One ``step`` advances every UAV of the fleet with array operations (no Python loop over UAVs or
UEs). The world holds no hidden random state: ``reset(seed)`` draws start positions and no-fly
zones from generators seeded by ``seed`` and the UAV id, and ``step`` is deterministic, so the
same seed gives the same trajectories. docs/simulator.md explains every modelling choice.

Order of one step, for each UAV j (paper eqs (4)-(10)):
1. action: non-finite entries -> 0 (NaN) / +-1 (+-inf), then clipped to [-1, 1]^2; an inactive
   UAV ignores its action and brakes towards hover (acceleration -v / dt, norm capped at a_j).
2. v <- v + a_j * action * dt, its norm capped at V_max (eq. (4)).
3. p <- clip(p + v dt, 0, L) (eq. (5)); a velocity component pointing out of the area is
   zeroed at the edge.
4. if the segment from the old to the new position enters a no-fly zone, the UAV stays where it
   was with zero velocity and its collision flag is raised.
5. energy E = P(||v(t+1)||) dt with the speed after steps 2-4 (eq. (6)).
6. each UE adds ue_data_per_step_kb to its backlog; the K_max covered UEs with the highest AoI
   (ties: lower UE index first) are served: AoI reset to 0 (eq. (7)), data credited.
7. reward (10) with the served-set mean AoI after the update.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from feddpr_core.config import EnvConfig

from .observation import ObservationBuilder, ObservationLayout, hardware_features
from . import native, physics
from .physics import HardwareProfile, hardware_for_ids

# Domain tags of the seed streams, so that the UE layout and the episode draws never share one
# stream even when ue_layout_seed equals an episode seed.
_UE_LAYOUT_STREAM = 0
_EPISODE_STREAM = 1
_EPISODE_UE_STREAM = 2     # env.ue_layout "per_episode": the layout drawn from the episode seed
# A no-fly zone's edge keeps at least this distance from a UAV's start position.
START_CLEARANCE_M = 1.0
# Rejection sampling of no-fly zones: candidates drawn per round and rounds allowed per UAV.
_OBSTACLE_BATCH = 64
_OBSTACLE_MAX_ROUNDS = 200


def episode_seed(base_seed: int, episode_index: int) -> int:
    """Reset seed of episode ``episode_index`` of a run seeded ``base_seed`` (in [0, 2^63))."""
    for name, value in (("base_seed", base_seed), ("episode_index", episode_index)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    state = np.random.SeedSequence([int(base_seed), int(episode_index)]).generate_state(
        1, np.uint64)[0]
    return int(state >> np.uint64(1))


def _stream(seed: int, tag: int, uav_id: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(tag, int(uav_id))))


def _readonly(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


class StepInfo(NamedTuple):
    """Per-step outcome; every array is (J,) unless noted, and owned by the caller."""

    energy_j: np.ndarray             # E_j(t) = P(||v(t+1)||) dt
    data_kb: np.ndarray              # D_j(t), KB processed this step
    num_served: np.ndarray           # n_task, int
    aoi_served_mean_s: np.ndarray    # mean AoI over UEs served at least once (0 if none)
    aoi_all_mean_s: np.ndarray       # mean AoI over all N UEs of the area
    collision: np.ndarray            # bool: the move entered a no-fly zone
    position_m: np.ndarray           # (J, 2) after the step
    velocity_mps: np.ndarray         # (J, 2) after the step
    active: np.ndarray               # bool: the UAV followed its action
    served_ue_mask: np.ndarray       # (J, N) bool: UEs served this step


class StepResult(NamedTuple):
    obs: np.ndarray      # (J, obs_dim) float32
    reward: np.ndarray   # (J,) float64, eq. (10)
    done: bool           # True after env.episode_steps steps
    info: StepInfo


class UavEpisodeMetrics(NamedTuple):
    """Per-UAV arrays (J,) of the episode so far."""

    energy_efficiency_kbits_per_j: np.ndarray  # 8 * data / energy (0 before any energy)
    avg_aoi_s: np.ndarray                      # time average of the served-set mean AoI
    avg_aoi_all_s: np.ndarray                  # time average of the all-UE mean AoI
    cumulative_reward: np.ndarray              # sum of rewards
    total_energy_j: np.ndarray
    total_data_kb: np.ndarray
    collisions: np.ndarray                     # int count


class FleetEpisodeMetrics(NamedTuple):
    """Fleet scalars of the episode so far."""

    energy_efficiency_kbits_per_j: float  # eq. (8): 8 * sum data / sum energy over the fleet
    avg_aoi_s: float                      # mean over UAVs of the per-UAV avg_aoi_s
    avg_aoi_all_s: float                  # mean over UAVs of the per-UAV avg_aoi_all_s
    cumulative_reward: float              # mean over UAVs of the per-UAV cumulative reward
    total_energy_j: float                 # sum over UAVs
    total_data_kb: float                  # sum over UAVs
    collisions: int                       # sum over UAVs


class EpisodeMetrics(NamedTuple):
    steps: int
    per_uav: UavEpisodeMetrics
    fleet: FleetEpisodeMetrics


class FleetWorld:
    """All task areas of a fleet, stepped together.

    ``uav_ids`` (1-based, default 1..env.num_uavs) selects which UAVs of eqs (1)-(3) the world
    holds; every area's layout depends only on its own id and the seeds, so the single-UAV
    Gymnasium view of UAV j sees exactly what UAV j sees in the full fleet. Row ``r`` of every
    (J, ...) array belongs to UAV ``uav_ids[r]``.

    Internally planar points and vectors are complex numbers (x + iy): a norm is one ``abs``
    and the interleaved (x, y) arrays the public properties return are zero-copy views.
    """

    action_dim = 2

    def __init__(self, env_cfg: EnvConfig, uav_ids: Sequence[int] | None = None) -> None:
        if not isinstance(env_cfg, EnvConfig):
            raise TypeError(f"env_cfg must be an EnvConfig, got {type(env_cfg).__name__}")
        self.cfg = env_cfg
        ids = np.arange(1, env_cfg.num_uavs + 1) if uav_ids is None else np.asarray(uav_ids)
        self._hardware = hardware_for_ids(ids, env_cfg.heterogeneity_alpha)
        if len(set(ids.tolist())) != ids.size or ids.max() > env_cfg.num_uavs:
            raise ValueError(f"uav_ids must be distinct members of 1..env.num_uavs "
                             f"({env_cfg.num_uavs}), got {ids.tolist()}")
        self.uav_ids: tuple[int, ...] = tuple(int(i) for i in ids)
        self.num_uavs = j = len(self.uav_ids)
        self.layout = ObservationLayout(env_cfg)
        self.obs_dim = self.layout.obs_dim
        self._builder = ObservationBuilder(self.layout, env_cfg, hardware_features(self._hardware))

        # Per-UAV constants of the step, shaped for broadcasting.
        self._max_accel_mps2 = np.asarray(self._hardware.max_accel_mps2, dtype=np.float64)
        self._coverage_col_m = np.asarray(self._hardware.coverage_radius_m)[:, None]
        area = np.asarray(self._hardware.rotor_area_m2, dtype=np.float64)
        self._parasite_coeff = (0.5 * physics.FUSELAGE_DRAG_RATIO * physics.AIR_DENSITY_KG_PER_M3
                                * physics.ROTOR_SOLIDITY * area)
        self._blade_coeff = 3.0 * physics.BLADE_PROFILE_POWER_W / physics.ROTOR_TIP_SPEED_MPS ** 2
        self._induced_coeff = 1.0 / (2.0 * physics.MEAN_ROTOR_INDUCED_VELOCITY_MPS ** 2)
        self._rows_col = np.arange(j)[:, None]
        self._backlog_rule = env_cfg.service_rule == "backlog"

        n = env_cfg.num_ues
        layout = np.empty((j, n, 2))
        for row, uav_id in enumerate(self.uav_ids):  # once per world, not per step
            layout[row] = _stream(env_cfg.ue_layout_seed, _UE_LAYOUT_STREAM, uav_id).uniform(
                0.0, env_cfg.map_size_m, size=(n, 2))
        self._ue_c = layout.view(np.complex128)[..., 0].copy()
        self._has_episode = False
        self._init_step_constants()

    def _init_step_constants(self) -> None:
        """0-d arrays of the step's scalar constants and persistent work buffers.

        A 0-d float64 array gives a ufunc the same operand (and so the same bits) as the Python
        float it replaces, without numpy's per-call conversion of a Python scalar.
        """
        cfg, j, n = self.cfg, self.num_uavs, self.cfg.num_ues

        def c(value, dtype=np.float64):
            return np.array(value, dtype=dtype)

        self._c_zero, self._c_one, self._c_minus_one = c(0.0), c(1.0), c(-1.0)
        self._c_one_int = c(1, np.int64)
        self._c_dt = c(cfg.step_s)
        self._c_max_speed = c(cfg.max_speed_mps)
        self._c_map_size = c(cfg.map_size_m)
        self._c_tiny_move = c(1e-30)
        self._c_induced_coeff = c(self._induced_coeff)
        self._c_blade_coeff = c(self._blade_coeff)
        self._c_induced_w = c(physics.INDUCED_POWER_W)
        self._c_blade_w = c(physics.BLADE_PROFILE_POWER_W)
        self._c_ue_data = c(cfg.ue_data_per_step_kb)
        self._c_service_kb = c(cfg.data_per_service_kb)
        self._c_inv_num_ues = c(1.0 / cfg.num_ues)
        self._c_w_task = c(cfg.reward_task_weight)
        self._c_w_energy = c(cfg.reward_energy_weight)
        self._c_w_aoi = c(cfg.reward_aoi_weight)
        self._c_w_collision = c(cfg.reward_collision_weight)
        self._unit_dt = cfg.step_s == 1.0
        self._k_max = cfg.k_max
        self._episode_steps = cfg.episode_steps
        self._action_shape = (j, 2)
        # Work buffers (never handed out).
        self._w_speed = np.empty(j)
        self._w_tmp = np.empty(j)
        self._w_tmp2 = np.empty(j)
        self._w_move = np.empty(j, dtype=np.complex128)
        self._w_move_col = self._w_move[:, None]
        self._w_move_len = np.empty(j)
        self._w_move_len_col = self._w_move_len[:, None]
        self._w_ue_rel = np.empty((j, n), dtype=np.complex128)
        self._w_ue_dist = np.empty((j, n))
        self._w_ue_cov = np.empty((j, n), dtype=bool)
        self._w_backlog = np.empty((j, n))
        # The C step (native/fleet_step.c) where it gives the numpy step's bits: unit time
        # step, so that AoI stays integer-valued and every row sum of the step is exact.
        self._native = native.load() if cfg.step_s == 1.0 else None
        self._native_static: tuple | None = None

    # ----------------------------------------------------------------- read-only state
    def _points(self, complex_array: np.ndarray) -> np.ndarray:
        """Read-only (..., 2) float view of a complex array."""
        return _readonly(complex_array[..., None].view(np.float64))

    @property
    def step_index(self) -> int:
        return self._step_index if self._has_episode else 0

    @property
    def done(self) -> bool:
        return self._has_episode and self._step_index >= self.cfg.episode_steps

    @property
    def hardware(self) -> HardwareProfile:
        return HardwareProfile(*(_readonly(np.asarray(a)) for a in self._hardware))

    @property
    def rotor_area_m2(self) -> np.ndarray:
        return _readonly(np.asarray(self._hardware.rotor_area_m2))

    @property
    def coverage_radius_m(self) -> np.ndarray:
        return _readonly(np.asarray(self._hardware.coverage_radius_m))

    @property
    def max_accel_mps2(self) -> np.ndarray:
        return _readonly(self._max_accel_mps2)

    @property
    def ue_positions_m(self) -> np.ndarray:
        """(J, N, 2) stationary UE positions."""
        return self._points(self._ue_c)

    @property
    def position_m(self) -> np.ndarray:
        """(J, 2)."""
        return self._points(self._require_episode()._pos_c)

    @property
    def velocity_mps(self) -> np.ndarray:
        """(J, 2)."""
        return self._points(self._require_episode()._vel_c)

    @property
    def ue_aoi_s(self) -> np.ndarray:
        """(J, N) AoI of every UE."""
        return _readonly(self._require_episode()._aoi_s)

    @property
    def ue_served_ever(self) -> np.ndarray:
        """(J, N) bool: served at least once this episode (the set S(t) of the paper)."""
        return _readonly(self._require_episode()._served_ever)

    @property
    def ue_backlog_kb(self) -> np.ndarray:
        """(J, N) data generated and not yet processed.

        Tracked under service_rule "backlog" only (all zeros under "paper", where every service
        is credited 50 KB).
        """
        return _readonly(self._require_episode()._backlog_kb)

    @property
    def obstacle_centers_m(self) -> np.ndarray:
        """(J, M, 2), padded: slots at or beyond ``obstacle_count[r]`` hold zeros."""
        return self._points(self._require_episode()._obst_c)

    @property
    def obstacle_radii_m(self) -> np.ndarray:
        """(J, M), padded with radius 0."""
        return _readonly(self._require_episode()._obst_r)

    @property
    def obstacle_count(self) -> np.ndarray:
        """(J,) int: no-fly zones in each area this episode."""
        return _readonly(self._require_episode()._obst_count)

    def obstacles(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """(centres (n, 2), radii (n,)) of the no-fly zones of the UAV in row ``row``."""
        self._require_episode()
        count = int(self._obst_count[row])
        return self.obstacle_centers_m[row, :count], self.obstacle_radii_m[row, :count]

    # ----------------------------------------------------------------- episode
    def reset(self, seed: int, start_m=None) -> np.ndarray:
        """Start an episode from ``seed``; returns obs.

        UAV starts and no-fly zones (and, with env.ue_layout "per_episode", the UE layout) are
        drawn from ``seed``. ``start_m`` (J, 2) [m], where the UAVs are (the digital twin's
        vehicles), replaces the drawn starts; the no-fly zones then keep clear of it.
        """
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        cfg, j, n = self.cfg, self.num_uavs, self.cfg.num_ues
        if start_m is not None:
            start_m = np.array(start_m, dtype=np.float64)
            if start_m.shape != (j, 2) or not np.isfinite(start_m).all():
                raise ValueError(f"start_m must be finite with shape ({j}, 2)")
            start_m = np.clip(start_m, 0.0, cfg.map_size_m)
        starts = np.empty((j, 2))
        centers_per_uav, radii_per_uav = [], []
        for row, uav_id in enumerate(self.uav_ids):  # reset only, not the step's hot path
            rng = _stream(int(seed), _EPISODE_STREAM, uav_id)
            starts[row] = rng.uniform(0.0, cfg.map_size_m, size=2)   # drawn either way
            if start_m is not None:
                starts[row] = start_m[row]
            centers, radii = self._draw_obstacles(rng, starts[row], uav_id)
            centers_per_uav.append(centers)
            radii_per_uav.append(radii)
        self._install_obstacles(centers_per_uav, radii_per_uav)
        if cfg.ue_layout == "per_episode":
            layout = np.stack([_stream(int(seed), _EPISODE_UE_STREAM, uav_id).uniform(
                0.0, cfg.map_size_m, size=(n, 2)) for uav_id in self.uav_ids])
            self._ue_c = layout.view(np.complex128)[..., 0].copy()
        self._pos_c = starts.view(np.complex128)[:, 0].copy()
        self._vel_c = np.zeros(j, dtype=np.complex128)
        self._aoi_s = np.zeros((j, n))
        self._served_ever = np.zeros((j, n), dtype=bool)
        self._backlog_kb = np.zeros((j, n))
        self._step_index = 0
        # Episode sums, one row each, added to by one operation per step (see ``step``).
        self._sums = np.zeros((5, j))
        (self._sum_energy_j, self._sum_data_kb, self._sum_aoi_served_s, self._sum_aoi_all_s,
         self._sum_reward) = self._sums
        self._num_collisions = np.zeros(j, dtype=np.int64)
        self._has_episode = True
        self._bind_native()
        return self.observe()

    def _draw_obstacles(self, rng: np.random.Generator, start_m: np.ndarray,
                        uav_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw the no-fly zones by rejection sampling.

        Zones whose edge is within START_CLEARANCE_M of the start are redrawn, in batches, for a
        bounded number of rounds.
        """
        cfg = self.cfg
        count = int(rng.integers(cfg.obstacles_min, cfg.obstacles_max + 1))
        centers, radii = np.empty((0, 2)), np.empty(0)
        for _ in range(_OBSTACLE_MAX_ROUNDS):
            if len(radii) >= count:
                break
            cand_c = rng.uniform(0.0, cfg.map_size_m, size=(_OBSTACLE_BATCH, 2))
            cand_r = rng.uniform(cfg.obstacle_radius_min_m, cfg.obstacle_radius_max_m,
                                 size=_OBSTACLE_BATCH)
            clear = np.hypot(*(cand_c - start_m).T) > cand_r + START_CLEARANCE_M
            centers = np.concatenate([centers, cand_c[clear]])
            radii = np.concatenate([radii, cand_r[clear]])
        if len(radii) < count:
            raise RuntimeError(
                f"could not place {count} no-fly zones clear of UAV {uav_id}'s start in "
                f"{_OBSTACLE_MAX_ROUNDS * _OBSTACLE_BATCH} tries; lower env.obstacles_max or "
                f"env.obstacle_radius_max_m relative to env.map_size_m")
        return centers[:count], radii[:count]

    def _install_obstacles(self, centers_per_uav: Sequence[np.ndarray],
                           radii_per_uav: Sequence[np.ndarray]) -> None:
        counts = np.array([len(r) for r in radii_per_uav], dtype=np.int64)
        width = max(int(counts.max(initial=0)), self.cfg.obstacles_max, 1)
        centers_m = np.zeros((self.num_uavs, width, 2))
        radii_m = np.zeros((self.num_uavs, width))
        for row, (c, r) in enumerate(zip(centers_per_uav, radii_per_uav)):
            centers_m[row, :len(r)] = c
            radii_m[row, :len(r)] = r
        self._obst_c = centers_m.view(np.complex128)[..., 0].copy()
        self._obst_r = radii_m
        self._obst_count = counts
        self._w_frame = np.empty(self._obst_c.shape, dtype=np.complex128)
        self._w_along = np.empty(radii_m.shape)
        self._w_frame_dist = np.empty(radii_m.shape)
        self._w_hit = np.empty(radii_m.shape, dtype=bool)
        self._builder.set_obstacles(centers_m, radii_m)

    def _require_episode(self) -> "FleetWorld":
        if not self._has_episode:
            raise RuntimeError("no episode: call reset(seed) first")
        return self

    def _require_open_step(self) -> None:
        """Raise unless the episode can take another step (step and step_measured)."""
        self._require_episode()
        if self._step_index >= self._episode_steps:
            raise RuntimeError(f"episode is done after {self._episode_steps} steps; "
                               f"call reset(seed) before stepping again")

    def observe(self) -> np.ndarray:
        """Observation (J, obs_dim) float32 of the current state (what reset/step return)."""
        self._require_episode()
        ue_rel = np.subtract(self._ue_c, self._pos_c[:, None], out=self._w_ue_rel)
        in_cov = np.less_equal(np.abs(ue_rel, out=self._w_ue_dist), self._coverage_col_m,
                               out=self._w_ue_cov)
        return self._observation(ue_rel, in_cov)

    def _observation(self, ue_rel_c: np.ndarray, in_coverage: np.ndarray) -> np.ndarray:
        return self._builder.build(
            position_c=self._pos_c, velocity_c=self._vel_c, step_index=self._step_index,
            ue_relative_c=ue_rel_c, ue_aoi_s=self._aoi_s, ue_in_coverage=in_coverage)

    def _power_w(self, speed_mps: np.ndarray) -> np.ndarray:
        """Equation (6) for this fleet, with per-UAV constants folded in (hot path)."""
        speed_sq = speed_mps * speed_mps
        x = speed_sq * self._induced_coeff
        induced_w = physics.INDUCED_POWER_W * np.sqrt(1.0 / (np.hypot(1.0, x) + x))
        return (physics.BLADE_PROFILE_POWER_W + induced_w
                + speed_sq * (self._blade_coeff + self._parasite_coeff * speed_mps))

    def _segment_hits(self, old_position, new_position) -> np.ndarray:
        """Return (J,) bool: whether each UAV's move old -> new enters a no-fly zone."""
        zero, one = self._c_zero, self._c_one
        # Does the segment old -> new come closer to a centre than its radius?
        # In the frame where the segment is [0, 1] on the real axis (divide by the move), the
        # distance to the segment is |z - clip(Re z, 0, 1)| times the move's length. A UAV that
        # does not move gets a 1e-30 m move, which reduces the test to its position.
        move = np.subtract(new_position, old_position, out=self._w_move)
        move += self._c_tiny_move
        np.abs(move, out=self._w_move_len)   # read below through _w_move_len_col
        # frame = (centres - old position) / move; the observation of the previous step
        # computed centres - old position already (same operands, same bits).
        frame = self._builder.obstacle_offsets_for(old_position)
        if frame is None:
            frame = np.subtract(self._obst_c, old_position[:, None], out=self._w_frame)
        frame /= self._w_move_col
        frame_real = frame.real
        along = np.maximum(frame_real, zero, out=self._w_along)
        np.minimum(along, one, out=along)
        frame_real -= along
        frame_dist = np.abs(frame, out=self._w_frame_dist)
        frame_dist *= self._w_move_len_col
        collision = np.logical_or.reduce(
            np.less(frame_dist, self._obst_r, out=self._w_hit), axis=1)
        return collision

    def step(self, actions, active=None) -> StepResult:
        """Advance every UAV by one step; see the module docstring for the order.

        Hot path: scalar constants are cached 0-d arrays and temporaries live in persistent
        buffers (``out=``); every operation, operand and order is the reference one, so the
        numbers are bit-for-bit those of the plain expressions in the comments.
        """
        self._require_open_step()
        j = self.num_uavs
        one, zero = self._c_one, self._c_zero

        if self._native_static is not None and (active is None or np.all(active)):
            action = np.ascontiguousarray(actions, dtype=np.float64)   # read, not written
            if action.shape != self._action_shape:
                raise ValueError(f"actions must have shape ({j}, 2), got {action.shape}")
            active_mask = np.ones(j, dtype=bool)
            if active is not None and np.shape(active) != (j,):
                raise ValueError(f"active must have shape ({j},), got {np.shape(active)}")
            return self._step_native(action, active_mask)

        # 1. Action: a C-ordered float64 copy (the caller's array is untouched), made finite.
        action = np.array(actions, dtype=np.float64, order="C")
        if action.shape != self._action_shape:
            raise ValueError(f"actions must have shape ({j}, 2), got {action.shape}")
        if not math.isfinite(np.add.reduce(action, axis=None)):  # NaN or inf somewhere
            np.nan_to_num(action, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        np.maximum(action, self._c_minus_one, out=action)
        np.minimum(action, one, out=action)
        accel = action.view(np.complex128)[:, 0]
        accel *= self._max_accel_mps2

        velocity = self._vel_c
        if active is None:
            active_mask = np.ones(j, dtype=bool)
        else:
            active_mask = np.array(active, dtype=bool)
            if active_mask.shape != (j,):
                raise ValueError(f"active must have shape ({j},), got {active_mask.shape}")
            if not active_mask.all():
                # Brake towards hover: the acceleration that stops in one step, capped at a_j.
                brake = velocity * (-1.0 / self.cfg.step_s)
                brake *= self._max_accel_mps2 / np.maximum(np.abs(brake), self._max_accel_mps2)
                accel = np.where(active_mask, accel, brake)

        # 2. Eq. (4): velocity update; the norm of the velocity is capped at V_max:
        #    v' = v + a dt;  v' *= V_max / max(|v'|, V_max)
        new_velocity = velocity + (accel if self._unit_dt else accel * self._c_dt)
        cap = np.abs(new_velocity, out=self._w_speed)
        np.maximum(cap, self._c_max_speed, out=cap)
        np.divide(self._c_max_speed, cap, out=cap)
        new_velocity *= cap

        # 3. Eq. (5): position clipped to the area; an outward velocity component dies there.
        old_position = self._pos_c
        new_position = old_position + (new_velocity if self._unit_dt
                                       else new_velocity * self._c_dt)
        flat_position = new_position.view(np.float64)
        clipped = np.maximum(flat_position, zero)
        np.minimum(clipped, self._c_map_size, out=clipped)
        outside = clipped != flat_position
        if True in outside.tolist():  # (for J-sized masks tolist beats a numpy reduction)
            new_velocity.view(np.float64)[outside] = 0.0
            flat_position[:] = clipped

        # 4. No-fly zones (_segment_hits); a move that hits one is undone.
        collision = self._segment_hits(old_position, new_position)
        if True in collision.tolist():
            new_position[collision] = old_position[collision]
            new_velocity[collision] = 0.0

        return self._serve(new_position, new_velocity, collision, active_mask)

    def step_measured(self, position_m, velocity_mps, active=None) -> StepResult:
        """Advance one step with measured positions and velocities: the digital twin.

        Real vehicles flew the step; their measured state (J, 2) [m, m/s, task-area ENU]
        replaces steps 1-3, clipped to the area. A move that crossed a no-fly zone counts a
        collision, but is not undone: the vehicle is where it was measured. Energy, service,
        AoI and reward (steps 5-7) are the model's, from the measured speed. ``active`` only
        labels the UAVs in the step's info; a measured vehicle is never braked by the model.
        """
        self._require_open_step()
        j = self.num_uavs
        position = np.array(position_m, dtype=np.float64, order="C")
        velocity = np.array(velocity_mps, dtype=np.float64, order="C")
        for name, arr in (("position_m", position), ("velocity_mps", velocity)):
            if arr.shape != (j, 2) or not np.isfinite(arr).all():
                raise ValueError(f"{name} must be finite with shape ({j}, 2), got {arr.shape}")
        np.clip(position, 0.0, self.cfg.map_size_m, out=position)
        new_position = position.view(np.complex128)[:, 0].copy()
        new_velocity = velocity.view(np.complex128)[:, 0].copy()
        collision = self._segment_hits(self._pos_c, new_position).copy()
        active_mask = np.ones(j, dtype=bool) if active is None else np.array(active, dtype=bool)
        return self._serve(new_position, new_velocity, collision, active_mask)

    def _serve(self, new_position, new_velocity, collision, active_mask) -> StepResult:
        """Run steps 5-7 of a step whose new positions and velocities are known."""
        j = self.num_uavs
        one = self._c_one
        # Per-UAV outputs of the step, one row each, so the episode sums take one addition.
        rows = np.empty((5, j))
        energy_j, data_kb, aoi_served_mean, aoi_all_mean, reward = rows

        # 5. Eq. (6): energy of the step from the speed after the update (see _power_w):
        #    E = (P_b + P_i sqrt(1 / (hypot(1, x) + x)) + V^2 (c_b + c_p V)) dt, x = V^2 c_i
        speed = np.abs(new_velocity, out=self._w_speed)
        speed_sq = np.multiply(speed, speed, out=self._w_tmp)
        x = np.multiply(speed_sq, self._c_induced_coeff, out=self._w_tmp2)
        induced = np.hypot(one, x, out=energy_j)
        induced += x
        np.divide(one, induced, out=induced)
        np.sqrt(induced, out=induced)
        induced *= self._c_induced_w
        induced += self._c_blade_w
        drag = np.multiply(self._parasite_coeff, speed, out=self._w_tmp2)
        drag += self._c_blade_coeff
        drag *= speed_sq
        energy_j += drag
        if not self._unit_dt:
            energy_j *= self._c_dt

        # 6. Eq. (7): serve the K_max covered UEs with the highest AoI.
        ue_rel = np.subtract(self._ue_c, new_position[:, None], out=self._w_ue_rel)
        in_cov = np.less_equal(np.abs(ue_rel, out=self._w_ue_dist), self._coverage_col_m)
        num_served = np.add.reduce(in_cov, axis=1)
        if max(num_served.tolist()) > self._k_max:
            # Stable sort on -AoI with uncovered UEs last: ties go to the lower UE index.
            order = np.where(in_cov, -self._aoi_s, 1.0).argsort(
                axis=1, kind="stable")[:, :self._k_max]
            served = np.zeros(in_cov.shape, dtype=bool)
            served[self._rows_col, order] = in_cov[self._rows_col, order]
            num_served = served.sum(axis=1)
        else:
            served = in_cov

        if self._backlog_rule:
            # Generation first, then a served UE yields at most what it has queued.
            backlog = self._backlog_kb
            backlog += self._c_ue_data
            processed = np.minimum(backlog, self._c_service_kb, out=self._w_backlog)
            processed *= served
            backlog -= processed
            np.add.reduce(processed, axis=1, out=data_kb)
        else:
            np.multiply(num_served, self._c_service_kb, out=data_kb)

        aoi = self._aoi_s
        aoi += self._c_dt
        np.copyto(aoi, 0.0, where=served)
        served_ever = self._served_ever
        np.logical_or(served_ever, served, out=served_ever)
        # mean over the served-at-least-once set: sum(AoI where served_ever) / max(count, 1)
        np.add.reduce(aoi, axis=1, where=served_ever, out=aoi_served_mean)
        count = np.add.reduce(served_ever, axis=1)
        np.maximum(count, self._c_one_int, out=count)
        aoi_served_mean /= count
        np.add.reduce(aoi, axis=1, out=aoi_all_mean)
        aoi_all_mean *= self._c_inv_num_ues

        # 7. Eq. (10): reward = w_t n - w_E E - w_A AoI - w_c collision (left to right).
        np.multiply(num_served, self._c_w_task, out=reward)
        term = np.multiply(energy_j, self._c_w_energy, out=self._w_tmp)
        reward -= term
        np.multiply(aoi_served_mean, self._c_w_aoi, out=term)
        reward -= term
        np.multiply(collision, self._c_w_collision, out=term)
        reward -= term

        self._pos_c = new_position
        self._vel_c = new_velocity
        self._step_index += 1
        self._sums += rows
        self._num_collisions += collision

        obs = self._observation(ue_rel, in_cov)
        info = StepInfo(energy_j, data_kb, num_served, aoi_served_mean, aoi_all_mean, collision,
                        new_position.view(np.float64).reshape(j, 2).copy(),
                        new_velocity.view(np.float64).reshape(j, 2).copy(),
                        active_mask, served)
        return StepResult(obs, reward, self._step_index >= self._episode_steps, info)

    def episode_metrics(self) -> EpisodeMetrics:
        """Metrics of the episode so far (zeros before the first step)."""
        self._require_episode()
        steps = self._step_index
        per_step = 1.0 / max(steps, 1)
        energy, data = self._sum_energy_j.copy(), self._sum_data_kb.copy()
        ee = np.where(energy > 0.0, 8.0 * data / np.where(energy > 0.0, energy, 1.0), 0.0)
        per_uav = UavEpisodeMetrics(
            energy_efficiency_kbits_per_j=ee, avg_aoi_s=self._sum_aoi_served_s * per_step,
            avg_aoi_all_s=self._sum_aoi_all_s * per_step,
            cumulative_reward=self._sum_reward.copy(), total_energy_j=energy, total_data_kb=data,
            collisions=self._num_collisions.copy())
        total_energy = float(energy.sum())
        fleet = FleetEpisodeMetrics(
            energy_efficiency_kbits_per_j=8.0 * float(data.sum()) / total_energy
            if total_energy > 0.0 else 0.0,
            avg_aoi_s=float(per_uav.avg_aoi_s.mean()),
            avg_aoi_all_s=float(per_uav.avg_aoi_all_s.mean()),
            cumulative_reward=float(per_uav.cumulative_reward.mean()),
            total_energy_j=total_energy, total_data_kb=float(data.sum()),
            collisions=int(per_uav.collisions.sum()))
        return EpisodeMetrics(steps=steps, per_uav=per_uav, fleet=fleet)

    # ----------------------------------------------------------------- scenario hook
    def set_state(self, *, position_m=None, velocity_mps=None, ue_positions_m=None,
                  ue_aoi_s=None, ue_served_ever=None, ue_backlog_kb=None,
                  obstacles: Sequence[tuple] | None = None) -> np.ndarray:
        """Overwrite parts of the current episode's state (tests, scripted scenarios).

        Call after ``reset``. Arrays take the shapes of the read-only properties;
        ``obstacles`` is one ``(centres (n, 2), radii (n,))`` pair per UAV. The step counter
        and the episode metrics are kept. Raises ValueError on a shape, a non-finite value, a
        position outside the area, a speed above V_max or a UAV inside a no-fly zone.
        Returns the observation of the new state.
        """
        self._require_episode()
        cfg, j, n = self.cfg, self.num_uavs, self.cfg.num_ues

        def checked(name, value, shape, dtype=np.float64):
            arr = np.array(value, dtype=dtype, order="C")
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            if dtype is np.float64 and not np.isfinite(arr).all():
                raise ValueError(f"{name} must be finite")
            return arr

        def in_area(name, arr):
            if arr.min(initial=0.0) < 0.0 or arr.max(initial=0.0) > cfg.map_size_m:
                raise ValueError(f"{name} must lie in [0, {cfg.map_size_m}] m")

        position = np.array(self.position_m) if position_m is None else \
            checked("position_m", position_m, (j, 2))
        in_area("position_m", position)
        if velocity_mps is not None:
            velocity = checked("velocity_mps", velocity_mps, (j, 2))
            if np.hypot(velocity[:, 0], velocity[:, 1]).max() > cfg.max_speed_mps + 1e-9:
                raise ValueError(f"velocity_mps norms must be <= {cfg.max_speed_mps} m/s")
        if ue_positions_m is not None:
            ue_positions = checked("ue_positions_m", ue_positions_m, (j, n, 2))
            in_area("ue_positions_m", ue_positions)
        if ue_aoi_s is not None:
            aoi = checked("ue_aoi_s", ue_aoi_s, (j, n))
            if aoi.min() < 0.0 or aoi.max() > cfg.episode_steps * cfg.step_s * (1 + 1e-9):
                raise ValueError(f"ue_aoi_s must lie in [0, {cfg.episode_steps * cfg.step_s}] s "
                                 f"(an AoI can never exceed the episode length)")
        if ue_served_ever is not None:
            served_ever = checked("ue_served_ever", ue_served_ever, (j, n), dtype=bool)
        if ue_backlog_kb is not None:
            backlog = checked("ue_backlog_kb", ue_backlog_kb, (j, n))
            if backlog.min() < 0.0:
                raise ValueError("ue_backlog_kb must be >= 0")
        if obstacles is not None:
            if len(obstacles) != j:
                raise ValueError(f"obstacles needs one (centres, radii) pair per UAV ({j})")
            centers_list, radii_list = [], []
            for row, (c, r) in enumerate(obstacles):
                r = np.array(r, dtype=np.float64).reshape(-1)
                c = checked(f"obstacles[{row}] centres", c, (r.size, 2))
                if not np.isfinite(r).all() or (r.size and r.min() <= 0.0):
                    raise ValueError(f"obstacles[{row}] radii must be finite and > 0")
                in_area(f"obstacles[{row}] centres", c)
                centers_list.append(c)
                radii_list.append(r)
        else:
            centers_list = [np.array(self.obstacles(row)[0]) for row in range(j)]
            radii_list = [np.array(self.obstacles(row)[1]) for row in range(j)]
        for row in range(j):
            gap = np.hypot(*(centers_list[row] - position[row]).T) - radii_list[row]
            if gap.size and gap.min() < 0.0:
                raise ValueError(f"UAV in row {row} at {position[row].tolist()} lies inside "
                                 f"a no-fly zone")

        # All checks passed: commit.
        self._pos_c = position.view(np.complex128)[:, 0].copy()
        if velocity_mps is not None:
            self._vel_c = velocity.view(np.complex128)[:, 0].copy()
        if ue_positions_m is not None:
            self._ue_c = ue_positions.view(np.complex128)[..., 0].copy()
        if ue_aoi_s is not None:
            self._aoi_s = aoi
        if ue_served_ever is not None:
            self._served_ever = served_ever
        if ue_backlog_kb is not None:
            self._backlog_kb = backlog
        if obstacles is not None:
            self._install_obstacles(centers_list, radii_list)
        self._bind_native()
        return self.observe()

    # ----------------------------------------------------------------- the C step
    def _bind_native(self) -> None:
        """Bind the C step's arguments that live for the episode (None where numpy must step).

        The arguments are the arrays it reads and the state it updates in place. None where the
        numpy step must run: no module, or state (set_state) whose row sums would not be exact
        (non-integer AoI or backlog).
        """
        self._native_static = None
        if self._native is None:
            return
        cfg, b = self.cfg, self._builder
        exact = (np.array_equal(self._aoi_s, np.floor(self._aoi_s))
                 and (not self._backlog_rule
                      or (float(cfg.ue_data_per_step_kb).is_integer()
                          and float(cfg.data_per_service_kb).is_integer()
                          and np.array_equal(self._backlog_kb, np.floor(self._backlog_kb)))))
        m = self._obst_r.shape[1]
        if not exact or m > 4096 or cfg.num_ues > 4096:
            return
        f = {field.name: field.start for field in self.layout.fields}
        # the very constants of the numpy step and builder (fleet_step.c's D_* order)
        doubles = [self._c_max_speed, self._c_map_size, self._c_tiny_move,
                   self._c_induced_coeff, self._c_blade_coeff, self._c_induced_w,
                   self._c_blade_w, self._c_ue_data, self._c_service_kb, self._c_inv_num_ues,
                   self._c_w_task, self._c_w_energy, self._c_w_aoi, self._c_w_collision,
                   b._c_pos_scale, b._c_inv_map, b._c_inv_speed, b._c_inv_aoi, b._inv_steps]
        ints = [self.num_uavs, cfg.num_ues, m, b._k, b._take, cfg.k_max,
                int(self._backlog_rule), int(b._pad_mask is not None), self.obs_dim,
                f["position"], f["velocity"], f["hardware"], f["time"],
                f["ue_relative_position"], f["ue_aoi"], f["ue_in_coverage"], f["obstacles"]]
        hardware = f["hardware"]
        pad_mask = (np.zeros(0) if b._pad_mask is None
                    else np.ascontiguousarray(b._pad_mask.ravel()))
        self._native_static = (
            np.array(doubles, dtype=np.float64), np.array(ints, dtype=np.int64),
            np.ascontiguousarray(self._max_accel_mps2, dtype=np.float64),
            np.ascontiguousarray(self._coverage_col_m.ravel(), dtype=np.float64),
            np.ascontiguousarray(self._parasite_coeff, dtype=np.float64),
            self._ue_c, self._obst_c, self._obst_r, np.ascontiguousarray(b._sort_radii_m),
            np.ascontiguousarray(b._features[:, 2]), pad_mask,
            np.ascontiguousarray(b._buffer[:, hardware:hardware + 3]),
            self._aoi_s, self._served_ever, self._backlog_kb, self._sums,
            self._num_collisions)

    def _step_native(self, action: np.ndarray, active_mask: np.ndarray) -> StepResult:
        j = self.num_uavs
        new_position = np.empty(j, dtype=np.complex128)
        new_velocity = np.empty(j, dtype=np.complex128)
        rows = np.empty((5, j))
        num_served = np.empty(j, dtype=np.int64)
        collision = np.empty(j, dtype=bool)
        served = np.empty((j, self.cfg.num_ues), dtype=bool)
        obs = np.empty((j, self.obs_dim), dtype=np.float32)
        self._native.step(self._native_static, action, self._pos_c, self._vel_c, new_position,
                          new_velocity, rows, num_served, collision, served, obs,
                          self._step_index + 1)
        self._pos_c = new_position
        self._vel_c = new_velocity
        self._step_index += 1
        energy_j, data_kb, aoi_served_mean, aoi_all_mean, reward = rows
        info = StepInfo(energy_j, data_kb, num_served, aoi_served_mean, aoi_all_mean, collision,
                        new_position.view(np.float64).reshape(j, 2).copy(),
                        new_velocity.view(np.float64).reshape(j, 2).copy(),
                        active_mask, served)
        return StepResult(obs, reward, self._step_index >= self._episode_steps, info)
