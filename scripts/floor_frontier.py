#!/usr/bin/env python3
"""What moving around the best floor's point trades: EE against reward (issue #17's bar).

    scripts/feddpr floor_frontier        (about 3 minutes on one core)

densest_dash flies every UAV to its densest point and hovers there. Four families of
perturbations of it, on the learner preset's ten held-out episodes:
- velocity jitter: Gaussian noise of sigma m/s on the commanded velocity (what a stochastic
  policy's sampled actions do);
- a tight orbit of the point at speed v on the radius v^2 / (0.8 a_max): the rotary-wing
  power (eq. 6) falls from 168 W in a hover to ~126 W at ~10 m/s;
- another hover point: the densest point moved 10 m east, west, north or south;
- a detour: on the way, through the one point of a 15 m grid that minimises
  w_A x (UEs covered on the way but not at the target: served once, then left to age) +
  w_T x (seconds of transit), when that beats the straight line.
Every move goes through the floors' obstacle rule (scripted._safe_action). Prints fleet EE,
reward, served-set AoI and served UEs per step for each.
"""

from __future__ import annotations

import numpy as np

from feddpr_core.config import load_config, preset_path
from feddpr_sim.scripted import (WAYPOINT_TIME_S, _safe_action, approach_velocity,
                                 covered_on, make_policy)
from feddpr_sim.world import FleetWorld


DETOUR_GRID_M = 15.0        # candidate detour points
DETOUR_REACHED_M = 15.0     # a detour point this near counts as passed


class PerturbedDash:
    """densest_dash with jitter, an orbit near its point, a moved point or a detour."""

    def __init__(self, cfg, sigma_mps: float = 0.0, orbit_mps: float = 0.0,
                 offset_m: complex = 0j, detour_weights: tuple[float, float] | None = None):
        self.cfg, self.sigma, self.orbit = cfg, sigma_mps, orbit_mps
        self.offset, self.detour_weights = offset_m, detour_weights
        self.base = make_policy("densest_dash", cfg, 0)
        self.rng = np.random.default_rng(0)
        self.via: list[complex | None] = []

    def reset(self, world) -> None:
        self.base.reset(world)
        size = self.cfg.map_size_m
        self.base.targets = [complex(np.clip(t.real + self.offset.real, 0, size),
                                     np.clip(t.imag + self.offset.imag, 0, size))
                             for t in self.base.targets]
        self.via = [self._detour(world, row) for row in range(world.num_uavs)]

    def _detour(self, world, row: int) -> complex | None:
        """Return the detour point of UAV row ``row``, or None for the straight line."""
        if self.detour_weights is None:
            return None
        w_abandoned, w_transit = self.detour_weights
        ues = world.ue_positions_m[row] @ np.array([1.0, 1j])
        radius, target = float(world.coverage_radius_m[row]), self.base.targets[row]
        start = complex(*world.position_m[row])
        kept = np.abs(ues - target) <= radius

        def cost(via: complex) -> float:
            passed = covered_on(ues, start, via, radius) | covered_on(ues, via, target, radius)
            transit_s = (abs(via - start) + abs(target - via)) / self.cfg.max_speed_mps
            return w_abandoned * np.count_nonzero(passed & ~kept) + w_transit * transit_s

        axis = np.arange(DETOUR_GRID_M / 2, self.cfg.map_size_m, DETOUR_GRID_M)
        grid = (axis[:, None] + 1j * axis[None, :]).ravel()
        costs = np.array([cost(point) for point in grid])
        best = int(np.argmin(costs))
        return complex(grid[best]) if costs[best] < cost(target) else None

    def act(self, world) -> np.ndarray:
        action = np.zeros((world.num_uavs, 2))
        for row in range(world.num_uavs):
            here = complex(*world.position_m[row])
            amax = float(world.max_accel_mps2[row])
            if self.via[row] is not None and abs(self.via[row] - here) < DETOUR_REACHED_M:
                self.via[row] = None
            offset = self.base.targets[row] - here
            want = complex(approach_velocity(offset, self.cfg.max_speed_mps, amax,
                                             WAYPOINT_TIME_S))
            if self.via[row] is not None:        # through the detour point at full speed
                towards = self.via[row] - here
                want = towards / abs(towards) * self.cfg.max_speed_mps
            radius = self.orbit ** 2 / (0.8 * amax) if self.orbit else 0.0
            if self.orbit and abs(offset) < 3 * radius + 2:
                angle = np.angle(-offset) if abs(offset) else 0.0
                want = (self.orbit * np.exp(1j * (angle + np.pi / 2))            # along
                        + (radius - abs(offset)) * np.exp(1j * angle))           # onto it
            want += self.sigma * complex(*self.rng.standard_normal(2))
            centres, radii = world.obstacles(row)
            action[row] = _safe_action(want, here, complex(*world.velocity_mps[row]), amax,
                                       self.cfg, centres, radii)
        return action


def evaluate(cfg, world, policy) -> tuple[float, float, float, float]:
    rows = []
    for k in range(cfg.fl.eval_episodes):
        world.reset(cfg.fl.eval_seed + k)
        policy.reset(world)
        served, done = 0.0, False
        while not done:
            result = world.step(policy.act(world))
            served += float(result.info.num_served.mean())
            done = bool(result.done)
        fleet = world.episode_metrics().fleet
        rows.append((fleet.energy_efficiency_kbits_per_j, fleet.cumulative_reward,
                     fleet.avg_aoi_s, served / cfg.env.episode_steps))
    return tuple(np.mean(rows, axis=0))


def main() -> int:
    cfg = load_config(preset_path("learner"))
    world = FleetWorld(cfg.env)
    variants = [("densest_dash", PerturbedDash(cfg.env))]
    variants += [(f"jitter {s:.0f} m/s", PerturbedDash(cfg.env, sigma_mps=s)) for s in (1, 2, 4)]
    variants += [(f"orbit {v:.0f} m/s", PerturbedDash(cfg.env, orbit_mps=v))
                 for v in (3, 4, 5, 6, 8)]
    variants += [(f"point moved 10 m {name}", PerturbedDash(cfg.env, offset_m=offset))
                 for name, offset in (("east", 10), ("west", -10), ("north", 10j),
                                      ("south", -10j))]
    variants += [(f"detour, w_A {w_a:.0f}, w_T {w_t:.0f} /s",
                  PerturbedDash(cfg.env, detour_weights=(w_a, w_t)))
                 for w_a, w_t in ((250, 80), (250, 200), (150, 400))]
    print("| variant | EE (Kbits/J) | reward | served-set AoI (s) | served UEs / step |")
    print("|---|---|---|---|---|")
    for name, policy in variants:
        ee, reward, aoi, served = evaluate(cfg, world, policy)
        print(f"| {name} | {ee:.2f} | {reward:,.0f} | {aoi:.2f} | {served:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
