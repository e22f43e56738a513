"""What an FL method may change in local training (think of a Flower strategy, client side).

A method says which PPO policy objective it uses ("penalty" or "clip"), may add per-client
loss terms on each minibatch (distribution-space terms through autograd; parameter-space
proximal terms mu/2 ||theta - ref||^2 as (mu, ref) anchors whose exact gradient
mu * (theta - ref) the trainer adds to the flat gradient, which is the same math at a
fraction of the cost of back-propagating through a (C, P) square), may scale each SGD step,
and may adapt its own coefficients after each local iteration. All tensors carry a leading
client axis C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from feddpr_core.config import ExperimentConfig


@dataclass
class MinibatchContext:
    """What a method sees on one SGD step."""

    theta: torch.Tensor            # (C, P) current parameters (values; not differentiable)
    theta_old: torch.Tensor        # (C, P) parameters before this local iteration
    theta_global: torch.Tensor     # (C, P) the global model received this round
    round_index: int
    obs: torch.Tensor              # (C, B, obs_dim) minibatch states
    mean: torch.Tensor             # (C, B, A) current policy mean (differentiable)
    log_std: torch.Tensor          # (C, 1, A) current policy log-std (differentiable)
    global_mean: torch.Tensor | None = None     # (C, B, A) pi_global on the same states
    global_log_std: torch.Tensor | None = None  # (C, 1, A)


def proximal_term(theta: torch.Tensor, reference: torch.Tensor, mu: float) -> torch.Tensor:
    """Return mu / 2 * ||theta - reference||^2 per client (C,).

    It is taken over the whole federated vector (policy and value network).
    """
    return 0.5 * mu * ((theta - reference) ** 2).sum(1)


def add_proximal_gradient(grad: torch.Tensor, theta: torch.Tensor, reference: torch.Tensor,
                          mu: float, scratch: torch.Tensor | None = None) -> None:
    """Add the proximal term's gradient to ``grad``, in place.

    grad += d/dtheta [mu / 2 ||theta - reference||^2] = mu * (theta - reference)
    (``scratch``, shaped like theta, avoids allocating the difference).
    """
    if mu != 0.0:
        diff = (torch.sub(theta, reference, out=scratch) if scratch is not None
                else theta - reference)
        grad.add_(diff, alpha=mu)


# Rows (clients) per block in add_proximal_gradients: two rows of a 47k-parameter model
# (~380 KB per tensor) keep theta, grad and the scratch in L2 across the anchors.
PROXIMAL_BLOCK_ROWS = 2


class RowBlocks:
    """Row-block views of persistent (C, P) tensors, made once and reused.

    The blocks hold ``block_rows`` clients each. Slicing costs ~1.5 us a view, and a FedDPR
    minibatch step would slice ~40 times. Holds a bounded number of tensors (a method may pass
    temporaries).
    """

    MAX_TENSORS = 8

    def __init__(self, rows: int, block_rows: int = PROXIMAL_BLOCK_ROWS):
        self.bounds = [(s, min(s + block_rows, rows)) for s in range(0, rows, block_rows)]
        self._views: dict[int, tuple[torch.Tensor, list[torch.Tensor]]] = {}
        self._scratch: tuple[torch.Tensor, list[torch.Tensor]] | None = None

    def of(self, tensor: torch.Tensor) -> list[torch.Tensor]:
        hit = self._views.get(id(tensor))
        if hit is None or hit[0] is not tensor:
            if len(self._views) >= self.MAX_TENSORS:
                self._views.pop(next(iter(self._views)))
            hit = (tensor, [tensor[s:e] for s, e in self.bounds])
            self._views[id(tensor)] = hit
        return hit[1]

    def scratch(self, scratch: torch.Tensor) -> list[torch.Tensor]:
        """Return views of a (>= block_rows, P) scratch tensor, one per block, sized like it."""
        if self._scratch is None or self._scratch[0] is not scratch:
            self._scratch = (scratch, [scratch[:e - s] for s, e in self.bounds])
        return self._scratch[1]


def add_proximal_gradients(grad: torch.Tensor, theta: torch.Tensor,
                           anchors: list[tuple[float, torch.Tensor]],
                           scratch: torch.Tensor, blocks: RowBlocks | None = None) -> None:
    """add_proximal_gradient for every (mu, reference) anchor, a block of clients at a time.

    Each element gets exactly the same operations in the same order as anchor-by-anchor
    calls over the whole (C, P) tensor (so the result is bit-identical), but a block's rows
    stay in cache between the anchors' passes; on this 2-core VM that halves the cost
    (~1.0 -> 0.5 ms per FedDPR minibatch, memory-bound). ``scratch`` has >= block rows;
    ``blocks`` (made once by the caller) holds the block views.
    """
    anchors = [(mu, ref) for mu, ref in anchors if mu != 0.0]
    if not anchors:
        return
    if blocks is None:
        blocks = RowBlocks(grad.shape[0])
    references = [(mu, blocks.of(ref)) for mu, ref in anchors]
    for k, (grad_block, theta_block, diff) in enumerate(
            zip(blocks.of(grad), blocks.of(theta), blocks.scratch(scratch))):
        for mu, reference in references:
            # add_proximal_gradient on the block: grad += mu * (theta - reference)
            torch.sub(theta_block, reference[k], out=diff)
            grad_block.add_(diff, alpha=mu)


class FLMethod:
    name = "base"
    policy_objective = "penalty"     # "penalty" (PPO-Penalty) or "clip" (PPO-Clip)
    needs_global_policy = False      # True: the trainer fills global_mean/global_log_std

    def __init__(self, cfg: ExperimentConfig, num_clients: int):
        self.cfg = cfg
        self.num_clients = num_clients
        self.mu_global = 0.0
        if cfg.method.policy_objective != "method":     # one objective for every method
            self.policy_objective = cfg.method.policy_objective

    def start_round(self, round_index: int, mu_global: float) -> None:
        self.mu_global = float(mu_global)

    def extra_loss(self, ctx: MinibatchContext) -> torch.Tensor | None:
        """Return the per-client extra loss (C,) added to the PPO loss, or None.

        A method that overrides this is differentiated by autograd; the others get the PPO head's
        gradient by hand (loss_head.py), with the same bits.
        """
        return None

    def proximal_anchors(self, ctx: MinibatchContext) -> list[tuple[float, torch.Tensor]]:
        """Parameter-space terms mu/2 ||theta - ref||^2 as [(mu, ref (C, P)), ...]."""
        return []

    def step_scale(self, step_in_round: int) -> float:
        """Multiplier of the k-th SGD step of the round (k from 0)."""
        return 1.0

    def after_iteration(self, measures: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Adapt coefficients after a local iteration; returns stats to report."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state:
            raise ValueError(f"method {self.name} has no state, got keys {sorted(state)}")
