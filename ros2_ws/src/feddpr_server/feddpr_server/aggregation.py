"""Server-side aggregation: sample-weighted FedAvg, eq. (11) of the paper, and robust rules.

    theta_global^(r+1) = sum_j  n_j / sum_k n_k  * theta_j^(r)

This is the whole server strategy of every method in the paper (FedDPR, FedProx, FedKL and
FMARL differ only in their local objective). ``fl.aggregation`` (ours) picks it or a rule
that a few poisoned uploads cannot steer (``AGGREGATION_RULES``):

- ``fedavg``: eq. (11), the paper's (default).
- ``norm_bound``: each client's update theta_j - theta_global is shrunk to at most
  ``fl.norm_bound_factor`` times the median update norm of the round, then eq. (11).
- ``median``: the coordinate-wise median of the uploads.
- ``trimmed_mean``: per coordinate, the largest and smallest ``fl.trim_fraction`` of the
  uploads are dropped and the rest averaged.
- ``krum`` / ``multi_krum`` (Blanchard et al. 2017): score each upload by the summed squared
  distance to its C - f - 2 nearest others (f = ``fl.byzantine_clients``); Krum takes the
  best-scored upload, multi-Krum averages the C - f best.

The robust rules ignore ``num_samples`` (an attacker chooses its own), except norm_bound,
which weights as eq. (11) does; ``RoundState`` refuses a count above what a client can have
collected. Every rule is a pure function of its inputs, deterministic in client order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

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


@dataclass(frozen=True)
class AggregationOptions:
    """The robust rules' coefficients (fl.trim_fraction, fl.byzantine_clients, ...)."""

    trim_fraction: float = 0.2
    byzantine_clients: int = 1
    norm_bound_factor: float = 2.0


def _checked(params, num_samples) -> tuple[np.ndarray, np.ndarray]:
    stacked = np.asarray(params, dtype=np.float64)
    if stacked.ndim != 2 or stacked.shape[1] == 0:
        raise AggregationError(f"params must be a (C, P) array with P > 0, got shape "
                               f"{stacked.shape}")
    weights = fedavg_weights(num_samples)
    if weights.shape[0] != stacked.shape[0]:
        raise AggregationError(f"params has {stacked.shape[0]} clients but num_samples has "
                               f"{weights.shape[0]}")
    if not np.all(np.isfinite(stacked)):
        raise AggregationError("an upload is not finite (NaN/Inf)")
    return stacked, weights


def _finite32(total: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(total)):
        raise AggregationError("the aggregate is not finite")
    return total.astype(np.float32)


def norm_bounded_fedavg(params, num_samples, reference, options: AggregationOptions):
    """Eq. (11) over updates shrunk to at most factor x the round's median update norm."""
    stacked, weights = _checked(params, num_samples)
    reference = np.asarray(reference, dtype=np.float64)
    updates = stacked - reference
    norms = np.sqrt(np.einsum("cp,cp->c", updates, updates))
    bound = options.norm_bound_factor * float(np.median(norms))
    scale = np.minimum(1.0, bound / np.maximum(norms, 1e-300))
    total = reference.copy()
    for weight, factor, update in zip(weights, scale, updates):
        total += (weight * factor) * update
    return _finite32(total)


def coordinate_median(params, num_samples, reference, options: AggregationOptions):
    """Return the coordinate-wise median of the uploads (mean of the middle two for even C)."""
    stacked, _ = _checked(params, num_samples)
    return _finite32(np.median(stacked, axis=0))


def trimmed_mean(params, num_samples, reference, options: AggregationOptions):
    """Per coordinate, the mean after dropping the floor(trim_fraction C) largest and smallest."""
    stacked, _ = _checked(params, num_samples)
    clients = stacked.shape[0]
    cut = int(np.floor(options.trim_fraction * clients))   # < C / 2: fl.trim_fraction < 0.5
    ordered = np.sort(stacked, axis=0)
    return _finite32(ordered[cut:clients - cut].mean(axis=0))


def krum_scores(stacked: np.ndarray, byzantine: int) -> np.ndarray:
    """(C,) Krum scores: each upload's summed squared distance to its C - f - 2 nearest."""
    clients = stacked.shape[0]
    neighbours = clients - byzantine - 2
    if neighbours < 1:
        raise AggregationError(f"Krum needs more than 2f + 2 = {2 * byzantine + 2} uploads, "
                               f"got {clients}")
    squared = (stacked * stacked).sum(axis=1)
    distances = squared[:, None] + squared[None, :] - 2.0 * (stacked @ stacked.T)
    np.maximum(distances, 0.0, out=distances)
    np.fill_diagonal(distances, np.inf)
    return np.sort(distances, axis=1)[:, :neighbours].sum(axis=1)


def krum(params, num_samples, reference, options: AggregationOptions):
    """Return the upload with the lowest Krum score (ties: the lower client index)."""
    stacked, _ = _checked(params, num_samples)
    return _finite32(stacked[int(np.argmin(krum_scores(stacked, options.byzantine_clients)))])


def multi_krum(params, num_samples, reference, options: AggregationOptions):
    """Return the mean of the C - f uploads with the lowest Krum scores."""
    stacked, _ = _checked(params, num_samples)
    scores = krum_scores(stacked, options.byzantine_clients)
    kept = stacked.shape[0] - options.byzantine_clients
    keep = np.sort(np.argsort(scores, kind="stable")[:kept])
    return _finite32(stacked[keep].mean(axis=0))


def _fedavg(params, num_samples, reference, options: AggregationOptions):
    return weighted_fedavg(params, num_samples)


AggregationRule = Callable[..., np.ndarray]
# fl.aggregation -> rule(params (C, P), num_samples (C,), theta_global (P,), options)
AGGREGATION_RULES: dict[str, AggregationRule] = {
    "fedavg": _fedavg, "norm_bound": norm_bounded_fedavg, "median": coordinate_median,
    "trimmed_mean": trimmed_mean, "krum": krum, "multi_krum": multi_krum}


def aggregation_rule(name: str) -> AggregationRule:
    if name not in AGGREGATION_RULES:
        raise ValueError(f"fl.aggregation: unknown rule {name!r}; known: "
                         f"{', '.join(AGGREGATION_RULES)}")
    return AGGREGATION_RULES[name]
