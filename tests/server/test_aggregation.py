"""weighted_fedavg (eq. 11) and the client-update spread."""
import numpy as np
import pytest

from feddpr_server.aggregation import AggregationError, weighted_fedavg, weighted_spread


def test_weighted_average_matches_eq_11():
    params = np.array([[1.0, 2.0, 3.0], [3.0, 6.0, -1.0]], dtype=np.float32)
    out = weighted_fedavg(params, [1, 3])
    assert out.dtype == np.float32 and out.shape == (3,)
    np.testing.assert_allclose(out, [2.5, 5.0, 0.0], atol=1e-7)


def test_equal_counts_is_plain_mean_and_deterministic():
    rng = np.random.default_rng(0)
    params = rng.normal(size=(5, 1000)).astype(np.float32)
    a = weighted_fedavg(params, [7] * 5)
    b = weighted_fedavg(params.copy(), np.full(5, 7))
    np.testing.assert_allclose(a, params.astype(np.float64).mean(0), atol=1e-6)
    assert a.tobytes() == b.tobytes()


def test_accumulates_in_float64():
    # 1e8 + 1 - 1e8 loses the 1 in float32 arithmetic but not in float64.
    params = np.array([[1e8], [1.0], [-1e8]], dtype=np.float32)
    assert weighted_fedavg(params, [1, 1, 1])[0] == np.float32(1.0 / 3.0)


def test_zero_weight_client_is_ignored():
    params = np.array([[1.0], [100.0]], dtype=np.float32)
    assert weighted_fedavg(params, [2, 0])[0] == 1.0


@pytest.mark.parametrize("params, counts, match", [
    (np.ones((2, 3)), [0, 0], "sum to zero"),
    (np.ones((2, 3)), [1, 1, 1], "2 clients but num_samples has 3"),
    (np.ones(3), [1], r"\(C, P\)"),
    (np.ones((2, 3)), [1, -1], ">= 0"),
    (np.ones((2, 3)), [], "non-empty"),
    (np.array([[np.nan, 1.0], [1.0, 1.0]]), [1, 1], "not finite"),
])
def test_rejects_bad_inputs(params, counts, match):
    with pytest.raises(AggregationError, match=match):
        weighted_fedavg(params, counts)


def test_spread_is_weighted_update_variance_and_translation_invariant():
    params = np.array([[0.0, 0.0], [2.0, 4.0]])
    # weights 1/2, 1/2: mean (1, 2); each is at squared distance 5; per parameter 2.5
    assert weighted_spread(params, [1, 1]) == pytest.approx(2.5)
    assert weighted_spread(params + 17.0, [1, 1]) == pytest.approx(2.5)
    assert weighted_spread(params, [1, 0]) == 0.0
    assert weighted_spread(np.ones((3, 4)), [1, 2, 3]) == 0.0
