"""Scripted policies: the floors a learned policy has to beat (ROS-free, numpy only).

Each policy sees what a practitioner's script would see, the FleetWorld's true state (UAV
positions and velocities, UE positions and AoI, the no-fly discs), and returns the fleet's
action (J, 2) in [-1, 1] (a fraction of each UAV's maximum acceleration), like a learned
policy's. ``evaluate_floor`` runs one on the held-out evaluation layouts of a configuration,
exactly the episodes the learned global models are evaluated on.

- ``hover``: stay where the episode starts.
- ``random``: uniform random acceleration.
- ``lawnmower``: boustrophedon lanes two coverage radii apart, at half the maximum speed.
- ``densest_hover``: fly to the point whose coverage disc holds the most UEs (outside every
  no-fly zone, the nearest such point on ties), sliding around no-fly discs on the way, then
  hover there.
- ``densest_dash``: as ``densest_hover``, but at full speed, braking into the point (ours; the
  learners' ``ppo.action_space: position`` flies the same way).
- ``kmax_dash``: as ``densest_dash``, but to the nearest point whose disc holds K_max UEs (the
  most, where no point holds K_max): a UAV serves at most K_max UEs a step (eq. 7), so a
  denser disc serves no more and is often farther (ours: the best script we know).
- ``densest_orbit``: as ``densest_hover``, but circle that point at the speed of least power
  instead of hovering: a rotary-wing UAV draws less power at ~10 m/s than in a hover (eq. 6:
  ~126 W against ~168 W), so an orbit that keeps the UEs covered serves them for less energy.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from feddpr_core.config import EnvConfig, ExperimentConfig
from feddpr_core.hashing import config_hash

from .world import FleetWorld

GRID_STEP_M = 5.0          # candidate hover points: a 5 m grid over the area
OBSTACLE_MARGIN_M = 4.0    # keep this far outside a no-fly disc (targets and detours)
LOOKAHEAD_S = 3.0          # start sliding around a disc this long before reaching it
WAYPOINT_TIME_S = 2.0      # a waypoint is approached at d / 2 s (densest_dash, action_space)


def _lawnmower_waypoints(size_m: float, radius_m: float) -> list[complex]:
    """Boustrophedon lanes 2r apart, r from the edges, so the coverage discs tile the area."""
    lane = max(radius_m, 1.0)
    ys, y = [], lane
    while y <= size_m - lane + 1e-9:
        ys.append(y)
        y += 2.0 * lane
    if not ys:
        ys = [size_m / 2.0]
    points = []
    for i, y in enumerate(ys):
        xs = (lane, size_m - lane) if i % 2 == 0 else (size_m - lane, lane)
        points += [complex(xs[0], y), complex(xs[1], y)]
    return points


def _velocity_action(want: complex, vel: complex, step_s: float, amax: float) -> tuple:
    """Return the acceleration reaching velocity ``want`` in one step, as a fraction of amax."""
    accel = (want - vel) / step_s
    return accel.real / amax, accel.imag / amax


def _towards(delta: complex, cruise: float, step_s: float) -> complex:
    """Velocity that covers ``delta`` at ``cruise`` speed and stops on it."""
    return delta / abs(delta) * min(cruise, abs(delta) / step_s) if abs(delta) > 0 else 0j


def approach_velocity(delta, max_speed: float, amax, time_constant_s: float):
    """Return the velocity that flies the offset ``delta`` and stops on it.

    The velocity is complex, scalar or array: towards the offset at the least of
    ``max_speed``, d / ``time_constant_s`` and sqrt(amax d), the speed from which half the
    acceleration amax brakes within the distance d left.
    """
    d = np.abs(delta)
    speed = np.minimum(np.minimum(max_speed, d / time_constant_s), np.sqrt(amax * d))
    return np.where(d > 0, delta / np.maximum(d, 1e-12) * speed, 0j)


def _slide_around(here: complex, want: complex, centers: np.ndarray,
                  radii: np.ndarray) -> complex:
    """Return ``want`` with its component into any no-fly disc ahead removed.

    It slides along the disc's edge instead, for every disc within LOOKAHEAD_S at this speed.
    """
    for c, r in zip(centers, radii):
        to_c = complex(*c) - here
        dist = abs(to_c)
        if dist == 0.0 or dist > r + OBSTACLE_MARGIN_M + abs(want) * LOOKAHEAD_S:
            continue
        inward = to_c / dist
        into = (want * inward.conjugate()).real          # speed component towards the disc
        if into > 0.0:
            side = inward * 1j
            tangent = side if (want * side.conjugate()).real >= 0 else -side
            want = want - into * inward + into * tangent  # keep the speed, turn it aside
    return want


# Actions tried when the one wanted would end a move in a no-fly disc: 16 headings at full
# and half acceleration, and none (also the learners' shield, feddpr_agents.action_space).
_HEADINGS = np.exp(2j * np.pi * np.arange(16) / 16)
CANDIDATE_ACTIONS = np.concatenate([_HEADINGS, 0.5 * _HEADINGS, [0j]])
BRAKE_CLEARANCE_M = 1.0    # kept from a disc's edge after a move, besides the braking distance


def _safe_action(want: complex, here: complex, vel: complex, amax: float, cfg: EnvConfig,
                 centers: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """Return the action nearest to reaching velocity ``want`` whose move stays clear.

    Its move (the world's eqs (4)-(5)) stays clear of every no-fly disc by 1 m plus the
    braking distance at its new speed; the clearest action if none does.
    """
    step_s = cfg.step_s
    ideal = (want - vel) / (step_s * amax)
    ideal = complex(min(max(ideal.real, -1.0), 1.0), min(max(ideal.imag, -1.0), 1.0))
    actions = np.concatenate([[ideal], CANDIDATE_ACTIONS])
    actions = np.clip(actions.real, -1, 1) + 1j * np.clip(actions.imag, -1, 1)
    new_vel = vel + amax * actions * step_s
    speed = np.abs(new_vel)
    new_vel = np.where(speed > cfg.max_speed_mps, new_vel / np.maximum(speed, 1e-12)
                       * cfg.max_speed_mps, new_vel)
    end = here + new_vel * step_s
    end = np.clip(end.real, 0, cfg.map_size_m) + 1j * np.clip(end.imag, 0, cfg.map_size_m)
    clearance = np.full(actions.shape, np.inf)
    move = end - here
    # A disc farther than any move plus the largest braking margin leaves every action's
    # clearance above its margin, so it cannot decide the choice: skip it (same result).
    reach = (np.abs(move).max() + BRAKE_CLEARANCE_M + 0.5 * np.abs(new_vel).max() ** 2 / amax
             + 1.0)
    near = np.abs(centers[:, 0] + 1j * centers[:, 1] - here) - radii <= reach
    for c, r in zip(centers[near], radii[near]):
        to_c = complex(*c) - here
        t = np.clip((to_c * np.conj(move)).real / np.maximum(np.abs(move) ** 2, 1e-12), 0, 1)
        clearance = np.minimum(clearance, np.abs(to_c - t * move) - r)
    # after the move the UAV must still be able to brake: keep its braking distance too
    safe = clearance > BRAKE_CLEARANCE_M + 0.5 * np.abs(new_vel) ** 2 / amax
    if safe[0]:
        best = 0
    elif safe.any():
        best = int(np.flatnonzero(safe)[np.argmin(np.abs(new_vel[safe] - want))])
    else:
        best = int(np.argmax(clearance))
    return float(actions[best].real), float(actions[best].imag)


def _grid(size_m: float) -> np.ndarray:
    """(G, 2) [m]: the candidate hover points, a GRID_STEP_M grid over the area."""
    axis = np.arange(GRID_STEP_M / 2, size_m, GRID_STEP_M)
    return np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)


def disc_counts(points: np.ndarray, ues: np.ndarray, radius_m: float) -> np.ndarray:
    """(G,) int: how many of ``ues`` (N, 2) the coverage disc at each of ``points`` holds."""
    d2 = ((points[:, None, :] - np.asarray(ues)[None, :, :]) ** 2).sum(-1)
    return (d2 <= radius_m * radius_m).sum(1)


def too_near_discs(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(G,) bool: the ``points`` within OBSTACLE_MARGIN_M of a no-fly disc (or inside one)."""
    if not len(radii):
        return np.zeros(len(points), dtype=bool)
    gap = np.sqrt(((points[:, None, :] - np.asarray(centers)[None]) ** 2).sum(-1)) - radii[None]
    return (gap < OBSTACLE_MARGIN_M).any(1)


def covered_on(points: np.ndarray, start: complex, end: complex, radius) -> np.ndarray:
    """(N,) bool: ``points`` (complex [m]) within ``radius`` of the segment start -> end.

    ``radius`` is one for all, or (N,) one per point (no-fly discs on the way).
    """
    span = end - start
    t = np.clip(((points - start) * np.conj(span)).real / max(abs(span) ** 2, 1e-9), 0, 1)
    return np.abs(points - (start + t * span)) <= radius


def densest_point(size_m: float, ues: np.ndarray, radius_m: float, centers: np.ndarray,
                  radii: np.ndarray, here: np.ndarray, cap: int | None = None,
                  within_m: float | None = None) -> np.ndarray:
    """Return (2,) [m]: the grid point whose coverage disc holds the most of ``ues`` (N, 2).

    The point keeps OBSTACLE_MARGIN_M outside every disc (``centers`` (M, 2), ``radii``
    (M,)); among equals, it is the one nearest ``here``. With ``cap``, a disc holding more
    than ``cap`` UEs counts as ``cap`` (kmax_dash: no more than K_max are served a step).
    With ``within_m``, only the points that close to ``here`` compete, unless none is clear.
    """
    grid = _grid(size_m)
    count = disc_counts(grid, ues, radius_m).astype(float)
    if cap is not None:
        np.minimum(count, float(cap), out=count)
    count[too_near_discs(grid, centers, radii)] = -1.0
    travel = np.sqrt(((grid - here) ** 2).sum(-1))
    if within_m is not None and (count[travel <= within_m] >= 0).any():
        count[travel > within_m] = -1.0
    best = np.flatnonzero(count == count.max())
    return grid[best[np.argmin(travel[best])]]


def area_densest_point(world: FleetWorld, row: int, cap: int | None = None) -> np.ndarray:
    """Return (2,) [m] the densest_point of area ``row``'s UEs, clear of all its no-fly discs."""
    return densest_point(world.cfg.map_size_m, world.ue_positions_m[row],
                         float(world.coverage_radius_m[row]), *world.obstacles(row),
                         world.position_m[row], cap)


def densest_points(world: FleetWorld, cap: int | None = None) -> np.ndarray:
    """Return per area (J, 2) the densest_point of its UEs, clear of all its no-fly discs."""
    return np.stack([area_densest_point(world, row, cap) for row in range(world.num_uavs)])


class ScriptedPolicy:
    """A scripted policy: reset(world) at each episode start, then act(world) every step.

    act(world) returns (J, 2); a policy that steers each UAV on its own implements row_action.
    """

    def __init__(self, cfg: EnvConfig, seed: int):
        self.cfg = cfg
        self.cruise = 0.5 * cfg.max_speed_mps      # slower flight costs less energy

    def reset(self, world: FleetWorld) -> None:
        pass

    def act(self, world: FleetWorld) -> np.ndarray:
        action = np.zeros((world.num_uavs, 2))
        pos, vel, amax = world.position_m, world.velocity_mps, world.max_accel_mps2
        for row in range(world.num_uavs):
            action[row] = self.row_action(world, row, complex(*pos[row]), complex(*vel[row]),
                                          float(amax[row]))
        return np.clip(action, -1.0, 1.0)

    def row_action(self, world: FleetWorld, row: int, here: complex, vel: complex,
                   amax: float) -> tuple[float, float]:
        raise NotImplementedError

    def waypoints(self, world: FleetWorld) -> np.ndarray | None:
        """(J, 2) [m] points the script flies to, or None where it flies no waypoints."""
        return None


class Hover(ScriptedPolicy):
    def act(self, world):
        return np.zeros((world.num_uavs, 2))


class UniformRandom(ScriptedPolicy):
    def __init__(self, cfg, seed):
        super().__init__(cfg, seed)
        self.rng = np.random.default_rng([seed, 7_000_003])   # its own stream, all episodes

    def act(self, world):
        return self.rng.uniform(-1.0, 1.0, size=(world.num_uavs, 2))


class Lawnmower(ScriptedPolicy):
    def reset(self, world):
        self.paths = [_lawnmower_waypoints(self.cfg.map_size_m, float(r))
                      for r in world.coverage_radius_m]
        self.target = []
        for row, path in enumerate(self.paths):       # start at the nearest waypoint
            here = complex(*world.position_m[row])
            self.target.append(int(np.argmin([abs(p - here) for p in path])))

    def row_action(self, world, row, here, vel, amax):
        path, step_s = self.paths[row], self.cfg.step_s
        if abs(path[self.target[row]] - here) < max(5.0, self.cruise * step_s):
            self.target[row] = (self.target[row] + 1) % len(path)
        want = _towards(path[self.target[row]] - here, self.cruise, step_s)
        return _velocity_action(want, vel, step_s, amax)


class DensestHover(ScriptedPolicy):
    def reset(self, world):
        self.targets = [complex(*t) for t in densest_points(world)]

    def waypoints(self, world) -> np.ndarray:
        """(J, 2) [m]: where the script is flying each UAV now."""
        return np.array([[t.real, t.imag] for t in self.targets])

    def target(self, world, row: int, here: complex) -> complex:
        return self.targets[row]

    def row_action(self, world, row, here, vel, amax):
        want = _towards(self.target(world, row, here) - here, self.cruise, self.cfg.step_s)
        centers, radii = world.obstacles(row)
        want = _slide_around(here, want, centers, radii)
        return _safe_action(want, here, vel, amax, self.cfg, centers, radii)


class DensestDash(DensestHover):
    """As densest_hover, but at full speed with a braking approach (WAYPOINT_TIME_S).

    The transit is shorter, and the hover starts earlier.
    """

    def row_action(self, world, row, here, vel, amax):
        want = complex(approach_velocity(self.targets[row] - here, self.cfg.max_speed_mps,
                                         amax, WAYPOINT_TIME_S))
        centers, radii = world.obstacles(row)     # no sliding: the braking check suffices
        return _safe_action(want, here, vel, amax, self.cfg, centers, radii)


class KmaxDash(DensestDash):
    """As densest_dash, to the nearest point whose disc holds K_max UEs. Our best script.

    More than K_max covered UEs add no service (eq. 7), so the densest point is often a
    longer transit to no more served UEs, and the UEs passed on the way are left to age.
    """

    def reset(self, world):
        self.targets = [complex(*t) for t in densest_points(world, cap=self.cfg.k_max)]


class TargetDash(DensestDash):
    """densest_dash's flight to given targets (J, 2) [m]; kmax_dash's own where one is blocked.

    A target within OBSTACLE_MARGIN_M of one of the area's no-fly discs is replaced by
    kmax_dash's target (the candidate targets of ``feddpr_agents.target_critic``).
    """

    def __init__(self, cfg: EnvConfig, targets: np.ndarray):
        super().__init__(cfg, 0)
        self.given = np.asarray(targets, dtype=float)

    def reset(self, world):
        self.targets = []
        for row, target in enumerate(self.given):
            if too_near_discs(target[None], *world.obstacles(row))[0]:   # rare: search then
                target = area_densest_point(world, row, cap=self.cfg.k_max)
            self.targets.append(complex(*target))


class DensestOrbit(DensestHover):
    """Circle the densest point at ~v* (least power) on a radius the UAV can turn: v^2/a."""

    def target(self, world, row, here):
        centre = self.targets[row]
        offset = here - centre
        speed = min(self.cruise, 10.0)
        radius = speed * speed / (0.8 * float(world.max_accel_mps2[row]))
        radius = min(radius, 0.5 * float(world.coverage_radius_m[row]))
        if abs(offset) > 2.0 * radius + self.cruise * self.cfg.step_s:
            return centre                             # not there yet: fly to the centre
        angle = np.angle(offset) if abs(offset) > 0 else 0.0
        ahead = angle + speed * self.cfg.step_s / max(radius, 1e-6)   # one step along
        return centre + radius * complex(np.cos(ahead), np.sin(ahead))


_CLASSES: dict[str, Callable[[EnvConfig, int], ScriptedPolicy]] = {
    "hover": Hover, "random": UniformRandom, "lawnmower": Lawnmower,
    "densest_hover": DensestHover, "densest_orbit": DensestOrbit, "densest_dash": DensestDash,
    "kmax_dash": KmaxDash}
POLICIES = tuple(_CLASSES)      # every floor, in the order the report lists them


def make_policy(name: str, cfg: EnvConfig, seed: int) -> ScriptedPolicy:
    if name not in _CLASSES:
        raise ValueError(f"unknown scripted policy {name!r}; known: {', '.join(POLICIES)}")
    return _CLASSES[name](cfg, seed)


def evaluate_floor(cfg: ExperimentConfig, name: str) -> dict[str, Any]:
    """Evaluate the scripted policy ``name`` on the held-out layouts fl.eval_seed + k.

    k < fl.eval_episodes; returns fleet means and per-UAV means, as floor.json holds them.
    """
    world = FleetWorld(cfg.env)
    policy = make_policy(name, cfg.env, cfg.fl.seed)
    fleet, per_uav = [], []
    for k in range(cfg.fl.eval_episodes):
        world.reset(cfg.fl.eval_seed + k)
        policy.reset(world)
        done = False
        while not done:
            done = bool(world.step(policy.act(world)).done)
        m = world.episode_metrics()
        fleet.append((m.fleet.energy_efficiency_kbits_per_j, m.fleet.avg_aoi_s,
                      m.fleet.avg_aoi_all_s, m.fleet.cumulative_reward))
        per_uav.append(np.stack([m.per_uav.energy_efficiency_kbits_per_j, m.per_uav.avg_aoi_s,
                                 m.per_uav.cumulative_reward]))
    mean = np.mean(np.array(fleet), axis=0)
    uav = np.mean(np.stack(per_uav), axis=0)
    return {"complete": True, "policy": name, "seed": cfg.fl.seed,
            "config_hash": config_hash(cfg),
            "eval_seeds": [cfg.fl.eval_seed + k for k in range(cfg.fl.eval_episodes)],
            "eval_ee": float(mean[0]), "eval_aoi": float(mean[1]),
            "eval_aoi_all": float(mean[2]), "eval_reward": float(mean[3]),
            "ee_per_uav": uav[0].tolist(), "aoi_per_uav": uav[1].tolist(),
            "reward_per_uav": uav[2].tolist()}
