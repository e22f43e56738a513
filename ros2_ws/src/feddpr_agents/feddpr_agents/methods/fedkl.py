"""FedKL (Xie & Song, JSAC 2023): dual KL penalties in distribution space.

Local loss = PPO-Penalty (adaptive beta * KL(pi_old || pi_theta))
             + sigma_j * mean_s sqrt(KL(pi_global || pi_theta)(s) + eps)
on the minibatch states. ``eps`` keeps the gradient of the sqrt finite at theta ==
theta_global, where every round starts (the KL is clamped at 0 first: rounding can make
a zero KL slightly negative).

sigma_j adapts after each local iteration towards the norm target (method.fedkl_sigma_target):
n_j = mean_s sqrt(KL(pi_global || pi_theta)) on the iteration's batch after the update;
sigma *= factor if n > 1.1 * target, sigma /= factor if n < target / 1.1, clamped to
[fedkl_sigma_min, fedkl_sigma_max]. (FedKL's code floors sigma at its initial value; that
would pin it at 0.5 with a small KL, so we let it move both ways.)
"""

from __future__ import annotations

import numpy as np
import torch

from feddpr_agents.methods.base import FLMethod, MinibatchContext
from feddpr_agents.ppo import KL_ADAPT_BAND, diag_gaussian_kl

SQRT_EPS = 1e-8


def adapt_sigma(sigma: np.ndarray, norm: np.ndarray, target: float, factor: float,
                sigma_min: float, sigma_max: float) -> np.ndarray:
    sigma = np.asarray(sigma, dtype=np.float64).copy()
    norm = np.asarray(norm, dtype=np.float64)
    sigma[norm > KL_ADAPT_BAND * target] *= factor
    sigma[norm < target / KL_ADAPT_BAND] /= factor
    return np.clip(sigma, sigma_min, sigma_max)


class FedKL(FLMethod):
    name = "fedkl"
    policy_objective = "penalty"
    needs_global_policy = True

    def __init__(self, cfg, num_clients: int):
        super().__init__(cfg, num_clients)
        self.sigma = np.full(num_clients, cfg.method.fedkl_sigma_init, dtype=np.float64)

    def extra_loss(self, ctx: MinibatchContext):
        kl_global = diag_gaussian_kl(ctx.global_mean, ctx.global_log_std, ctx.mean, ctx.log_std)
        # rounding can make a ~0 KL slightly negative; clamp before the sqrt
        sqrt_kl = torch.sqrt(kl_global.clamp(min=0.0) + SQRT_EPS).mean(1)
        return torch.as_tensor(self.sigma, dtype=sqrt_kl.dtype) * sqrt_kl

    def after_iteration(self, measures):
        m = self.cfg.method
        self.sigma = adapt_sigma(self.sigma, measures["global_kl_norm"], m.fedkl_sigma_target,
                                 m.fedkl_sigma_factor, m.fedkl_sigma_min, m.fedkl_sigma_max)
        return {"sigma": self.sigma.copy()}

    def state_dict(self):
        return {"sigma": self.sigma.tolist()}

    def load_state_dict(self, state):
        sigma = np.asarray(state["sigma"], dtype=np.float64)
        if sigma.shape != (self.num_clients,):
            raise ValueError(f"fedkl sigma has shape {sigma.shape}, "
                             f"expected ({self.num_clients},)")
        self.sigma = sigma
