import numpy as np
import pytest
import torch

from feddpr_core.config import load_config
from feddpr_agents.networks import (BatchedModel, batched_linear, build_layout, init_parameters,
                                    parameter_count)


def test_parameter_count_formula_and_layout():
    ppo = load_config().ppo
    for obs_dim in (6, 223):
        layout = build_layout(obs_dim, ppo)
        # policy (d+1)100 + 101*50 + 51*25 + 26*2 + 2 log-stds; value (d+1)64 + 65*64 + 65
        assert parameter_count(obs_dim, ppo) == 164 * obs_dim + 10768 == layout.total_size
        assert layout.names[0] == "policy.0.weight" and layout.shapes[0] == (100, obs_dim)
        assert layout.names[layout.names.index("policy.log_std") + 1] == "value.0.weight"
        assert layout.policy_size == layout.offsets[layout.names.index("value.0.weight")]
        assert layout.offsets[-1] + 1 == layout.total_size   # value.2.bias has one entry


def test_flat_round_trip_and_shapes():
    layout = build_layout(5, load_config().ppo)
    flat = np.arange(layout.total_size, dtype=np.float32)
    tensors = layout.from_flat(flat)
    assert tensors["policy.1.weight"].shape == (50, 100)
    np.testing.assert_array_equal(layout.to_flat(tensors), flat)
    stacked = layout.from_flat(np.stack([flat, flat + 1]))
    assert stacked["value.0.weight"].shape == (2, 64, 5)
    with pytest.raises(ValueError):
        layout.to_flat({k: v for k, v in tensors.items() if k != "policy.log_std"})


def test_init_is_deterministic_and_seeded():
    layout = build_layout(7, load_config().ppo)
    a, b, c = (init_parameters(layout, s) for s in (3, 3, 4))
    assert a.dtype == np.float32 and a.shape == (layout.total_size,)
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()
    t = layout.from_flat(a)
    assert np.all(t["policy.0.bias"] == 0) and np.all(t["policy.log_std"] == 0)
    assert np.abs(t["policy.0.weight"]).max() <= 1 / np.sqrt(7)
    assert np.abs(t["policy.3.weight"]).max() <= 0.01 / np.sqrt(25)   # small output head


def test_batched_forward_matches_per_client_reference():
    ppo = load_config().ppo
    layout = build_layout(4, ppo)
    model = BatchedModel(layout)
    flat = np.stack([init_parameters(layout, s) for s in range(3)])
    obs = torch.randn(3, 5, 4, generator=torch.Generator().manual_seed(0))
    mean = model.policy_mean(model.split(torch.from_numpy(flat)), obs)
    value = model.value(model.split(torch.from_numpy(flat)), obs)
    for c in range(3):
        t = {k: torch.from_numpy(np.ascontiguousarray(v))
             for k, v in layout.from_flat(flat[c]).items()}
        x = obs[c]
        for i in range(3):
            x = torch.tanh(x @ t[f"policy.{i}.weight"].T + t[f"policy.{i}.bias"])
        torch.testing.assert_close(mean[c], x @ t["policy.3.weight"].T + t["policy.3.bias"])
        y = obs[c]
        for i in range(2):
            y = torch.tanh(y @ t[f"value.{i}.weight"].T + t[f"value.{i}.bias"])
        torch.testing.assert_close(value[c], (y @ t["value.2.weight"].T + t["value.2.bias"])[:, 0])


@pytest.mark.parametrize("out_features", [1, 2, 64])
def test_batched_linear_is_bitwise_independent_of_batch(out_features):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(6, 40, 30, generator=g)
    w = torch.randn(6, out_features, 30, generator=g)
    b = torch.randn(6, out_features, generator=g)
    full = batched_linear(x, w, b)
    for c in range(6):
        assert torch.equal(batched_linear(x[c:c + 1], w[c:c + 1], b[c:c + 1]), full[c:c + 1])


@pytest.mark.parametrize("net, clients, batch", [("policy", 3, 64), ("value", 3, 64),
                                                 ("policy", 1, 22), ("value", 10, 22)])
def test_hand_written_backward_gives_autograds_bits(net, clients, batch):
    # the trainer back-propagates through the MLPs by hand; a user would notice any change
    # as runs that no longer reproduce earlier results, so the bits must be autograd's
    layout = build_layout(223, load_config().ppo)
    model = BatchedModel(layout)
    g = torch.Generator().manual_seed(3)
    theta = torch.from_numpy(np.stack([init_parameters(layout, s) for s in range(clients)]))
    theta += 0.05 * torch.randn(theta.shape, generator=g)
    obs = torch.randn(clients, batch, 223, generator=g)
    out_dim = 2 if net == "policy" else 1
    upstream = torch.randn(clients, batch, out_dim, generator=g)

    leaves = [v.detach().requires_grad_(True) for v in model.split(theta.clone())]
    out = model.mlp(obs, model.layers(leaves, net))
    out.backward(upstream)
    expected = model.layers([leaf.grad if leaf.grad is not None else torch.zeros_like(leaf)
                             for leaf in leaves], net)

    grad_flat = torch.full_like(theta, float("nan"))
    layers = model.layers(model.split(theta), net)
    with torch.no_grad():
        acts = model.mlp_with_activations(obs, layers)
        assert torch.equal(acts[-1], out.detach())
        model.mlp_backward(upstream, acts, layers, model.layers(model.split(grad_flat), net))
    for (gw, gb), (ew, eb) in zip(model.layers(model.split(grad_flat), net), expected):
        assert torch.equal(gw, ew) and torch.equal(gb, eb)
