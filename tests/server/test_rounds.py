"""RoundState: upload validation, closing rules, accounting, schedule feeding."""
import numpy as np
import pytest

from feddpr_server.aggregation import weighted_fedavg
from feddpr_server.rounds import (ACCEPTED, Refusal, RoundError, RoundState,
                                  model_copy_bytes)
from feddpr_server.schedules import LinearSchedule, VarianceAdaptiveSchedule
from feddpr_core.config import load_config
from feddpr_core.hashing import model_hash, param_checksum

P = 16


def _state(num_clients=3, **kw):
    theta = np.linspace(-1, 1, P, dtype=np.float32)
    return RoundState(theta, range(num_clients), LinearSchedule(5e-3, 1e-4, 150), **kw)


def _upload(seed):
    params = np.random.default_rng(seed).normal(size=P).astype(np.float32)
    return params, param_checksum(params)


def _snapshot(rs):
    return (rs.round_index, rs.uploaded_clients, rs.bytes_up, rs.global_params.tobytes())


def test_full_round_aggregates_in_id_order_and_counts_bytes():
    rs = _state()
    for uav in range(3):
        offer = rs.offer_global(uav)
        assert offer.round_index == 0 and offer.checksum == param_checksum(offer.params)
        assert offer.mu_global == pytest.approx(5e-3)
    uploads = {uav: _upload(uav) for uav in range(3)}
    for uav in (2, 0, 1):  # arrival order must not matter
        params, checksum = uploads[uav]
        assert rs.submit(uav, 0, 10 * (uav + 1), params, checksum) == (True, ACCEPTED)
    assert rs.ready_to_close(now_s=0.0)
    result = rs.close_round()
    expected = weighted_fedavg(np.stack([uploads[u][0] for u in range(3)]), [10, 20, 30])
    assert result.global_params.tobytes() == expected.tobytes()
    assert result.checksum == model_hash(expected)
    assert result.participants == (0, 1, 2) and result.missing == () and not result.partial
    assert result.num_samples == (10, 20, 30)
    assert result.bytes_down == result.bytes_up == 3 * 4 * P == 3 * model_copy_bytes(P)
    assert result.mu_global == pytest.approx(5e-3)
    assert result.next_mu_global == pytest.approx(5e-3 + (1e-4 - 5e-3) / 150)
    assert rs.round_index == 1 and rs.uploaded_clients == ()
    assert rs.global_params.tobytes() == expected.tobytes()
    assert rs.bytes_down == rs.bytes_up == 0
    assert rs.total_bytes_down == rs.total_bytes_up == 3 * 4 * P


def test_bytes_down_count_each_participant_once_even_after_a_server_restart():
    # A restarted server restores the last closed round and never served the round in
    # flight to the clients that already hold it; their uploads show they were sent a copy.
    rs = _state()
    rs.offer_global(0)
    rs.offer_global(0)                 # a client that downloads again costs bytes again
    for uav in range(3):
        params, checksum = _upload(uav)
        assert rs.submit(uav, 0, 10, params, checksum) == (True, ACCEPTED)
    assert rs.bytes_down == 4 * model_copy_bytes(P)   # 2 offers to UAV 0, 1 copy each 1, 2
    params, checksum = _upload(9)
    assert rs.submit(1, 0, 10, params, checksum)[0] is False   # refused: nothing counted
    assert rs.close_round().bytes_down == 4 * model_copy_bytes(P)


def test_paper_communication_volume():
    # 122,254 parameters, 10 UAVs, 300 rounds, one copy down + one up: ~2.93 GB.
    assert model_copy_bytes(122_254) == 489_016
    assert 2 * 10 * 300 * model_copy_bytes(122_254) == pytest.approx(2.93e9, rel=2e-3)


@pytest.mark.parametrize("make_args, code", [
    (lambda p, c: (7, 0, 5, p, c), Refusal.UNKNOWN_UAV),
    (lambda p, c: (-1, 0, 5, p, c), Refusal.UNKNOWN_UAV),
    (lambda p, c: (True, 0, 5, p, c), Refusal.UNKNOWN_UAV),
    (lambda p, c: (0, 1, 5, p, c), Refusal.FUTURE_ROUND),
    (lambda p, c: (0, 0, 0, p, c), Refusal.BAD_NUM_SAMPLES),
    (lambda p, c: (0, 0, -3, p, c), Refusal.BAD_NUM_SAMPLES),
    (lambda p, c: (0, 0, 2.5, p, c), Refusal.BAD_NUM_SAMPLES),
    (lambda p, c: (0, 0, 5, p[:-1], param_checksum(p[:-1])), Refusal.WRONG_LENGTH),
    (lambda p, c: (0, 0, 5, p.reshape(4, 4), c), Refusal.WRONG_LENGTH),
    (lambda p, c: (0, 0, 5, np.where(np.arange(P) == 3, np.nan, p), c), Refusal.NON_FINITE),
    (lambda p, c: (0, 0, 5, np.where(np.arange(P) == 3, np.inf, p), c), Refusal.NON_FINITE),
    (lambda p, c: (0, 0, 5, p, c[::-1]), Refusal.BAD_CHECKSUM),
    (lambda p, c: (0, 0, 5, p + 1, c), Refusal.BAD_CHECKSUM),
    (lambda p, c: (0, 0, 5, p, None), Refusal.BAD_CHECKSUM),
])
def test_refusals_have_clear_reasons_and_change_nothing(make_args, code):
    rs = _state()
    before = _snapshot(rs)
    params, checksum = _upload(0)
    accepted, reason = rs.submit(*make_args(params, checksum))
    assert not accepted and reason.startswith(code + ": ")
    assert _snapshot(rs) == before


def test_duplicate_and_stale_uploads_refused():
    rs = _state(num_clients=2)
    params, checksum = _upload(0)
    assert rs.submit(0, 0, 5, params, checksum)[0]
    before = _snapshot(rs)
    accepted, reason = rs.submit(0, 0, 5, params, checksum)
    assert not accepted and reason.startswith(Refusal.DUPLICATE)
    assert _snapshot(rs) == before
    assert rs.submit(1, 0, 5, *_upload(1))[0]
    rs.close_round()
    accepted, reason = rs.submit(0, 0, 5, params, checksum)
    assert not accepted and reason.startswith(Refusal.STALE_ROUND)


def test_upload_is_copied_and_float64_input_is_cast():
    rs = _state(num_clients=2)
    params = np.random.default_rng(5).normal(size=P)  # float64
    assert rs.submit(0, 0, 5, params, param_checksum(params)) == (True, ACCEPTED)
    params[:] = 0.0  # mutating the caller's array must not touch the stored upload
    p1, c1 = _upload(1)
    rs.submit(1, 0, 5, p1, c1)
    result = rs.close_round()
    assert not np.allclose(result.global_params, 0.5 * p1)


def test_deadline_closes_a_partial_round_only_with_min_clients():
    rs = _state(num_clients=4, min_clients=2, round_deadline_s=10.0, opened_at_s=100.0)
    rs.submit(3, 0, 5, *_upload(3))
    assert not rs.ready_to_close(now_s=105.0)
    assert not rs.ready_to_close(now_s=200.0)   # deadline passed but only 1 of min 2
    with pytest.raises(RoundError, match="missing \\[0, 1, 2\\]"):
        rs.close_round(now_s=200.0)
    rs.submit(1, 0, 7, *_upload(1))
    assert not rs.ready_to_close(now_s=109.9)
    assert rs.ready_to_close(now_s=110.0)
    result = rs.close_round(now_s=110.0)
    assert result.partial and result.participants == (1, 3) and result.missing == (0, 2)
    assert rs.opened_at_s == 110.0 and rs.round_index == 1
    assert not rs.ready_to_close(now_s=115.0)   # the clock restarted


def test_from_config_and_unknown_offer():
    cfg = load_config(overrides=["env.num_uavs=3", "fl.min_clients=2",
                                 "fl.round_deadline_s=5"])
    rs = RoundState.from_config(cfg, np.zeros(P), LinearSchedule(1, 0, 1))
    assert rs.expected_clients == (1, 2, 3) and rs.min_clients == 2   # UAV ids, 1-based
    assert rs.round_deadline_s == 5.0
    for outside in (0, 4):
        with pytest.raises(RoundError, match=f"UAV {outside} is not a client"):
            rs.offer_global(outside)


def test_constructor_validation():
    with pytest.raises(ValueError):
        RoundState(np.zeros(0), [0], LinearSchedule(1, 0, 1))
    with pytest.raises(ValueError):
        RoundState(np.zeros(3), [0, 0], LinearSchedule(1, 0, 1))
    with pytest.raises(ValueError):
        RoundState(np.zeros(3), [0, 1], LinearSchedule(1, 0, 1), min_clients=3)
    with pytest.raises(ValueError):
        RoundState(np.full(3, np.nan), [0], LinearSchedule(1, 0, 1))


def test_close_feeds_the_schedule_and_state_dict_resumes():
    def run(rs, rounds):
        for r in rounds:
            for uav in range(3):
                rs.offer_global(uav)
                params = rs.global_params + np.random.default_rng(100 * r + uav).normal(
                    scale=1.0 / (r + 1), size=P).astype(np.float32)
                assert rs.submit(uav, r, 10, params, param_checksum(params))[0]
            rs.close_round()

    def make():
        return RoundState(np.zeros(P), range(3), VarianceAdaptiveSchedule(5e-3, 1e-4, 0.5))

    full = make()
    run(full, range(4))
    first = make()
    run(first, range(2))
    snapshot = first.state_dict()
    resumed = make()
    resumed.load_state_dict(snapshot)
    run(resumed, range(2, 4))
    assert resumed.global_params.tobytes() == full.global_params.tobytes()
    assert resumed.mu_global == full.mu_global < 5e-3
    assert resumed.total_bytes_up == full.total_bytes_up == 4 * 3 * 4 * P


def test_state_dict_refused_mid_round():
    rs = _state()
    rs.submit(0, 0, 5, *_upload(0))
    with pytest.raises(RoundError, match="pending uploads"):
        rs.state_dict()
