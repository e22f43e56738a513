"""PPO pieces, batched over C clients: rollout buffer, GAE, losses, KL, beta rule, SGD step.

Everything works on a leading client axis C; no operation mixes clients, so a client's
numbers do not depend on which other clients share the batch (see networks.py for the one
matmul shape that needed care).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from feddpr_core.config import PPOConfig

# The paper's beta rule: adapt when KL leaves [target / 1.1, 1.1 * target]. FedKL's sigma
# rule (methods/fedkl.py) uses the same band around its norm target.
KL_ADAPT_BAND = 1.1
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------- distributions
def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor,
                      actions: torch.Tensor) -> torch.Tensor:
    """Return log N(actions; mean, diag(exp(log_std))^2), summed over the action axis -> (C, N)."""
    return gaussian_log_prob_parts(mean, log_std, actions)[0]


def gaussian_log_prob_parts(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor):
    """Return gaussian_log_prob and the intermediates its gradient reads (loss_head.py).

    (log_prob, actions - mean, exp(-log_std), z, -0.5 z); the ops of -0.5 z^2 - log_std - c.
    """
    diff = actions - mean
    inv_std = torch.exp(-log_std)
    z = diff * inv_std
    half_neg_z = -0.5 * z
    return (half_neg_z * z - log_std - _LOG_SQRT_2PI).sum(-1), diff, inv_std, z, half_neg_z


def diag_gaussian_kl(mean_p: torch.Tensor, log_std_p: torch.Tensor,
                     mean_q: torch.Tensor, log_std_q: torch.Tensor) -> torch.Tensor:
    """Closed-form KL(p || q) of diagonal Gaussians, summed over the action axis -> (C, N).

    sum_d [log s_q - log s_p + (s_p^2 + (m_p - m_q)^2) / (2 s_q^2) - 1/2].
    """
    return diag_gaussian_kl_parts(mean_p, log_std_p, mean_q, log_std_q)[0]


def diag_gaussian_kl_parts(mean_p: torch.Tensor, log_std_p: torch.Tensor,
                           mean_q: torch.Tensor, log_std_q: torch.Tensor, terms: bool = True):
    """Return diag_gaussian_kl (None unless ``terms``) and the intermediates its gradient reads.

    The intermediates (loss_head.py): (kl, s_p^2 / s_q^2, m_p - m_q, (m_p - m_q)^2, 1 / s_q^2).
    """
    var_ratio = torch.exp(2.0 * (log_std_p - log_std_q))
    mean_diff = mean_p - mean_q
    mean_diff_sq = mean_diff ** 2
    inv_var = torch.exp(-2.0 * log_std_q)
    kl = None
    if terms:
        kl = (log_std_q - log_std_p + 0.5 * (var_ratio + mean_diff_sq * inv_var) - 0.5).sum(-1)
    return kl, var_ratio, mean_diff, mean_diff_sq, inv_var


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the state-independent diagonal Gaussian, (C, 1, D) -> (C,)."""
    return (log_std + 0.5 + _LOG_SQRT_2PI).sum(-1).reshape(log_std.shape[0])


# ----------------------------------------------------------------------------- advantages
def compute_gae(rewards: np.ndarray, values: np.ndarray, episode_end: np.ndarray,
                gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over a (C, N) rollout of consecutive steps.

    ``episode_end`` (N,) bool marks the last step of each episode. The value after an
    episode's last step is 0: episodes are time-limited to T steps and the objective (eq. 9)
    is the finite sum up to T-1.

    delta_t = r_t + gamma * V_{t+1} * (1 - end_t) - V_t
    A_t     = delta_t + gamma * lam * (1 - end_t) * A_{t+1};   returns R_t = A_t + V_t.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    num_steps = rewards.shape[1]
    next_value = np.zeros(rewards.shape[0])
    next_advantage = np.zeros(rewards.shape[0])
    # time-major contiguous copies: the loop reads and writes rows (same arithmetic, in order)
    rewards_t, values_t = rewards.T.copy(), values.T.copy()
    advantages_t = np.empty_like(rewards_t)
    gamma_lam = gamma * lam
    ends = [bool(e) for e in episode_end[:num_steps]]
    for t in range(num_steps - 1, -1, -1):
        carry = 0.0 if ends[t] else 1.0
        delta = rewards_t[t] + gamma * next_value * carry - values_t[t]
        next_advantage = delta + gamma_lam * carry * next_advantage
        advantages_t[t] = next_advantage
        next_value = values_t[t]
    advantages = np.ascontiguousarray(advantages_t.T)
    returns = advantages + values
    return advantages.astype(np.float32), returns.astype(np.float32)


def normalize_per_client(x: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit std along the sample axis of (C, N), per client."""
    mean = x.mean(dim=1, keepdim=True)
    std = x.std(dim=1, keepdim=True, unbiased=False) if x.shape[1] > 1 else torch.ones_like(mean)
    return (x - mean) / (std + 1e-8)


# ----------------------------------------------------------------------------- losses (C,)
def penalty_policy_loss(logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor,
                        kl_old: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """PPO-Penalty, eqs (12)-(13): -(E[ratio * A] - beta * E[KL(pi_old || pi_theta)])."""
    ratio = torch.exp(logp - logp_old)
    return -(ratio * advantages).mean(1) + beta * kl_old.mean(1)


def clip_policy_loss(logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor,
                     clip_ratio: float) -> torch.Tensor:
    """PPO-Clip: -E[min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A)]."""
    ratio = torch.exp(logp - logp_old)
    clipped = torch.clamp(ratio, 1.0 - clip_ratio, 1.0 + clip_ratio)
    return -torch.minimum(ratio * advantages, clipped * advantages).mean(1)


def value_loss(values: torch.Tensor, returns: torch.Tensor, value_coef: float) -> torch.Tensor:
    """value_coef * E[(V(s) - R)^2] per client."""
    return value_coef * ((values - returns) ** 2).mean(1)


# ----------------------------------------------------------------------------- beta rule
def adapt_beta(beta: np.ndarray, kl: np.ndarray, cfg: PPOConfig) -> np.ndarray:
    """Adapt beta after each local iteration.

    beta *= factor if KL > 1.1 * target, beta /= factor if KL < target / 1.1, then clamp
    to [kl_beta_min, kl_beta_max].
    """
    beta = np.asarray(beta, dtype=np.float64).copy()
    kl = np.asarray(kl, dtype=np.float64)
    beta[kl > KL_ADAPT_BAND * cfg.kl_target] *= cfg.kl_beta_factor
    beta[kl < cfg.kl_target / KL_ADAPT_BAND] /= cfg.kl_beta_factor
    return np.clip(beta, cfg.kl_beta_min, cfg.kl_beta_max)


# ----------------------------------------------------------------------------- SGD step
def clip_coefficients(grad: torch.Tensor, policy_size: int, max_norm: float, mode: str
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Return per-client gradient-norm clipping factors and the norms before clipping.

    The factors are (policy_coef, value_coef) (C,), the norms the policy / value gradient
    norms (C,) before clipping; grad is (C, P), policy first.

    "separate": the policy part and the value part are each clipped to ``max_norm``;
    "joint": one norm over the whole vector (the literal setting).
    """
    policy_norm = torch.linalg.vector_norm(grad[:, :policy_size], dim=1)
    value_norm = torch.linalg.vector_norm(grad[:, policy_size:], dim=1)
    if mode == "separate":
        policy_coef = torch.clamp(max_norm / (policy_norm + 1e-6), max=1.0)
        value_coef = torch.clamp(max_norm / (value_norm + 1e-6), max=1.0)
    elif mode == "joint":
        total = torch.sqrt(policy_norm ** 2 + value_norm ** 2)
        policy_coef = value_coef = torch.clamp(max_norm / (total + 1e-6), max=1.0)
    else:
        raise ValueError(f"unknown grad clip mode {mode!r}")
    return policy_coef, value_coef, policy_norm, value_norm


class RolloutBuffer:
    """Preallocated per-iteration storage, (C, capacity, ...); grows if a rollout runs long."""

    def __init__(self, num_clients: int, capacity: int, obs_dim: int, action_dim: int):
        self.num_clients, self.obs_dim, self.action_dim = num_clients, obs_dim, action_dim
        self.obs = torch.zeros(num_clients, capacity, obs_dim)
        self.actions = torch.zeros(num_clients, capacity, action_dim)
        self.rewards = np.zeros((num_clients, capacity), dtype=np.float32)
        self.episode_end = np.zeros(capacity, dtype=bool)
        # 1 where the step's action acted (ActionAdapter.decided under a sticky action space)
        self.decided = np.ones((num_clients, capacity), dtype=np.float32)
        self.size = 0           # steps stored (obs written by act, reward by observe)
        self.pending = False    # act() called, observe() not yet

    @property
    def capacity(self) -> int:
        return self.obs.shape[1]

    def grow(self) -> None:
        extra = self.capacity
        self.obs = torch.cat([self.obs, torch.zeros(self.num_clients, extra, self.obs_dim)], 1)
        self.actions = torch.cat(
            [self.actions, torch.zeros(self.num_clients, extra, self.action_dim)], 1)
        self.rewards = np.concatenate(
            [self.rewards, np.zeros((self.num_clients, extra), np.float32)], 1)
        self.episode_end = np.concatenate([self.episode_end, np.zeros(extra, bool)])
        self.decided = np.concatenate(
            [self.decided, np.ones((self.num_clients, extra), np.float32)], 1)

    def clear(self) -> None:
        self.size = 0
        self.pending = False
        self.episode_end[:] = False
