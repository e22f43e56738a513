"""An agent refuses a global model that is not finite or that exploded (issue 21, point 3)."""
import numpy as np
import pytest

from feddpr_agents.model_guard import DEFAULT_MAX_CHANGE, global_model_fault, relative_change


def test_relative_change_is_the_step_norm_over_the_reference_norm_floored_at_one():
    reference = np.array([3.0, 4.0], np.float32)            # norm 5
    assert relative_change(reference + [0.0, 1.0], reference) == pytest.approx(0.2)
    small = np.array([0.1, 0.0], np.float32)                # norm 0.1: the floor of 1 applies
    assert relative_change(small + [0.0, 0.5], small) == pytest.approx(0.5)


def test_non_finite_models_are_refused_even_without_a_reference():
    model = np.zeros(10, np.float32)
    assert global_model_fault(model, None) == ""
    model[[2, 7]] = [np.nan, np.inf]
    fault = global_model_fault(model, None)
    assert fault.startswith("non_finite") and "2 of 10" in fault


def test_one_poisoned_update_of_ten_under_fedavg_is_refused_and_a_clean_round_is_not():
    rng = np.random.default_rng(0)
    last = rng.normal(0.0, 0.1, 5000).astype(np.float32)
    # ten clients, each a clean step of ~2 % of the model's norm (the paper preset's size)
    steps = rng.normal(0.0, 0.1 * 0.02, (10, 5000)).astype(np.float32)
    clean = last + steps.mean(axis=0)
    assert global_model_fault(clean, last) == ""
    poisoned_steps = steps.copy()
    poisoned_steps[3] *= 1000.0                              # issue 21's "x1000" upload
    poisoned = last + poisoned_steps.mean(axis=0)
    fault = global_model_fault(poisoned, last)
    assert fault.startswith("exploding")
    assert relative_change(poisoned, last) > DEFAULT_MAX_CHANGE
    assert DEFAULT_MAX_CHANGE > 100 * relative_change(clean, last)
    # a tighter limit is the agent's to choose
    assert global_model_fault(clean, last, max_change=1e-6).startswith("exploding")
