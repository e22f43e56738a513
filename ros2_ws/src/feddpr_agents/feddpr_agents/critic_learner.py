"""The target critic as a client the agent session and the in-process run drive step by step.

``fl.learner: target_critic`` (presets/critic.yaml) puts ``TargetCriticLearner`` where the
PPO ``LocalTrainer`` is: it has the trainer's interface (start_round, act, observe, update,
local_params, num_samples, state_dict) and takes, before each act or observe, the step's
``feddpr_sim.step_state.StepState`` (exact positions and velocities, the step's energy and
data, and at the episode's start each UAV's map of UEs and no-fly discs), which the sim sends
on ``fleet_observation`` and the in-process run reads from the world.

At an episode's start each member computes its candidate targets from its map
(``target_critic.candidates``), chooses one with the global critic (a random one with
probability target_critic.EXPLORE while training) and flies there as kmax_dash does
(``TargetDash``), on a view of its own state alone (``MemberView``). At the end of the
episode it records the flown candidate's features and outcome (its reward, data and energy);
``update`` runs the round's ``fl.local_iterations`` exact fits
(``TargetCriticClients.update``). Each member draws its exploration from its own stream, so
its numbers do not depend on which process or batch it is in. The federated vector is the
critic's weights, float32 (``critic_layout``).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from feddpr_core.config import ExperimentConfig
from feddpr_sim.physics import hardware_for_ids
from feddpr_sim.scripted import TargetDash
from feddpr_sim.step_state import StepState

from . import target_critic
from .networks import ModelLayout


def critic_layout() -> ModelLayout:
    """Return the federated vector's layout: the critic's weights (F, H), one tensor."""
    shape = (len(target_critic.FEATURES), len(target_critic.HEADS))
    size = int(np.prod(shape))
    return ModelLayout(names=("target_critic.weights",), shapes=(shape,), offsets=(0,),
                       total_size=size, policy_size=size, obs_dim=shape[0],
                       action_dim=shape[1], policy_hidden=(), value_hidden=())


class MemberView:
    """The members' own state, shaped as the FleetWorld attributes TargetDash reads."""

    def __init__(self, cfg: ExperimentConfig, rows: Sequence[int]):
        hardware = hardware_for_ids(np.asarray(rows) + 1, cfg.env.heterogeneity_alpha)
        self.cfg = cfg.env
        self.num_uavs = len(rows)
        self.coverage_radius_m = np.asarray(hardware.coverage_radius_m)
        self.max_accel_mps2 = np.asarray(hardware.max_accel_mps2, dtype=np.float64)
        self.position_m = self.velocity_mps = np.zeros((len(rows), 2))
        self.ue_positions_m: list[np.ndarray] = []
        self.discs: list[tuple[np.ndarray, np.ndarray]] = []

    def take(self, state: StepState) -> None:
        self.position_m, self.velocity_mps = state.position_m, state.velocity_mps
        if state.areas:
            self.ue_positions_m = [area.ue_positions_m for area in state.areas]
            self.discs = [(area.no_fly_centres_m, area.no_fly_radii_m) for area in state.areas]

    def obstacles(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        return self.discs[row]


class TargetCriticLearner:
    """The target critics of the UAVs in world ``rows`` (0-based), trained as FL clients."""

    wants_step_state = True

    def __init__(self, cfg: ExperimentConfig, layout: ModelLayout, rows: Sequence[int],
                 seed: int, training: bool = True):
        if layout.total_size != critic_layout().total_size:
            raise ValueError(f"the target critic has {critic_layout().total_size} parameters, "
                             f"the layout {layout.total_size}")
        self.cfg, self.layout, self.rows = cfg, layout, [int(r) for r in rows]
        self.training = training
        self.clients = target_critic.TargetCriticClients(cfg, len(self.rows), seed,
                                                         client_ids=self.rows)
        self.view = MemberView(cfg, self.rows)
        self.policy: TargetDash | None = None
        self.flown: list[np.ndarray] = []          # per member, the flown candidate's features
        self.outcome = np.zeros((len(target_critic.HEADS), len(self.rows)))
        self.state: StepState | None = None

    def start_round(self, round_index: int, global_params: np.ndarray, mu_global: float) -> None:
        """Take theta_global; an all-zero one (the initial model) is no fit yet."""
        params = np.asarray(global_params, dtype=np.float32)
        self.clients.start_round(round_index, params if np.any(params) else None, mu_global)

    def take_step_state(self, state: StepState) -> None:
        """Take the step's state; with the episode's maps (after reset) the targets are chosen."""
        self.state = state
        self.view.take(state)
        if not state.areas:
            return
        targets, self.flown = target_critic.choose_targets(
            self.view, target_critic.critic_pick(self.clients, self.training))
        self.policy = TargetDash(self.cfg.env, targets)
        self.policy.reset(self.view)
        self.outcome[:] = 0.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Return the members' actions (n, 2) float32: the flight to their targets."""
        if self.policy is None:
            raise RuntimeError("the target critic acts only after an episode's start state")
        return self.policy.act(self.view).astype(np.float32)

    def observe(self, reward: np.ndarray, done: bool) -> None:
        """Add the step (its reward, and the data and energy of the last step state)."""
        self.outcome[0] += reward
        self.outcome[1] += self.state.data_kbit / 8.0         # the heads' data is in KB
        self.outcome[2] += self.state.energy_j
        if done and self.training:
            for member, features in enumerate(self.flown):
                self.clients.record(member, features, self.outcome[:, member])

    def update(self) -> dict[str, np.ndarray]:
        self.clients.update()
        return {}

    def local_params(self) -> np.ndarray:
        return self.clients.local.reshape(len(self.rows), -1).astype(np.float32)

    def num_samples(self) -> np.ndarray:
        return self.clients.num_samples()

    def state_dict(self) -> dict[str, Any]:
        """Return what a member keeps across rounds: its statistics and its exploration stream."""
        c = self.clients
        return {"rows": self.rows, "gram": c.gram.tolist(), "moments": c.moments.tolist(),
                "samples": c.samples.tolist(), "local": c.local.tolist(),
                "rng_states": [rng.bit_generator.state for rng in c.rngs]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if list(state["rows"]) != self.rows:
            raise ValueError(f"state is for rows {state['rows']}, this learner holds {self.rows}")
        c = self.clients
        c.gram[:] = np.asarray(state["gram"])
        c.moments[:] = np.asarray(state["moments"])
        c.samples[:] = np.asarray(state["samples"])
        c.local[:] = np.asarray(state["local"])
        for rng, rng_state in zip(c.rngs, state["rng_states"]):
            rng.bit_generator.state = rng_state


class CriticPilot:
    """A global critic flying every UAV greedily (evaluation): Pilot's reset/act interface."""

    wants_step_state = True

    def __init__(self, cfg: ExperimentConfig, params: np.ndarray, num_uavs: int):
        self.learner = TargetCriticLearner(cfg, critic_layout(), range(num_uavs), cfg.fl.seed,
                                           training=False)
        self.learner.start_round(0, params, 0.0)

    def reset(self, seed: int) -> None:
        pass                                 # greedy: nothing is drawn

    def take_step_state(self, state: StepState) -> None:
        self.learner.take_step_state(state)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.learner.act(obs)
