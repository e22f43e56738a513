"""Server-side aggregation: sample-weighted FedAvg, eq. (11) of the paper.

    theta_global^(r+1) = sum_j  n_j / sum_k n_k  * theta_j^(r)

This is the whole server strategy of every method in the paper (FedDPR, FedProx, FedKL and
FMARL differ only in their local objective), so it is one pure function.
"""

from __future__ import annotations

import numpy as np


class AggregationError(ValueError):
    """The uploads cannot be aggregated (shape mismatch, no samples, non-finite values)."""


def fedavg_weights(num_samples) -> np.ndarray:
    """Return the normalized weights n_j / sum_k n_k (float64, shape (C,))."""
    counts = np.asarray(num_samples, dtype=np.float64)
    if counts.ndim != 1 or counts.size == 0:
        raise AggregationError(f"num_samples must be a non-empty 1-D array, got shape "
                               f"{counts.shape}")
    if not np.all(np.isfinite(counts)) or np.any(counts < 0):
        raise AggregationError(f"num_samples must be finite and >= 0, got {counts.tolist()}")
    total = counts.sum()
    if total <= 0:
        raise AggregationError("num_samples sum to zero: no client collected any sample, "
                               "so there is nothing to weight the average by")
    return counts / total


def weighted_fedavg(params, num_samples) -> np.ndarray:
    """Sample-weighted average of client parameter vectors.

    params: (C, P) client parameters (any float dtype); num_samples: (C,) sample counts.
    Returns the (P,) float32 global parameters. The sum is accumulated in float64 client by
    client in row order, so the result is bit-identical for identical inputs and does not
    depend on BLAS threading.
    """
    stacked = np.asarray(params)
    if stacked.ndim != 2:
        raise AggregationError(f"params must be a (C, P) array, got shape {stacked.shape}")
    weights = fedavg_weights(num_samples)
    if weights.shape[0] != stacked.shape[0]:
        raise AggregationError(f"params has {stacked.shape[0]} clients but num_samples has "
                               f"{weights.shape[0]}")
    if stacked.shape[1] == 0:
        raise AggregationError("params has zero parameters per client")
    total = np.zeros(stacked.shape[1], dtype=np.float64)
    for weight, client in zip(weights, stacked):
        total += weight * client.astype(np.float64)
    if not np.all(np.isfinite(total)):
        raise AggregationError("the weighted average is not finite (NaN/Inf in an upload)")
    return total.astype(np.float32)


def weighted_spread(params, num_samples) -> float:
    """Weighted mean squared distance of client parameters to their weighted mean, per parameter.

    s = sum_j w_j ||theta_j - theta_bar||^2 / P with w_j = n_j / sum_k n_k. Since every client
    started the round from the same theta_global, this equals the weighted variance of the
    local *updates* (theta_j - theta_global): translation does not change it.
    """
    stacked = np.asarray(params, dtype=np.float64)
    weights = fedavg_weights(num_samples)
    if stacked.ndim != 2 or weights.shape[0] != stacked.shape[0]:
        raise AggregationError(f"params {stacked.shape} and num_samples {weights.shape} "
                               "do not match")
    # Explicit client-order loops (not BLAS) so the value, and hence mu_global, is
    # bit-reproducible: a resumed run must replay the same schedule.
    mean = np.zeros(stacked.shape[1], dtype=np.float64)
    for weight, client in zip(weights, stacked):
        mean += weight * client
    spread = 0.0
    for weight, client in zip(weights, stacked):
        spread += float(weight) * float(np.sum((client - mean) ** 2))
    return spread / stacked.shape[1]
