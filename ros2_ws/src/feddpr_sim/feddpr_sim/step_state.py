"""What a step tells a client besides its observation and reward (ROS-free).

A planner that flies its UAV to a chosen point, as the target critic does
(``feddpr_agents.target_critic``), needs the exact kinematic state and the step's energy and
data, and at an episode's start the map of its task area: the UEs and the no-fly discs. The
sim sends all of it on ``fleet_observation`` (float64, in the task-area frame: ENU, origin at
the area's south-west corner, as the world itself works), so that a client over the node
graph sees the numbers an in-process client reads from the world, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class TaskArea:
    """One UAV's map for an episode: UE positions (N, 2) and no-fly discs, all in m."""

    ue_positions_m: np.ndarray
    no_fly_centres_m: np.ndarray         # (M, 2)
    no_fly_radii_m: np.ndarray           # (M,)


@dataclass(frozen=True)
class StepState:
    """Per UAV (rows in the message's order): state after the step and what the step gave.

    ``energy_j`` and ``data_kbit`` are the step's (zeros right after reset); ``areas`` holds
    a TaskArea per UAV right after reset and is empty at every other step.
    """

    position_m: np.ndarray               # (n, 2)
    velocity_mps: np.ndarray             # (n, 2)
    energy_j: np.ndarray                 # (n,)
    data_kbit: np.ndarray                # (n,)
    areas: tuple[TaskArea, ...] = ()

    def rows(self, rows: Sequence[int]) -> "StepState":
        """Return the state of the UAVs in ``rows`` only, in that order."""
        rows = np.asarray(rows)
        return StepState(self.position_m[rows], self.velocity_mps[rows], self.energy_j[rows],
                         self.data_kbit[rows],
                         tuple(self.areas[r] for r in rows) if self.areas else ())


def step_state(world, info=None) -> StepState:
    """Return the StepState of every UAV of ``world`` after reset (``info`` None) or a step.

    ``info`` is the step's StepInfo. Data goes from the world's KB to kbit (x 8, exact).
    """
    j = world.num_uavs
    if info is None:
        areas = tuple(TaskArea(np.array(world.ue_positions_m[row]),
                               *(np.array(a) for a in world.obstacles(row)))
                      for row in range(j))
        return StepState(np.array(world.position_m), np.array(world.velocity_mps),
                         np.zeros(j), np.zeros(j), areas)
    return StepState(np.array(info.position_m), np.array(info.velocity_mps),
                     np.array(info.energy_j, dtype=np.float64),
                     8.0 * np.asarray(info.data_kb, dtype=np.float64))
