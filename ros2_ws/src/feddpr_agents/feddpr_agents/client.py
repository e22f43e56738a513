"""LocalTrainer: C federated clients trained as one batched computation (Algorithm 1, l. 5-11).

One round:
    trainer.start_round(r, theta_global, mu_global)
    for i in range(I):                      # local iterations
        obs = world.reset(seed)             # caller's job (or collect_and_update(world, seeds))
        until done: a = trainer.act(obs); res = world.step(a)
                    trainer.observe(res.reward, res.done)
        stats = trainer.update()            # GAE + the method's objective, epochs x minibatches
    upload trainer.local_params(), trainer.num_samples()

Determinism: client j draws its action noise and minibatch permutations from its own numpy
generator seeded by SeedSequence([seed, j]) (j = its UAV index), and nothing in the batched
computation mixes clients, so its parameters are bit-identical whether it is trained alone
(C=1) or with others.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Sequence

import numpy as np
import torch

from feddpr_core.config import ExperimentConfig

from feddpr_agents.action_space import ActionAdapter
from feddpr_agents.loss_head import head_gradients
from feddpr_agents.methods.base import (PROXIMAL_BLOCK_ROWS, FLMethod, MinibatchContext,
                                        RowBlocks, add_proximal_gradients, proximal_term)
from feddpr_agents.methods.registry import get_method
from feddpr_agents.networks import BatchedModel, ModelLayout
from feddpr_agents.ppo import (RolloutBuffer, adapt_beta, clip_coefficients, clip_policy_loss,
                               compute_gae, diag_gaussian_kl, gaussian_entropy, gaussian_log_prob,
                               normalize_per_client, penalty_policy_loss, value_loss)


_MINUS_ONE, _ONE = np.float32(-1.0), np.float32(1.0)


class LocalTrainer:
    def __init__(self, cfg: ExperimentConfig, layout: ModelLayout, client_ids: Sequence[int],
                 seed: int):
        self.cfg, self.ppo, self.layout = cfg, cfg.ppo, layout
        self.client_ids = tuple(int(j) for j in client_ids)
        if not self.client_ids or len(set(self.client_ids)) != len(self.client_ids):
            raise ValueError(f"client_ids must be distinct and non-empty, got {client_ids}")
        self.num_clients = c = len(self.client_ids)
        self.seed = int(seed)
        self.model = BatchedModel(layout)
        self.method = get_method(cfg.method.name)(cfg, c)
        self.adapter = ActionAdapter.for_config(cfg)
        self.rngs = [np.random.default_rng(np.random.SeedSequence([self.seed, j]))
                     for j in self.client_ids]
        self.beta = np.full(c, self.ppo.kl_beta_init, dtype=np.float64)

        # theta lives in one flat (C, P) tensor and its gradient in another; per-tensor views
        # of both (and the autograd leaf of the log-std, whose .grad is a view of theta_grad)
        # mean proximal terms, clipping and the SGD step are single (C, P) operations and
        # nothing is ever copied between the two forms.
        p = layout.total_size
        self.theta = torch.zeros(c, p)
        self.theta_grad = torch.zeros(c, p)
        self.theta_global = torch.zeros(c, p)
        self.theta_old = torch.zeros(c, p)
        self._scratch = torch.zeros(min(c, PROXIMAL_BLOCK_ROWS), p)
        self._row_blocks = RowBlocks(c)
        self._zeros = torch.zeros(c)
        self.params = [view.detach().requires_grad_(True) for view in self.model.split(self.theta)]
        for leaf, grad in zip(self.params, self.model.split(self.theta_grad)):
            leaf.grad = grad
        # training forward/backward: layer views of theta and of theta_grad (the same strides
        # as the leaves, so the same BLAS paths); log-std is the one autograd leaf in use
        theta_views, grad_views = self.model.split(self.theta), self.model.split(self.theta_grad)
        self._theta_policy = self.model.layers(theta_views, "policy")
        self._theta_value = self.model.layers(theta_views, "value")
        self._grad_policy = self.model.layers(grad_views, "policy")
        self._grad_value = self.model.layers(grad_views, "value")
        self._log_std_grad = self.theta_grad[:, layout.slice_of("policy.log_std")]
        self._log_std_now = self.model.log_std(theta_views)       # (C, 1, A) view of theta
        # The loss head's gradient by hand (loss_head.py, autograd's bits at under half its
        # cost) unless the method adds its own terms to the loss: those stay on autograd.
        self._hand_head = type(self.method).extra_loss is FLMethod.extra_loss
        # act(): per policy layer (bias (C, 1, out), weight^T (C, in, out)), views of theta
        # made once, and preallocated (C, 1, out) outputs; the last one is the mean.
        # A width-1 layer (batched_linear's elementwise path) takes the generic BatchedModel.mlp.
        policy_layers = self._theta_policy
        self._act_generic = (policy_layers if any(w.shape[1] == 1 for w, _ in policy_layers)
                             else None)
        self._act_layers = [(bias.unsqueeze(1), weight.transpose(1, 2))
                            for weight, bias in policy_layers]
        self._act_out = [torch.zeros(c, 1, weight.shape[1]) for weight, _ in policy_layers]
        self._act_mean = self._act_out[-1]
        self._act_mean_np = self._act_mean.numpy()[:, 0]      # (C, A) view of the mean
        self._log_std_slice = layout.slice_of("policy.log_std")
        self._global_tensors = self.model.split(self.theta_global)

        if self.ppo.optimizer == "adam":
            self._adam_m, self._adam_v = torch.zeros(c, p), torch.zeros(c, p)
            self._adam_g, self._adam_d = torch.zeros(c, p), torch.zeros(c, p)
        self.round_index = -1
        self.mu_global = 0.0
        self.iteration = 0             # local iterations done this round
        self.sgd_steps = 0             # SGD steps this round (FMARL's k)
        self.last_step_scales: list[float] = []
        self._samples = np.zeros(c, dtype=np.int64)
        capacity = cfg.env.episode_steps * self.ppo.episodes_per_iteration
        self.buffer = RolloutBuffer(c, capacity, layout.obs_dim, layout.action_dim)
        self._scaled_noise = torch.zeros(c, 0, layout.action_dim)   # std * N(0, 1), per step
        self._noise_np = self._scaled_noise.numpy()
        self._bind_rollout_views()

    def _bind_rollout_views(self) -> None:
        """Make the views act() writes and reads, once per buffer allocation.

        A step costs ~20 us of slicing and conversions otherwise, a fifth of a 10-client act()
        call.
        """
        buf = self.buffer
        self._obs_np = buf.obs.numpy()
        self._actions_np = buf.actions.numpy()
        self._obs_steps = [buf.obs[:, t:t + 1] for t in range(buf.capacity)]

    # ------------------------------------------------------------------ round control
    def start_round(self, round_index: int, global_params: np.ndarray, mu_global: float) -> None:
        """theta_j <- theta_global for every client (Algorithm 1, line 5); reset counters."""
        global_params = np.asarray(global_params, dtype=np.float32)
        if global_params.shape != (self.layout.total_size,):
            raise ValueError(f"global_params must have shape ({self.layout.total_size},), got "
                             f"{global_params.shape}")
        if not np.all(np.isfinite(global_params)):
            raise ValueError("global_params contain NaN or Inf")
        self.theta.copy_(torch.from_numpy(global_params).expand_as(self.theta))
        self.theta_global.copy_(self.theta)
        self.round_index = int(round_index)
        self.mu_global = float(mu_global)
        self.method.start_round(self.round_index, self.mu_global)
        self.iteration = 0
        self.sgd_steps = 0
        if self.ppo.optimizer == "adam":     # the moments start afresh with the global model
            self._adam_m.zero_()
            self._adam_v.zero_()
        self._samples[:] = 0
        self.buffer.clear()
        self._scaled_noise = self._scaled_noise[:, :0]

    # ------------------------------------------------------------------ rollout
    def _draw_noise(self) -> None:
        """Pre-draw action noise up to the buffer's capacity, each client from its own rng.

        theta is fixed during a rollout, so the noise is scaled by the std once here.
        """
        steps = self.buffer.capacity - self._scaled_noise.shape[1]
        block = np.stack([rng.standard_normal((steps, self.layout.action_dim), dtype=np.float32)
                          for rng in self.rngs])
        std = torch.exp(self.theta[:, self._log_std_slice]).unsqueeze(1)
        self._scaled_noise = torch.cat([self._scaled_noise, torch.from_numpy(block) * std], 1)
        self._noise_np = self._scaled_noise.numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Sample a ~ N(mu(obs), exp(log_std)^2) per client, obs (C, obs_dim) -> (C, 2).

        The returned action is clipped to [-1, 1] (what the world applies anyway); the
        unclipped sample is stored for the log-probabilities.

        The forward is BatchedModel.mlp with layer views and outputs prepared once (same
        kernels, same bits); the noise sum and the clip are float32 numpy operations on views
        of the same buffers, which round exactly as torch.add / torch.clamp do (IEEE-754).
        """
        if self.round_index < 0:
            raise RuntimeError("call start_round before act")
        buf = self.buffer
        if buf.pending:
            raise RuntimeError("act called twice without observe")
        t = buf.size
        if t >= buf.capacity:
            buf.grow()
            self._bind_rollout_views()
        if t >= self._scaled_noise.shape[1]:
            self._draw_noise()
        self._obs_np[:, t] = np.asarray(obs, dtype=np.float32).reshape(
            self.num_clients, self.layout.obs_dim)
        # theta does not require grad, so no autograd graph is recorded here
        if self._act_generic is None:
            x = self._obs_steps[t]
            for (bias, weight_t), out in zip(self._act_layers, self._act_out):
                x = torch.baddbmm(bias, x, weight_t, out=out)
                if out is not self._act_mean:
                    torch.tanh(x, out=x)
            mean = self._act_mean_np
        else:
            with torch.inference_mode():
                mean = self.model.mlp(self._obs_steps[t], self._act_generic)[:, 0].numpy()
        action = self._actions_np[:, t]
        np.add(mean, self._noise_np[:, t], out=action)
        buf.pending = True
        # np.clip's bits at a third of its cost (its Python wrapper is ~1.4 us of a step)
        clipped = np.maximum(action, _MINUS_ONE)
        clipped = np.minimum(clipped, _ONE, out=clipped)
        if self.adapter.identity:
            return clipped
        world_action = self.adapter(clipped, self._obs_np[:, t])
        if self.adapter.sticky:
            buf.decided[:, t] = self.adapter.decided
        return world_action

    def observe(self, reward: np.ndarray, done: bool) -> None:
        """Reward (C,) of the last action; ``done`` marks the last step of an episode."""
        if not self.buffer.pending:
            raise RuntimeError("observe called without act")
        t = self.buffer.size
        self.buffer.rewards[:, t] = np.asarray(reward, dtype=np.float32).reshape(self.num_clients)
        self.buffer.episode_end[t] = bool(done)
        self.buffer.size = t + 1
        self.buffer.pending = False

    # ------------------------------------------------------------------ local update
    def _policy_loss(self, mb: dict, mean, log_std, beta) -> torch.Tensor:
        logp = gaussian_log_prob(mean, log_std, mb["actions"])
        if self.method.policy_objective == "clip":
            return clip_policy_loss(logp, mb["old_logp"], mb["adv"], self.ppo.clip_ratio)
        kl_old = diag_gaussian_kl(mb["old_mean"], mb["old_log_std"], mean, log_std)
        return penalty_policy_loss(logp, mb["old_logp"], mb["adv"], kl_old, beta)

    def minibatch_gradient(self, mb: dict, beta: torch.Tensor) -> dict[str, torch.Tensor]:
        """Fill ``theta_grad`` with the gradient of every client's total loss on minibatch ``mb``.

        ``mb`` is a dict of (C, B, ...) tensors; returns the per-client loss parts (C,).
        """
        with warnings.catch_warnings():
            # (C, 1)-shaped leaves are strided views of theta; accumulation is still in place.
            warnings.filterwarnings("ignore", message="grad and param do not obey")
            parts = self._minibatch_gradient(mb, beta)
        return dict(zip(("policy_loss", "value_loss", "extra_loss"), parts))

    def _minibatch_gradient(self, mb: dict, beta: torch.Tensor, losses: bool = True
                            ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """Compute minibatch_gradient without the warnings filter (update() sets it once).

        ``losses=False`` may skip computing the loss values (None is returned for them).

        The MLPs run forward without autograd (keeping their activations) and their
        gradients are back-propagated by hand (BatchedModel.mlp_backward) straight into
        theta_grad. The loss head on top of them is differentiated by hand too
        (loss_head.head_gradients), or by autograd for a method with an extra loss.
        """
        with torch.no_grad():
            policy_acts = self.model.mlp_with_activations(mb["obs"], self._theta_policy)
            value_acts = self.model.mlp_with_activations(mb["obs"], self._theta_value)
            if self._hand_head:
                return self._hand_head_gradient(mb, beta, policy_acts, value_acts, losses)
        mean = policy_acts[-1].requires_grad_(True)
        value_out = value_acts[-1].requires_grad_(True)
        log_std = self.model.log_std(self.params)
        policy_loss = self._policy_loss(mb, mean, log_std, beta)
        values = value_out.squeeze(-1)
        v_loss = value_loss(values, mb["returns"], self.ppo.value_coef)
        ctx = self._context(mb, mean, log_std)
        extra = self.method.extra_loss(ctx)
        loss = policy_loss + v_loss if extra is None else policy_loss + v_loss + extra
        self._log_std_grad.zero_()   # the only leaf autograd accumulates into
        loss.sum().backward()   # clients' losses are independent: d(sum)/d(loss_j) = 1
        with torch.no_grad():
            self._mlp_gradients(mean.grad, value_out.grad, policy_acts, value_acts)
        if self.params[self.model.log_std_index].grad.data_ptr() != self._log_std_grad.data_ptr():
            raise RuntimeError("autograd did not accumulate into the flat gradient")
        with torch.no_grad():
            add_proximal_gradients(self.theta_grad, self.theta, self.method.proximal_anchors(ctx),
                                   self._scratch, self._row_blocks)
        return (policy_loss.detach(), v_loss.detach(),
                self._zeros if extra is None else extra.detach())

    def _context(self, mb: dict, mean: torch.Tensor, log_std: torch.Tensor) -> MinibatchContext:
        """Return what the method sees on this minibatch, pi_global's outputs if asked for."""
        ctx = MinibatchContext(self.theta, self.theta_old, self.theta_global, self.round_index,
                               mb["obs"], mean, log_std)
        if self.method.needs_global_policy:
            ctx.global_mean = mb["global_mean"]
            ctx.global_log_std = self.model.log_std(self._global_tensors)
        return ctx

    def _mlp_gradients(self, mean_grad: torch.Tensor, value_grad: torch.Tensor,
                       policy_acts: list, value_acts: list) -> None:
        """Back-propagate d loss / d (means, values) through both MLPs into theta_grad."""
        self.model.mlp_backward(mean_grad, policy_acts, self._theta_policy, self._grad_policy)
        self.model.mlp_backward(value_grad, value_acts, self._theta_value, self._grad_value)

    def _hand_head_gradient(self, mb: dict, beta: torch.Tensor, policy_acts: list,
                            value_acts: list, losses: bool):
        """_minibatch_gradient's rest with the loss head's gradient by hand (under no_grad)."""
        mean, log_std = policy_acts[-1], self._log_std_now
        head = head_gradients(self.method.policy_objective, mb, mean, log_std, value_acts[-1],
                              beta, self.ppo.clip_ratio, self.ppo.value_coef, losses)
        # autograd's AccumulateGrad adds into the zeroed log-std gradient (0 + g, not g:
        # the two differ on -0.0)
        self._log_std_grad.zero_()
        self._log_std_grad += head.log_std.squeeze(1)
        self._mlp_gradients(head.mean, head.value, policy_acts, value_acts)
        ctx = self._context(mb, mean, log_std)
        add_proximal_gradients(self.theta_grad, self.theta, self.method.proximal_anchors(ctx),
                               self._scratch, self._row_blocks)
        return head.policy_loss, head.value_loss, self._zeros

    def _sgd_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Take one SGD or Adam step on the clipped gradient.

        theta -= lr * lambda^k * clip(grad) (SGD), or Adam's step on clip(grad) with the
        same lr * lambda^k; returns the pre-clip policy/value gradient norms.
        """
        ppo, split = self.ppo, self.layout.policy_size
        policy_coef, value_coef, policy_norm, value_norm = clip_coefficients(
            self.theta_grad, split, ppo.max_grad_norm, ppo.grad_clip_mode)
        if self.round_index < ppo.value_warmup_rounds:
            policy_coef = torch.zeros_like(policy_coef)     # the critic learns, the policy waits
        scale = self.method.step_scale(self.sgd_steps)
        step = -ppo.learning_rate * scale
        if ppo.optimizer == "adam":
            self._adam_step(policy_coef, value_coef, step)
        else:
            self.theta[:, :split].addcmul_(self.theta_grad[:, :split],
                                           policy_coef.unsqueeze(1), value=step)
            self.theta[:, split:].addcmul_(self.theta_grad[:, split:],
                                           value_coef.unsqueeze(1), value=step)
        if ppo.log_std_max < math.inf:
            self.theta[:, self._log_std_slice].clamp_(max=ppo.log_std_max)
        self.last_step_scales.append(scale)
        self.sgd_steps += 1
        return policy_norm, value_norm

    def _adam_step(self, policy_coef, value_coef, step: float) -> None:
        """Adam (Kingma & Ba) on the clipped gradient, batched over clients."""
        ppo, split, g = self.ppo, self.layout.policy_size, self._adam_g
        torch.mul(self.theta_grad[:, :split], policy_coef.unsqueeze(1), out=g[:, :split])
        torch.mul(self.theta_grad[:, split:], value_coef.unsqueeze(1), out=g[:, split:])
        b1, b2, t = ppo.adam_beta1, ppo.adam_beta2, self.sgd_steps + 1
        self._adam_m.mul_(b1).add_(g, alpha=1.0 - b1)
        self._adam_v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        denominator = torch.sqrt(self._adam_v, out=self._adam_d)
        denominator.div_(math.sqrt(1.0 - b2 ** t)).add_(ppo.adam_eps)
        self.theta.addcdiv_(self._adam_m, denominator, value=step / (1.0 - b1 ** t))

    def update(self, diagnostics: bool = False) -> dict[str, np.ndarray]:
        """One PPO update on the stored rollout (GAE, epochs x minibatches); per-client stats.

        Always: kl, beta, entropy, episode_return, num_samples and the method's own stats.
        ``diagnostics=True`` adds the mean policy / value / extra loss and pre-clip gradient
        norms over the SGD steps and the proximal loss; they cost ~1 ms per update in (C, P)
        passes that training itself does not need, and they never change the parameters.
        """
        buf, ppo, c = self.buffer, self.ppo, self.num_clients
        n = buf.size
        if n == 0 or buf.pending:
            raise RuntimeError("update needs a complete rollout (act/observe pairs)")
        ends = buf.episode_end[:n].copy()
        ends[-1] = True       # a rollout cut mid-episode is treated as ending there
        obs = buf.obs[:, :n].contiguous()
        current = self.model.split(self.theta)

        with torch.no_grad():
            self.theta_old.copy_(self.theta)
            data = {"obs": obs, "actions": buf.actions[:, :n].contiguous(),
                    "old_mean": self.model.policy_mean(current, obs)}
            old_log_std = self.model.log_std(current).clone()
            data["old_logp"] = gaussian_log_prob(data["old_mean"], old_log_std, data["actions"])
            values = self.model.value(current, obs)
            if self.method.needs_global_policy:
                data["global_mean"] = self.model.policy_mean(self._global_tensors, obs)
        advantages, returns = compute_gae(buf.rewards[:, :n] * ppo.reward_scale, values.numpy(),
                                          ends, ppo.gamma, ppo.gae_lambda)
        data["returns"] = torch.from_numpy(returns)
        data["adv"] = torch.from_numpy(advantages)
        if ppo.normalize_advantages:
            data["adv"] = normalize_per_client(data["adv"])
        if self.adapter.sticky:       # an output that chose nothing earns no credit
            data["adv"] = data["adv"] * torch.from_numpy(buf.decided[:, :n])

        beta = torch.as_tensor(self.beta, dtype=torch.float32)
        flat_offset = (np.arange(c, dtype=np.int64) * n)[:, None]
        # Each epoch gathers every data tensor once, in minibatch-major order (minibatch k's
        # rows of client 0, then client 1, ...), so minibatch k is one contiguous (C, B, ...)
        # block: the same values, layout and alignment as a per-minibatch gather, at a
        # fraction of the indexing calls.
        flat = {k: v.reshape(c * n, -1) if v.dim() == 3 else v.reshape(c * n) for k, v in
                data.items()}
        gathered = {k: torch.empty_like(v) for k, v in flat.items()}
        starts = list(range(0, n, ppo.batch_size))   # the last, partial minibatch is kept
        bounds = [(s, min(s + ppo.batch_size, n)) for s in starts]
        rows = np.empty(c * n, dtype=np.int64)
        rows_t = torch.from_numpy(rows)
        totals = torch.zeros(5, c)
        steps = 0
        self.last_step_scales = []
        with warnings.catch_warnings():
            # (C, 1)-shaped leaves are strided views of theta; accumulation is still in place.
            warnings.filterwarnings("ignore", message="grad and param do not obey")
            for _ in range(ppo.epochs):
                order = np.stack([rng.permutation(n) for rng in self.rngs])
                for s, e in bounds:
                    rows[c * s:c * e] = (order[:, s:e] + flat_offset).reshape(-1)
                for k, v in flat.items():
                    torch.index_select(v, 0, rows_t, out=gathered[k])
                for s, e in bounds:
                    b = e - s
                    mb = {k: v[c * s:c * e].view(c, b, -1) if v.dim() == 2
                          else v[c * s:c * e].view(c, b) for k, v in gathered.items()}
                    mb["old_log_std"] = old_log_std
                    parts = self._minibatch_gradient(mb, beta, losses=diagnostics)
                    with torch.no_grad():
                        policy_norm, value_norm = self._sgd_step()
                        if diagnostics:
                            totals += torch.stack(parts + (policy_norm, value_norm))
                    steps += 1

        with torch.no_grad():
            new_mean = self.model.policy_mean(current, obs)
            new_log_std = self.model.log_std(current)
            kl = diag_gaussian_kl(data["old_mean"], old_log_std, new_mean, new_log_std)
            measures = {"kl": kl.mean(1).numpy()}
            if self.method.needs_global_policy:
                kl_global = diag_gaussian_kl(data["global_mean"],
                                             self.model.log_std(self._global_tensors),
                                             new_mean, new_log_std)
                measures["global_kl_norm"] = torch.sqrt(kl_global.clamp(min=0.0)).mean(1).numpy()
            if diagnostics:
                ctx = MinibatchContext(self.theta, self.theta_old, self.theta_global,
                                       self.round_index, obs, new_mean, new_log_std)
                proximal = sum((proximal_term(self.theta, ref, mu)
                                for mu, ref in self.method.proximal_anchors(ctx)),
                               torch.zeros(c))
            entropy = gaussian_entropy(new_log_std).numpy()
        if self.method.policy_objective == "penalty":
            self.beta = adapt_beta(self.beta, measures["kl"], ppo)
        method_stats = self.method.after_iteration(measures)

        episodes = max(int(ends.sum()), 1)
        stats = {}
        if diagnostics:
            names = ("policy_loss", "value_loss", "extra_loss", "grad_norm_policy",
                     "grad_norm_value")
            stats = {k: (v / steps).numpy().astype(np.float64) for k, v in zip(names, totals)}
            stats["proximal_loss"] = proximal.numpy().astype(np.float64)
        stats.update({k: np.asarray(v, dtype=np.float64) for k, v in measures.items()})
        stats.update(method_stats)
        stats.update({
            "beta": self.beta.copy(),
            "entropy": entropy.astype(np.float64),
            "episode_return": buf.rewards[:, :n].sum(1).astype(np.float64) / episodes,
            "num_samples": np.full(c, n, dtype=np.int64),
        })
        self._samples += n
        self.iteration += 1
        buf.clear()
        self._scaled_noise = self._scaled_noise[:, :0]   # the next rollout draws fresh noise
        return stats

    # ------------------------------------------------------------------ results
    def local_params(self) -> np.ndarray:
        return self.theta.numpy().copy()

    def num_samples(self) -> np.ndarray:
        return self._samples.copy()

    def collect_and_update(self, world, episode_seeds: Sequence[int],
                           diagnostics: bool = False) -> dict[str, np.ndarray]:
        """Run one local iteration against a FleetWorld-like ``world``.

        For each seed (one per episode, ``ppo.episodes_per_iteration`` of them) reset the world
        with it and run the episode to its end, then ``update()``. Client j drives the row of UAV
        client_ids[j]; rows not held by this trainer are inactive (they hover).
        """
        if len(episode_seeds) != self.ppo.episodes_per_iteration:
            raise ValueError(f"need {self.ppo.episodes_per_iteration} episode seeds, got "
                             f"{len(episode_seeds)}")
        rows = self._world_rows(world)
        own_all = world.num_uavs == self.num_clients and np.array_equal(rows, np.arange(len(rows)))
        active = None
        actions = np.zeros((world.num_uavs, 2), dtype=np.float32)
        if not own_all:
            active = np.zeros(world.num_uavs, dtype=bool)
            active[rows] = True
        for seed in episode_seeds:
            obs = world.reset(int(seed))
            done = False
            while not done:
                if own_all:
                    actions = self.act(obs)
                else:
                    actions[rows] = self.act(obs[rows])
                result = world.step(actions, active)
                done = bool(result.done)
                self.observe(result.reward if own_all else result.reward[rows], done)
                obs = result.obs
        return self.update(diagnostics)

    def _world_rows(self, world) -> np.ndarray:
        """Return the world row of each client.

        Client ids are 0-based UAV indices; a FleetWorld names its rows by 1-based ``uav_ids``
        (UAV j+1 of eqs 1-3), other worlds by row number.
        """
        ids = getattr(world, "uav_ids", None)
        if ids is None:
            row_of = {j: j for j in range(world.num_uavs)}
        else:
            row_of = {int(uav_id) - 1: row for row, uav_id in enumerate(ids)}
        missing = [j for j in self.client_ids if j not in row_of]
        if missing:
            raise ValueError(f"the world holds no UAV for client ids {missing}")
        return np.asarray([row_of[j] for j in self.client_ids])

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Return the state kept across rounds (beta, sigma, rng streams) as plain values."""
        return {
            "client_ids": list(self.client_ids),
            "seed": self.seed,
            "beta": self.beta.tolist(),
            "method_name": self.method.name,
            "method": self.method.state_dict(),
            "rng_states": [rng.bit_generator.state for rng in self.rngs],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if list(state["client_ids"]) != list(self.client_ids):
            raise ValueError(f"state is for clients {state['client_ids']}, this trainer holds "
                             f"{list(self.client_ids)}")
        if state["method_name"] != self.method.name:
            raise ValueError(f"state is for method {state['method_name']!r}, this trainer runs "
                             f"{self.method.name!r}")
        beta = np.asarray(state["beta"], dtype=np.float64)
        if beta.shape != (self.num_clients,):
            raise ValueError(f"beta has shape {beta.shape}, expected ({self.num_clients},)")
        self.beta = beta
        self.method.load_state_dict(state["method"])
        for rng, rng_state in zip(self.rngs, state["rng_states"]):
            rng.bit_generator.state = rng_state
        self._scaled_noise = self._scaled_noise[:, :0]   # noise from the old stream is dropped


def episode_seeds_for(cfg: ExperimentConfig, round_index: int, iteration: int) -> list[int]:
    """Return the world seeds of a local iteration.

    Episode e = (round * I + iteration) * E + k, with
    ``feddpr_sim.world.episode_seed(fl.seed, e)`` (E = episodes_per_iteration; E = 1 gives the
    architecture's e = round * I + iteration).
    """
    from feddpr_sim.world import episode_seed
    per_iter = cfg.ppo.episodes_per_iteration
    first = (round_index * cfg.fl.local_iterations + iteration) * per_iter
    return [int(episode_seed(cfg.fl.seed, first + k)) for k in range(per_iter)]
