"""The PPO loss head and its gradient, written out: autograd's bits without autograd.

The "head" is what sits on top of the two MLPs on a minibatch: the Gaussian log-probability,
the policy objective (PPO-Penalty with its KL(pi_old || pi_theta), or PPO-Clip) and the value
loss, per client. Its inputs are the policy means (C, B, A), the log-std (C, 1, A) and the
values (C, B, 1). Under autograd it cost 0.3-0.6 ms a minibatch on this VM (whose speed
moves), more than half of it the graph's bookkeeping (~40 nodes over small tensors): about
15 % of a FedDPR round. By hand it takes under half of that.

``head_gradients`` computes d(sum_j loss_j) / d(means, log-std, values) as autograd does:
- each node's backward formula as autograd's derivatives define it, the same ATen op on the
  same operands (the same views and layouts, so reductions sum in the same order);
- contributions to a tensor used several times summed in the order autograd's engine
  delivers them (highest sequence number first among ready nodes, i.e. roughly the reverse
  of creation order).
Multiplications by -1, 1/2 and 2 are exact, so a few neighbouring ops are merged where that
leaves every rounding unchanged; each such spot says so. tests/agents/test_loss_head.py holds
the bits equal to autograd's for both objectives, several shapes and edge values.

Methods with an ``extra_loss`` (FedKL) keep autograd for the whole head: their terms share
the means and log-std, and the order of those sums is autograd's.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from feddpr_agents.ppo import diag_gaussian_kl_parts, gaussian_log_prob_parts


@dataclass
class HeadGradients:
    mean: torch.Tensor            # (C, B, A) d loss / d policy mean
    log_std: torch.Tensor         # (C, 1, A) d loss / d log-std
    value: torch.Tensor           # (C, B, 1) d loss / d value output
    policy_loss: torch.Tensor | None = None   # (C,), when asked for
    value_loss: torch.Tensor | None = None    # (C,)


def head_gradients(objective: str, mb: dict, mean: torch.Tensor, log_std: torch.Tensor,
                   value_out: torch.Tensor, beta: torch.Tensor, clip_ratio: float,
                   value_coef: float, losses: bool = False) -> HeadGradients:
    """Return the gradients of sum_j [policy_loss_j + value_loss_j], bit for bit.

    The loss parts are ppo.penalty_policy_loss or ppo.clip_policy_loss, and ppo.value_loss;
    the gradients have the bits ``loss.sum().backward()`` gives.

    ``mb`` holds actions, old_logp, adv, returns (and old_mean, old_log_std for "penalty");
    ``losses=True`` also returns the loss values (C,), computed as ppo.py computes them.
    """
    c, b = mean.shape[0], mean.shape[1]
    # ---- forward: the ops of ppo.py's functions, keeping what the backward reads
    logp, d, e, z, t1 = gaussian_log_prob_parts(mean, log_std, mb["actions"])
    ratio = torch.exp(logp - mb["old_logp"])
    adv = mb["adv"]
    values = value_out.squeeze(-1)
    vd = values - mb["returns"]
    out = HeadGradients(None, None, None)
    if losses:
        out.value_loss = value_coef * (vd ** 2).mean(1)

    # ---- value loss: value_coef * mean_b (v - R)^2. MulBackward -> MeanBackward gives the
    # constant fl(fl(value_coef) / B); PowBackward multiplies by 2 * (v - R).
    g_mean_v = torch.full((c,), value_coef).unsqueeze(1).expand(c, b) / b
    out.value = (g_mean_v * (vd * 2.0)).unsqueeze(-1)

    # ---- policy objective -> d loss / d ratio
    # MeanBackward of -mean_b(...): NegBackward's -1, expanded and divided by B
    g_minus_mean = torch.full((c,), -1.0).unsqueeze(1).expand(c, b) / b
    if objective == "penalty":
        kl, var_ratio, mean_diff, mean_diff_sq, inv_var = diag_gaussian_kl_parts(
            mb["old_mean"], mb["old_log_std"], mean, log_std, terms=losses)
        if losses:
            out.policy_loss = -(ratio * adv).mean(1) + beta * kl.mean(1)
        g_ratio = g_minus_mean * adv
    elif objective == "clip":
        lo, hi = 1.0 - clip_ratio, 1.0 + clip_ratio
        clipped = torch.clamp(ratio, lo, hi)
        ra, ca = ratio * adv, clipped * adv
        if losses:
            out.policy_loss = -torch.minimum(ra, ca).mean(1)
        # MinimumBackward: ties split the gradient in halves
        tie = torch.where(ra == ca, g_minus_mean / 2, g_minus_mean)
        g_ra = tie.masked_fill(ra > ca, 0)
        g_ca = tie.masked_fill(ra < ca, 0)
        # ClampBackward passes the gradient inside [lo, hi]; the engine delivers the
        # product's gradient (ratio * adv, created later) before the clamp's
        g_clipped = g_ca * adv
        in_band = (ratio >= lo).logical_and_(ratio <= hi)
        g_ratio = g_ra * adv + torch.where(in_band, g_clipped, torch.scalar_tensor(0.0))
    else:
        raise ValueError(f"unknown policy objective {objective!r}")

    # ---- d ratio -> d log-prob -> (mean, log-std), gaussian_log_prob's graph backwards
    g_logp = g_ratio * ratio                                   # ExpBackward
    g_t4 = g_logp.unsqueeze(-1).expand(mean.shape)             # SumBackward(-1)
    c_log_prob_sub = torch.neg(g_t4).sum(1, keepdim=True)      # SubBackward: - log_std
    g_z = g_t4 * t1 + (g_t4 * z) * -0.5                        # MulBackward x2, summed
    g_d = g_z * e
    g_e = (g_z * d).sum(1, keepdim=True)                       # broadcast e: sum_to
    c_log_prob_exp = (g_e * e).neg()                           # ExpBackward, NegBackward
    g_mean_log_prob = torch.neg(g_d)                           # SubBackward: actions - mean

    if objective == "clip":
        # log_std's two contributions (a sum of two is order-free); mean's one
        out.log_std = c_log_prob_sub + c_log_prob_exp
        out.mean = g_mean_log_prob
        return out

    # ---- PPO-Penalty: beta * mean_b KL(pi_old || pi_theta), diag_gaussian_kl's graph
    g_kl = beta.unsqueeze(1).expand(c, b) / b                  # MulBackward(beta), MeanBackward
    g_u4 = g_kl.unsqueeze(-1).expand(mean.shape)               # SumBackward(-1), SubBackward
    c_kl_log_std = g_u4.sum(1, keepdim=True)                   # + log_std_q (broadcast)
    g_u2 = g_u4 * 0.5                                          # 0.5 * (var_ratio + mean_term)
    g_var_ratio = g_u2.sum(1, keepdim=True)                    # broadcast var_ratio: sum_to
    g_mean_diff_sq = g_u2 * inv_var
    g_inv_var = (g_u2 * mean_diff_sq).sum(1, keepdim=True)
    # exp(-2 log_std): ExpBackward, then MulBackward by -2.0
    c_kl_inv_var = (g_inv_var * inv_var) * -2.0
    # PowBackward (grad * 2 (m_old - m)), then SubBackward's negation: one rounding either way
    g_mean_kl = g_mean_diff_sq * (mean_diff * -2.0)
    # exp(2 (log_std_p - log_std_q)): ExpBackward, MulBackward by 2.0, SubBackward's negation
    c_kl_var_ratio = (g_var_ratio * var_ratio) * -2.0
    # the engine's order of log_std's five contributions
    out.log_std = (((c_kl_log_std + c_kl_inv_var) + c_kl_var_ratio) + c_log_prob_sub
                   ) + c_log_prob_exp
    out.mean = g_mean_kl + g_mean_log_prob
    return out
