#!/usr/bin/env python3
"""What moving around the best floor's point trades: EE against reward (issue #17's bar).

    scripts/feddpr floor_frontier        (about 2 minutes on one core)

densest_dash flies every UAV to its densest point and hovers there. Two families of
perturbations of that hover, on the learner preset's ten held-out episodes:
- velocity jitter: Gaussian noise of sigma m/s on the commanded velocity (what a stochastic
  policy's sampled actions do);
- a tight orbit of the point at speed v on the radius v^2 / (0.8 a_max): the rotary-wing
  power (eq. 6) falls from 168 W in a hover to ~126 W at ~10 m/s.
Every move goes through the floors' obstacle rule (scripted._safe_action). Prints fleet EE,
reward, served-set AoI and served UEs per step for each.
"""

from __future__ import annotations

import numpy as np

from feddpr_sim.config import load_config, preset_path
from feddpr_sim.scripted import (WAYPOINT_TIME_S, _safe_action, approach_velocity,
                                 make_policy)
from feddpr_sim.world import FleetWorld


class PerturbedDash:
    """densest_dash with jitter (sigma m/s) or, near its point, an orbit at orbit_mps."""

    def __init__(self, cfg, sigma_mps: float = 0.0, orbit_mps: float = 0.0):
        self.cfg, self.sigma, self.orbit = cfg, sigma_mps, orbit_mps
        self.base = make_policy("densest_dash", cfg, 0)
        self.rng = np.random.default_rng(0)

    def reset(self, world) -> None:
        self.base.reset(world)

    def act(self, world) -> np.ndarray:
        action = np.zeros((world.num_uavs, 2))
        for row in range(world.num_uavs):
            here = complex(*world.position_m[row])
            amax = float(world.max_accel_mps2[row])
            offset = self.base.targets[row] - here
            want = complex(approach_velocity(offset, self.cfg.max_speed_mps, amax,
                                             WAYPOINT_TIME_S))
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
    print("| variant | EE (Kbits/J) | reward | served-set AoI (s) | served UEs / step |")
    print("|---|---|---|---|---|")
    for name, policy in variants:
        ee, reward, aoi, served = evaluate(cfg, world, policy)
        print(f"| {name} | {ee:.2f} | {reward:,.0f} | {aoi:.2f} | {served:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
