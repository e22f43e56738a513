"""What an agent will not train from: a global model that is not finite, or that exploded.

A server fed a poisoned upload (one UAV's update x1000 under weighted FedAvg) sends a model
that jumped by orders of magnitude or holds NaN; trained from, it gives NaN actions and a run
that stalls (issue 21's probe). An agent checks every global model against the last one it
trained from:

    change = ||theta_new - theta_last|| / max(||theta_last||, 1)

and refuses the model when it is not finite or ``change > max_change``. Measured with 3 UAVs
over 15 rounds, the largest clean change per round is 0.019 at the paper preset and 0.091 at
the learner preset (learning rate 3e-4 with Adam); the default limit of 1.0 (a model may not
move by its own norm in one round) is 11x the latter, and a x1000 update of one UAV in ten
moves it by ~100x a clean step. The first model an agent sees has no reference: it is
checked for finiteness only, and so is the first after an all-zero one (the target critic's
theta^(0), no fit yet: feddpr_agents.critic_learner).
"""

from __future__ import annotations

import numpy as np

DEFAULT_MAX_CHANGE = 1.0
# The target critic (fl.learner: target_critic) refits from one more episode a round, so its
# early global models move more: up to 1.3 x their norm in a clean 3-UAV run (round 2 to 3)
# and 0.72 with 10 UAVs. A limit of 10 still refuses a x1000 update of one UAV in ten.
CRITIC_MAX_CHANGE = 10.0


def default_max_change(learner: str) -> float:
    """Return the limit an agent applies unless told otherwise, for ``fl.learner``."""
    return CRITIC_MAX_CHANGE if learner == "target_critic" else DEFAULT_MAX_CHANGE


def relative_change(candidate: np.ndarray, reference: np.ndarray) -> float:
    """Return ||candidate - reference|| / max(||reference||, 1), in float64."""
    candidate = np.asarray(candidate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    return float(np.linalg.norm(candidate - reference) / max(np.linalg.norm(reference), 1.0))


def global_model_fault(candidate: np.ndarray, reference: np.ndarray | None,
                       max_change: float = DEFAULT_MAX_CHANGE) -> str:
    """Return why ``candidate`` must not be trained from ('' when it may)."""
    bad = np.count_nonzero(~np.isfinite(candidate))
    if bad:
        return f"non_finite: {bad} of {np.size(candidate)} parameters are NaN or infinite"
    if reference is None or not np.any(reference):
        return ""     # no reference: the first model, or the target critic's theta^(0) of zeros
    change = relative_change(candidate, reference)
    if change > max_change:
        return (f"exploding: it moved {change:.3g} x the norm of the last model trained from "
                f"(limit {max_change:g})")
    return ""
