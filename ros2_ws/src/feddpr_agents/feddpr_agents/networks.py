"""The federated model: policy + value MLPs stored as one flat float32 vector.

A client's whole model is a flat vector ``theta`` of ``layout.total_size`` float32 numbers.
``ModelLayout`` says which slice of it is which tensor. The policy tensors come first, so
``theta[:layout.policy_size]`` is the policy (incl. its log-std) and the rest is the value
network; the separate gradient clip and the per-part statistics rely on that order.

Names follow PyTorch's ``nn.Linear`` convention: ``policy.0.weight`` has shape (out, in).

``BatchedModel`` evaluates C clients' models at once from a (C, P) tensor with batched
matmuls (``torch.baddbmm``). Every formulation here was chosen so that a client's numbers are
bit-identical whether it runs alone (C=1) or batched with others: on CPU a width-1 output
layer through ``bmm`` switches to a different BLAS path when C == 1 (gemv), so width-1 layers
are computed as an elementwise product and a sum over the last axis instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch

from feddpr_core.config import PPOConfig

ACTION_DIM = 2


@dataclass(frozen=True)
class ModelLayout:
    """Ordered (name, shape, offset) of every tensor in the flat parameter vector."""

    names: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    offsets: tuple[int, ...]
    total_size: int
    policy_size: int             # theta[:policy_size] is the policy, the rest the value net
    obs_dim: int
    action_dim: int
    policy_hidden: tuple[int, ...]
    value_hidden: tuple[int, ...]

    def size_of(self, name: str) -> int:
        return int(np.prod(self.shapes[self.names.index(name)]))

    def slice_of(self, name: str) -> slice:
        i = self.names.index(name)
        return slice(self.offsets[i], self.offsets[i] + int(np.prod(self.shapes[i])))

    def to_flat(self, tensors: Mapping[str, np.ndarray]) -> np.ndarray:
        """Flatten a dict name -> array (exact shapes, all names) to a float32 vector (P,)."""
        missing = set(self.names) - set(tensors)
        extra = set(tensors) - set(self.names)
        if missing or extra:
            raise ValueError(f"tensor names do not match the layout: missing {sorted(missing)}, "
                             f"unexpected {sorted(extra)}")
        flat = np.empty(self.total_size, dtype=np.float32)
        for name, shape in zip(self.names, self.shapes):
            value = np.asarray(tensors[name], dtype=np.float32)
            if value.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {value.shape}")
            flat[self.slice_of(name)] = value.ravel()
        return flat

    def from_flat(self, flat) -> dict[str, np.ndarray]:
        """Split a flat (P,) or (C, P) numpy array / torch tensor into a dict of views.

        The views have shapes ``shape`` or ``(C, *shape)``.
        """
        if flat.shape[-1] != self.total_size:
            raise ValueError(f"flat parameters have {flat.shape[-1]} entries, the layout "
                             f"needs {self.total_size}")
        lead = tuple(flat.shape[:-1])
        return {name: flat[..., self.slice_of(name)].reshape(lead + shape)
                for name, shape in zip(self.names, self.shapes)}


def _mlp_tensors(prefix: str, widths: list[int]) -> list[tuple[str, tuple[int, ...]]]:
    tensors = []
    for i, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:])):
        tensors.append((f"{prefix}.{i}.weight", (fan_out, fan_in)))
        tensors.append((f"{prefix}.{i}.bias", (fan_out,)))
    return tensors


def build_layout(obs_dim: int, ppo_cfg: PPOConfig, action_dim: int = ACTION_DIM) -> ModelLayout:
    """Lay out the policy and value MLPs' parameters.

    Policy MLP obs -> hidden (tanh) -> action mean, log-std (action_dim,); value MLP
    obs -> hidden (tanh) -> 1 (linear).
    """
    if obs_dim < 1:
        raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
    policy = _mlp_tensors("policy", [obs_dim, *ppo_cfg.policy_hidden, action_dim])
    policy.append(("policy.log_std", (action_dim,)))
    value = _mlp_tensors("value", [obs_dim, *ppo_cfg.value_hidden, 1])
    names, shapes, offsets = [], [], []
    offset = 0
    policy_size = 0
    for name, shape in policy + value:
        names.append(name)
        shapes.append(shape)
        offsets.append(offset)
        offset += int(np.prod(shape))
        if name.startswith("policy."):
            policy_size = offset
    return ModelLayout(tuple(names), tuple(shapes), tuple(offsets), offset, policy_size,
                       obs_dim, action_dim, tuple(ppo_cfg.policy_hidden),
                       tuple(ppo_cfg.value_hidden))


def parameter_count(obs_dim: int, ppo_cfg: PPOConfig, action_dim: int = ACTION_DIM) -> int:
    """Return the sum over layers of (fan_in + 1) * fan_out, plus action_dim log-stds."""
    def mlp(widths):
        return sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:]))
    return (mlp([obs_dim, *ppo_cfg.policy_hidden, action_dim]) + action_dim
            + mlp([obs_dim, *ppo_cfg.value_hidden, 1]))


def init_parameters(layout: ModelLayout, seed: int, initial_log_std: float = 0.0) -> np.ndarray:
    """Deterministic, platform-independent init from ``seed`` (numpy PCG64 uniforms only).

    PyTorch-default-style weights W ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)); biases 0; the
    policy's output layer is scaled by 0.01 so the initial mean action is ~0 and the first
    rollouts explore with the log-std noise alone; log-std = ``initial_log_std``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    last_policy_weight = [n for n in layout.names if n.startswith("policy.")
                          and n.endswith(".weight")][-1]
    tensors: dict[str, np.ndarray] = {}
    for name, shape in zip(layout.names, layout.shapes):
        if name == "policy.log_std":
            tensors[name] = np.full(shape, initial_log_std, dtype=np.float32)
        elif name.endswith(".bias"):
            tensors[name] = np.zeros(shape, dtype=np.float32)
        else:
            bound = 1.0 / math.sqrt(shape[1])
            weight = rng.uniform(-bound, bound, size=shape)
            if name == last_policy_weight:
                weight *= 0.01
            tensors[name] = weight.astype(np.float32)
    return layout.to_flat(tensors)


def batched_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x`` (C, N, in), weight (C, out, in), bias (C, out) -> (C, N, out), batch-size stable."""
    if weight.shape[1] == 1:
        # bmm with one output column takes a C-dependent BLAS path; this one does not.
        return (x * weight).sum(-1, keepdim=True) + bias.unsqueeze(1)
    return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


class BatchedModel:
    """Functional forward passes of C models.

    ``tensors`` is the list of per-tensor arrays in layout order, each (C, *shape): either views
    into a (C, P) flat tensor (``split``) or the trainer's leaf parameters, which themselves
    are views of the trainer's flat storage.
    """

    def __init__(self, layout: ModelLayout):
        self.layout = layout
        index = {name: i for i, name in enumerate(layout.names)}
        self._policy_layers = [(index[f"policy.{i}.weight"], index[f"policy.{i}.bias"])
                               for i in range(len(layout.policy_hidden) + 1)]
        self._value_layers = [(index[f"value.{i}.weight"], index[f"value.{i}.bias"])
                              for i in range(len(layout.value_hidden) + 1)]
        self._log_std = self.log_std_index = index["policy.log_std"]
        self._sizes = [int(np.prod(shape)) for shape in layout.shapes]

    def split(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """(C, P) -> views (C, *shape) per tensor, in layout order."""
        c = flat.shape[0]
        return [part.view(c, *shape) for part, shape in
                zip(flat.split(self._sizes, dim=1), self.layout.shapes)]

    def layers(self, tensors, net: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
        pairs = self._policy_layers if net == "policy" else self._value_layers
        return [(tensors[w], tensors[b]) for w, b in pairs]

    @staticmethod
    def mlp(x: torch.Tensor, layers) -> torch.Tensor:
        for weight, bias in layers[:-1]:
            x = torch.tanh(batched_linear(x, weight, bias))
        weight, bias = layers[-1]
        return batched_linear(x, weight, bias)

    # ---- training: forward that keeps the activations, and its hand-written backward ----
    # Autograd over the MLPs costs as much bookkeeping as arithmetic at these sizes, so the
    # trainer runs autograd only on the small loss "head" (means, values, log-std) and
    # back-propagates through the MLPs here. Every step is the ATen call autograd itself
    # makes for that op (the same kernels on the same strides), so the gradients are the
    # bits autograd gives (tests/agents/test_networks.py checks it).
    @staticmethod
    def mlp_with_activations(x: torch.Tensor, layers) -> list[torch.Tensor]:
        """[input, tanh(h1), ..., output] of ``mlp(x, layers)`` (call under no_grad)."""
        activations = [x]
        for k, (weight, bias) in enumerate(layers):
            x = batched_linear(x, weight, bias)
            if k < len(layers) - 1:
                x = torch.tanh(x)
            activations.append(x)
        return activations

    @staticmethod
    def mlp_backward(grad_out: torch.Tensor, activations: list[torch.Tensor], layers,
                     grad_layers) -> None:
        """Write d loss / d (weight, bias) of every layer into ``grad_layers``.

        ``grad_layers`` are views shaped like ``layers``; d loss / d output is given, and the
        input's gradient is not needed.
        """
        grad = grad_out
        for k in range(len(layers) - 1, -1, -1):
            weight, _ = layers[k]
            grad_weight, grad_bias = grad_layers[k]
            if k < len(layers) - 1:
                grad = torch.ops.aten.tanh_backward(grad, activations[k + 1])
            x = activations[k]
            # the broadcast bias (C, 1, out): autograd reduces with sum(dim 1, keepdim); the
            # same reduction written straight into the strided view (keepdim only shapes it)
            torch.sum(grad, 1, out=grad_bias)
            if weight.shape[1] == 1:    # batched_linear's elementwise path: (x * w).sum(-1)
                expanded = grad.expand(x.shape)
                grad_weight.copy_((expanded * x).sum(1, keepdim=True))
                if k > 0:
                    grad = expanded * weight
            else:                       # baddbmm(bias, x, weight^T)
                # exactly autograd's op for mat2 = weight^T: x^T grad, then transposed. The
                # shorter grad^T x has the same products but MKL may order its sums by shape
                # and batch size (on AMD it did for the 2-wide output layer: batched and
                # alone then differed); the transposed copy costs nothing measurable here.
                grad_weight.copy_(torch.bmm(x.transpose(1, 2), grad).transpose(1, 2))
                if k > 0:
                    grad = grad.bmm(weight)

    def policy_mean(self, tensors, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` (C, N, obs_dim) -> action means (C, N, action_dim)."""
        return self.mlp(obs, self.layers(tensors, "policy"))

    def log_std(self, tensors) -> torch.Tensor:
        """(C, 1, action_dim), broadcastable against (C, N, action_dim)."""
        return tensors[self._log_std].unsqueeze(1)

    def value(self, tensors, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` (C, N, obs_dim) -> state values (C, N)."""
        return self.mlp(obs, self.layers(tensors, "value")).squeeze(-1)
