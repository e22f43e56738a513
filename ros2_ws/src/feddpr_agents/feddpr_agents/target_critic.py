"""A federated linear critic over candidate targets: a learner above kmax_dash (ROS-free).

kmax_dash, the best scripted floor, flies each UAV to the nearest point whose coverage disc
holds K_max UEs and hovers there. Here each UAV chooses that target among CANDIDATES: the
points of the most UEs up to K_max, clear of the area's no-fly discs, nearest the start
first, so candidate 0 is kmax_dash's own. It chooses once, at the episode's start, and flies
there as kmax_dash does (``feddpr_sim.scripted.TargetDash``).

The choice is a linear critic: from FEATURES of a candidate, three heads predict what the
UAV's episode would give flown there (HEADS: its cumulative reward, the data it offloads and
the propulsion energy it spends). The UAV flies the candidate of the highest predicted reward
among those whose predicted energy efficiency (data / energy) is at least candidate 0's
(``choose``): the critic never trades the floor's EE for reward on its own prediction. While
training it flies a random candidate instead with probability ``explore``.

Each UAV fits the critic on its own episodes, as FL's client objective (Flower's split: the
objective here, the weighted FedAvg and the mu_global schedule on the server). The local
objective of UAV j is the method's, with a ridge loss in PPO's place (mean over its n_j
samples (x_i, y_i)):

    L_j(W) = 1/(2 n_j) sum_i ||W^T x_i - y_i||^2 + ridge/2 ||W||^2 + sum_k mu_k/2 ||W - R_k||^2

where the (mu_k, R_k) are the method's own proximal anchors (``FLMethod.proximal_anchors``):
none for FedAvg, (fedprox_mu, W_global) for FedProx, and for FedDPR (mu_local, W_old) and
(mu_global(r), W_global), W_old being the model before the local iteration. Each of the
round's ``fl.local_iterations`` minimises L_j exactly (``local_fit``), where PPO takes SGD
steps. Methods whose local objective acts on a policy distribution (FedKL) or on the SGD
steps (FMARL) have no meaning for a critic fitted in closed form and are refused.

The heads' targets are in the world's units: reward as eq. (10) sums it, data in KB, energy
in J. The statistics are means over samples, so a mu weighs against the features' second
moments x^T x / n, whose eigenvalues run from about 5e-4 to 4e2 over the candidates of the
learner preset's episodes: the paper's mu_global (5e-3 annealed to 1e-4) and mu_local (1e-3)
outweigh the data along its two weakest directions, and RIDGE along the weakest one
(docs/learning.md, "A federated critic above kmax_dash").

This module is the study's (scripts/target_critic.py) and the core of the agents' learner
over the node graph, ``critic_learner.TargetCriticLearner`` (fl.learner: target_critic).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from feddpr_core.config import ConfigError, ExperimentConfig
from feddpr_sim.scripted import (TargetDash, _grid, covered_on, disc_counts,
                                 too_near_discs)

from feddpr_agents.methods.base import FLMethod, MinibatchContext
from feddpr_agents.methods.registry import get_method

CANDIDATES = 40
FEATURES = ("bias", "count", "travel_100m", "passed", "excess", "discs_crossed",
            "count_x_travel", "passed_x_travel")
HEADS = ("reward", "data_kb", "energy_j")
RIDGE = 1e-3
EXPLORE = 0.3            # share of training episodes flown to a random candidate


def capped_counts(world, row: int, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (covered UEs (G,), covered UEs up to K_max with -1 where blocked (G,))."""
    raw = disc_counts(grid, world.ue_positions_m[row], float(world.coverage_radius_m[row]))
    count = np.minimum(raw, world.cfg.k_max).astype(float)
    count[too_near_discs(grid, *world.obstacles(row))] = -1.0
    return raw, count


def candidates(world, row: int, number: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return one UAV's candidate targets, (number, 2) [m], and their FEATURES (number, F).

    ``number`` defaults to CANDIDATES. The features of a target: its UEs up to K_max, the
    travel to it [100 m], the UEs passed within the coverage radius on the way but not
    covered there, its UEs above K_max, the no-fly discs the straight way crosses, and two
    products of these with the travel.
    """
    grid = _grid(world.cfg.map_size_m)
    raw, count = capped_counts(world, row, grid)
    here = world.position_m[row]
    travel = np.linalg.norm(grid - here, axis=1)
    order = np.lexsort((travel, -count))[:number or CANDIDATES]
    ues, radius = world.ue_positions_m[row], float(world.coverage_radius_m[row])
    centres, radii = world.obstacles(row)
    ues_c, start = ues[:, 0] + 1j * ues[:, 1], complex(*here)
    centres_c = centres[:, 0] + 1j * centres[:, 1] if len(radii) else np.zeros(0, complex)
    features = []
    for g in order:
        end = complex(*grid[g])
        covered_there = np.abs(ues_c - end) <= radius
        passed = int((covered_on(ues_c, start, end, radius) & ~covered_there).sum())
        crossed = int(covered_on(centres_c, start, end, radii).sum())
        hundreds = travel[g] / 100.0
        features.append([1.0, count[g], hundreds, passed, raw[g] - count[g], crossed,
                         count[g] * hundreds, passed * hundreds])
    return grid[order], np.array(features)


def choose_targets(world, pick) -> tuple[np.ndarray, list[np.ndarray]]:
    """Return each UAV's chosen target (J, 2) [m] and its candidate's features, one (F,) each.

    ``pick`` takes ``candidates`` of each UAV and returns one index per UAV.
    """
    per_row = [candidates(world, row) for row in range(world.num_uavs)]
    picks = pick(per_row)
    return (np.array([targets[i] for (targets, _), i in zip(per_row, picks)]),
            [features[i] for (_, features), i in zip(per_row, picks)])


def critic_pick(clients: "TargetCriticClients", training: bool):
    """Return the ``pick`` of choose_targets that asks ``clients``' critics."""
    return lambda per_row: clients.choices([features for _, features in per_row], training)


def fly_to(cfg: ExperimentConfig, world, seed: int, targets: np.ndarray) -> np.ndarray:
    """Fly episode ``seed`` with each UAV to its target; return (len(HEADS), J) outcomes."""
    world.reset(seed)
    policy = TargetDash(cfg.env, targets)
    policy.reset(world)
    while not world.step(policy.act(world)).done:
        pass
    m = world.episode_metrics().per_uav
    return np.stack([m.cumulative_reward, m.total_data_kb, m.total_energy_j])


def fly_candidates(cfg: ExperimentConfig, world, seed: int,
                   per_row: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Fly episode ``seed`` once per candidate i, every UAV to its i-th; (candidate, HEADS, J).

    ``per_row`` is ``candidates`` of each UAV. A UAV's area, UEs and discs are its own (no
    term of the step couples two UAVs), so flying every UAV to its i-th candidate at once is
    flying each alone (tests/experiments/test_target_critic_study.py checks it): the 40
    candidates of a fleet take 40 episodes.
    """
    number = min(len(targets) for targets, _ in per_row)
    return np.array([fly_to(cfg, world, seed, np.array([t[i] for t, _ in per_row]))
                     for i in range(number)])


def ee_safe_pick(reward: np.ndarray, data: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """Return the index along axis 0 (candidates) of the best reward whose EE >= candidate 0's.

    The critic's rule: it never trades candidate 0's (kmax_dash's) energy efficiency for
    reward. Rows are candidates; any further axes (UAVs) are chosen for independently.
    """
    ee = data / np.maximum(energy, 1e-9)
    return np.where(ee >= ee[0], reward, -np.inf).argmax(0)


def planned_choices(cfg: ExperimentConfig, world, seed: int,
                    per_row: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Return per UAV the candidate a planner picks by flying each one first in a model.

    The model here is the simulator itself; a UAV that knows what the critic's candidates
    already use (the UEs and no-fly discs of its area, its own position and hardware) and
    also its energy model and the reward could run it on board. Each candidate is flown
    for the whole episode ``seed`` (``fly_candidates``), and the critic's rule
    (``ee_safe_pick``) is applied to the flown outcomes instead of predicted ones. It is the
    critic's design with a perfect model, a reference above it, not a learner. ``per_row``
    is ``candidates`` of each UAV.
    """
    reward, data, energy = np.moveaxis(fly_candidates(cfg, world, seed, per_row), 1, 0)
    return ee_safe_pick(reward, data, energy)


def choose(features: np.ndarray, weights: np.ndarray | None) -> int:
    """Return the candidate of the highest predicted reward whose predicted EE >= candidate 0's.

    ``weights`` (F, len(HEADS)); None (no fit yet) chooses candidate 0, kmax_dash's target.
    """
    if weights is None:
        return 0
    predicted = features @ weights
    return int(ee_safe_pick(predicted[:, 0], predicted[:, 1], predicted[:, 2]))


def local_objective(weights: np.ndarray, x: np.ndarray, y: np.ndarray,
                    anchors: Sequence[tuple[float, np.ndarray]], ridge: float = RIDGE) -> float:
    """L_j(W) of the module docstring, for samples x (n, F), y (n, len(HEADS))."""
    residual = x @ weights - y
    value = 0.5 * (residual ** 2).sum() / len(x) + 0.5 * ridge * (weights ** 2).sum()
    return float(value + sum(0.5 * mu * ((weights - ref) ** 2).sum() for mu, ref in anchors))


def local_fit(gram: np.ndarray, moments: np.ndarray,
              anchors: Sequence[tuple[float, np.ndarray]], ridge: float = RIDGE) -> np.ndarray:
    """Return the minimiser of L_j: (G + (ridge + sum mu) I)^-1 (M + sum mu R).

    ``gram`` = x^T x / n (F, F), ``moments`` = x^T y / n (F, len(HEADS)).
    """
    shift = ridge + sum(mu for mu, _ in anchors)
    rhs = moments + sum((mu * ref for mu, ref in anchors), np.zeros_like(moments))
    return np.linalg.solve(gram + shift * np.eye(len(gram)), rhs)


def _objective_is_proximal_only(method: FLMethod) -> bool:
    cls = type(method)
    return all(getattr(cls, name) is getattr(FLMethod, name)
               for name in ("extra_loss", "step_scale", "after_iteration")) and \
        not cls.needs_global_policy


class TargetCriticClients:
    """The clients' side: each UAV's samples, its local fits, and its choices of target.

    The federated vector is W (len(FEATURES), len(HEADS)), flat.
    """

    def __init__(self, cfg: ExperimentConfig, num_clients: int, seed: int,
                 explore: float = EXPLORE, client_ids: Sequence[int] | None = None):
        self.cfg, self.num_clients, self.explore = cfg, num_clients, float(explore)
        self.method = get_method(cfg.method.name)(cfg, num_clients)
        if not _objective_is_proximal_only(self.method):
            raise ConfigError(f"method {cfg.method.name!r} changes more than proximal terms of "
                              "the local objective (a policy-space loss or scaled SGD steps); "
                              "the target critic is fitted in closed form and takes fedavg, "
                              "fedprox, feddpr or another proximal-only method")
        f, h = len(FEATURES), len(HEADS)
        self.gram = np.zeros((num_clients, f, f))
        self.moments = np.zeros((num_clients, f, h))
        self.samples = np.zeros(num_clients, dtype=np.int64)
        self.local = np.zeros((num_clients, f, h))
        self.global_weights: np.ndarray | None = None
        self.round_index = 0
        # The study's committed runs draw the fleet's exploration from one stream, client by
        # client; with ``client_ids`` (the node graph's learner) each client has its own, so
        # its draws do not depend on the process it runs in.
        if client_ids is None:
            self.rngs = [np.random.default_rng([int(seed), 0x7A46E7])] * num_clients
        else:
            self.rngs = [np.random.default_rng([int(seed), 0x7A46E7, int(c)])
                         for c in client_ids]

    def start_round(self, round_index: int, global_params: np.ndarray | None,
                    mu_global: float) -> None:
        """Take the global critic (None before the first aggregation) and the round's mu."""
        self.round_index = int(round_index)
        self.method.start_round(self.round_index, mu_global)
        self.global_weights = (None if global_params is None else
                               np.asarray(global_params, np.float64).reshape(self.local.shape[1:]))

    def choices(self, per_client_features: Sequence[np.ndarray], training: bool) -> list[int]:
        """Each client's candidate: the global critic's choice, or random while exploring."""
        picked = []
        for features, rng in zip(per_client_features, self.rngs):
            best = choose(features, self.global_weights)
            if training and rng.random() < self.explore:
                best = int(rng.integers(len(features)))
            picked.append(best)
        return picked

    def record(self, client: int, features: np.ndarray, outcome: np.ndarray) -> None:
        """Add one flown candidate's features (F,) and outcome (len(HEADS),) to its samples."""
        self.gram[client] += np.outer(features, features)
        self.moments[client] += np.outer(features, outcome)
        self.samples[client] += 1

    def anchors(self, old: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """Return the method's proximal anchors [(mu, reference)] for a local iteration."""
        if self.global_weights is None:   # nothing to be near yet: the first round's fit
            return []
        ctx = MinibatchContext(theta=old, theta_old=old, theta_global=self.global_weights,
                               round_index=self.round_index, obs=None, mean=None,
                               log_std=None)
        return [(float(mu), ref) for mu, ref in self.method.proximal_anchors(ctx) if mu]

    def update(self) -> np.ndarray:
        """Each client's local fit (Algorithm 1's local iterations); returns (C, F·H) float32.

        A client starts from the global critic and runs ``fl.local_iterations`` exact
        minimisations of its objective, each anchored at the iterate before it (W_old).
        """
        for c in range(self.num_clients):
            n = max(int(self.samples[c]), 1)
            weights = (self.global_weights.copy() if self.global_weights is not None
                       else np.zeros(self.local.shape[1:]))
            for _ in range(self.cfg.fl.local_iterations):
                weights = local_fit(self.gram[c] / n, self.moments[c] / n, self.anchors(weights))
            self.local[c] = weights
        return self.local.reshape(self.num_clients, -1).astype(np.float32)

    def num_samples(self) -> np.ndarray:
        return self.samples.copy()
