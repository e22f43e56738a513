"""The agents' ClientSession (session.py) without ROS.

Steps, server replies and the clock go in, effects come out; a fake server and a fake clock.
"""
import errno
from types import SimpleNamespace

import numpy as np
import pytest

from feddpr_core.model_chunks import num_chunks
from feddpr_agents.session import (MODEL_SERVICE, REFUSAL_WAIT_S, UPLOAD_SERVICE, Answer,
                                   ClientSession, End, EndOnWriteError, Forget, Log, Send,
                                   SessionOptions)
from feddpr_core.config import config_json, load_config
from feddpr_core.hashing import param_checksum

OURS, THEIRS = "0123456789abcdef", "fedcba9876543210"
STEPS = 4          # an episode: steps 0..STEPS-1 answered, STEPS is the done step


def small_config(**extra):
    return load_config(overrides={"env.num_uavs": 2, "env.num_ues": 20,
                                  "env.episode_steps": STEPS, "fl.local_iterations": 1,
                                  "fl.rounds": 3, "fl.min_clients": 2, **extra})


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def chunk(params, index, size, checksum):
    start = index * size
    return SimpleNamespace(num_parameters=params.size, chunk_index=index,
                           num_chunks=num_chunks(params.size, size), chunk_offset=start,
                           checksum=checksum, data=params[start:start + size])


class FakeServer:
    """Answers the session's calls as the server node would, for one run."""

    def __init__(self, session, chunk_size=None, run_id=OURS):
        self.session, self.run_id = session, run_id
        self.round = 0
        self.params = np.full(session.layout.total_size, 0.01, np.float32)
        self.chunk_size = chunk_size or self.params.size
        self.uploads = {}            # (uav_id, round) -> the assembled upload
        self.requests = []

    def model_reply(self, fields, **changes):
        reply = SimpleNamespace(run_id=self.run_id, config_hash=self.session.config_hash,
                                available=fields["min_round"] <= self.round, reason="ok",
                                round=self.round, mu_global=1e-3,
                                holds_upload=(fields["uav_id"], self.round) in self.uploads,
                                model=chunk(self.params, fields["chunk_index"], self.chunk_size,
                                            param_checksum(self.params)))
        if not reply.available:
            reply.reason = "not_yet"
        for name, value in changes.items():
            setattr(reply, name, value)
        return reply

    def upload_reply(self, call):
        up = call.upload
        total = num_chunks(up["params"].size, self.chunk_size)
        complete = up["chunk"] == total - 1
        if complete:
            self.uploads[(up["uav_id"], up["round"])] = up["params"].copy()
        return SimpleNamespace(run_id=self.run_id, accepted=True, complete=complete,
                               reason="ok")

    def reply(self, call):
        self.requests.append(call)
        if call.service == MODEL_SERVICE:
            return self.model_reply(call.fields)
        return self.upload_reply(call)


def run_effects(session, server=None, answers=None, logs=None, ends=None, held=None):
    """Perform the session's effects: calls go to ``server`` at once (or into ``held``)."""
    while True:
        effects = session.take_effects()
        if not effects:
            return
        for effect in effects:
            if isinstance(effect, Answer) and answers is not None:
                answers.append(effect)
            elif isinstance(effect, Log) and logs is not None:
                logs.append(effect)
            elif isinstance(effect, (End, EndOnWriteError)) and ends is not None:
                ends.append(effect)
            elif isinstance(effect, Send):
                if held is not None:
                    held.append(effect.call)
                elif server is not None:
                    session.reply(effect.call, server.reply(effect.call))


def step(session, episode, step_index, server=None, **effects):
    ids = tuple(session.uav_ids)
    obs = np.full((len(ids), session.layout.obs_dim), 0.1 * step_index, np.float32)
    session.take_fleet_observation(OURS, session.sim_config_hash, (episode, step_index), ids,
                                   step_index == STEPS, np.full(len(ids), 1.0), obs)
    session.process()
    run_effects(session, server, **effects)


def episode(session, index, server, answers):
    for t in range(STEPS + 1):
        step(session, index, t, server, answers=answers)


def test_a_round_downloads_once_answers_every_step_and_uploads_every_member():
    cfg = small_config()
    session = ClientSession(cfg, [1, 2], SessionOptions(run_id=OURS), clock=Clock())
    server = FakeServer(session, chunk_size=1000)     # a model of several chunks
    answers = []
    episode(session, 0, server, answers)
    # every step but the done one answered, for both members at once
    assert [(a.episode, a.step) for a in answers] == [(0, t) for t in range(STEPS)]
    assert all(a.actions.shape == (2, 2) and np.isfinite(a.actions).all() for a in answers)
    kinds = [(c.service, c.fields.get("shared_copy")) for c in server.requests]
    chunks = num_chunks(server.params.size, 1000)
    # the first member downloads chunk by chunk, the second takes a shared copy (no data)
    assert kinds[:chunks + 1] == [(MODEL_SERVICE, False)] * chunks + [(MODEL_SERVICE, True)]
    assert session.model_round == 0
    # the round's last episode (I * E = 1) ends in both members' uploads, all their chunks
    assert sorted(server.uploads) == [(1, 0), (2, 0)]
    np.testing.assert_array_equal(server.uploads[(1, 0)], session.trainer.local_params()[0])
    assert not np.array_equal(server.uploads[(1, 0)], server.params)     # it trained
    up = [c for c in server.requests if c.service == UPLOAD_SERVICE]
    assert {c.fields["num_samples"] for c in up} == {STEPS}
    assert {c.fields["run_id"] for c in up} == {OURS}
    # the next episode (round 1) waits at step 0 until the server has reached round 1
    answers.clear()
    step(session, 1, 0, server, answers=answers)
    assert answers == [] and session.calls and session.calls[0].fields["min_round"] == 1


def test_an_unreachable_server_is_asked_again_after_retry_s():
    clock = Clock()
    session = ClientSession(small_config(), [1], SessionOptions(retry_s=0.5), clock=clock)
    held = []
    step(session, 0, 0, held=held)
    (call,) = held
    session.unreachable(call)                    # the node found no server
    held.clear()
    clock.now += 0.4
    session.tick()
    run_effects(session, held=held)
    assert held == []
    clock.now += 0.2
    session.tick()
    run_effects(session, held=held)
    assert held == [call]
    # the reply to it starts the round and answers the step that waited
    answers = []
    session.reply(call, FakeServer(session, run_id="").reply(call))
    run_effects(session, answers=answers)
    assert [(a.episode, a.step) for a in answers] == [(0, 0)]


def test_a_late_reply_is_sent_again_with_twice_the_wait_up_to_eight_times():
    clock = Clock()
    session = ClientSession(small_config(), [1], SessionOptions(call_timeout_s=2.0),
                            clock=clock)
    sent, forgotten, waits = [], [], []
    step(session, 0, 0)
    for _ in range(6):
        before = clock.now
        while True:
            clock.now += 0.25
            session.tick()
            effects = session.take_effects()
            if any(isinstance(e, Send) for e in effects):
                break
        waits.append(clock.now - before)
        sent += [e.call for e in effects if isinstance(e, Send)]
        forgotten += [e.call for e in effects if isinstance(e, Forget)]
    assert waits == pytest.approx([2.25, 4.25, 8.25, 16.25, 16.25, 16.25])
    assert sent == forgotten and len(set(map(id, sent))) == 1    # the same call each time


def test_uploads_a_restarted_server_lost_are_sent_again():
    cfg = small_config()
    session = ClientSession(cfg, [1, 2], SessionOptions(run_id=OURS), clock=Clock())
    server = FakeServer(session)
    episode(session, 0, server, [])
    assert sorted(server.uploads) == [(1, 0), (2, 0)]
    first = dict(server.uploads)
    # the server restarts from its checkpoint of round 0: the uploads are gone
    server.uploads.clear()
    logs = []
    held = []
    step(session, 1, 0, held=held)
    (download,) = held
    session.reply(download, server.model_reply(download.fields, available=False,
                                               reason="not_yet", round=0))
    run_effects(session, server, logs=logs)
    assert any("lost the uploads of round 0" in log.text for log in logs)
    assert sorted(server.uploads) == [(1, 0), (2, 0)]
    for key, params in first.items():
        np.testing.assert_array_equal(server.uploads[key], params)


def test_a_non_finite_global_model_is_refused_and_the_round_sat_out():
    session = ClientSession(small_config(), [1], clock=Clock())
    server = FakeServer(session)
    server.params[5] = np.nan
    answers, logs = [], []
    step(session, 0, 0, server, answers=answers, logs=logs)
    assert session.refused_round == 0 and session.model_round == -1
    assert any(log.level == "error" and "refused" in log.text for log in logs)
    # it hovers through round 0 and does not ask for the refused round again
    asked = len(server.requests)
    for t in range(1, STEPS + 1):
        step(session, 0, t, server, answers=answers)
    step(session, 1, 0, server, answers=answers)   # round 1 (I * E = 1): no upload, no ask
    assert all(np.array_equal(a.actions, np.zeros((1, 2), np.float32)) for a in answers[:-1])
    assert len(server.requests) == asked + 1 and server.requests[-1].fields["min_round"] == 1


def test_a_model_from_another_runs_server_is_asked_again_not_trained_from():
    clock = Clock()
    session = ClientSession(small_config(), [1], SessionOptions(run_id=OURS), clock=clock)
    theirs, ours, held, logs = FakeServer(session, run_id=THEIRS), FakeServer(session), [], []
    step(session, 0, 0, held=held)
    session.reply(held[0], theirs.reply(held[0]))
    run_effects(session, logs=logs)
    assert session.model_round == -1 and any(THEIRS in log.text for log in logs)
    clock.now += 1.0
    session.tick()
    run_effects(session, ours)
    assert session.model_round == 0 and session.run.run_id == OURS


def test_observations_of_another_run_or_configuration_are_not_taken():
    session = ClientSession(small_config(), [1], SessionOptions(run_id=OURS), clock=Clock())
    run_effects(session)
    obs, rewards = np.zeros((1, session.layout.obs_dim), np.float32), np.zeros(1)
    session.take_fleet_observation(THEIRS, session.sim_config_hash, (0, 1), (1,), False,
                                   rewards, obs)
    session.take_fleet_observation(OURS, "0" * 64, (0, 2), (1,), False, rewards, obs)
    assert session.last_handled == (-1, -1) and not session.pending
    session.take_fleet_observation(OURS, session.sim_config_hash, (0, 3), (1,), False,
                                   rewards, obs)
    assert session.last_handled == (0, 3)


def test_a_configuration_refusal_names_the_keys_or_ends_bare_after_the_wait():
    cfg = small_config()
    server_cfg = config_json(small_config(**{"env.k_max": 3}))
    for status in (True, False):
        clock = Clock()
        session = ClientSession(cfg, [1], SessionOptions(run_id=OURS), clock=clock)
        held, ends = [], []
        step(session, 0, 0, held=held)
        reply = FakeServer(session).model_reply(held[0].fields, available=False,
                                                reason="config_mismatch",
                                                config_hash="f" * 64)
        session.reply(held[0], reply)
        run_effects(session, ends=ends)
        assert ends == [] and session.finished          # waiting for the keys
        if status:
            session.take_round_status(OURS, server_cfg)
        else:
            clock.now += REFUSAL_WAIT_S + 0.1
            session.tick()
        run_effects(session, ends=ends)
        (end,) = ends
        assert end.code == 2
        assert ("env.k_max" in end.text) == status and ("config_mismatch" in end.text) != status


def test_the_servers_finished_reply_ends_the_run_with_exit_0():
    session = ClientSession(small_config(), [1], clock=Clock())
    held, ends = [], []
    step(session, 0, 0, held=held)
    session.reply(held[0], FakeServer(session, run_id="").model_reply(
        held[0].fields, available=False, reason="finished: 3 rounds"))
    run_effects(session, ends=ends)
    assert [(type(e), e.code) for e in ends] == [(End, 0)] and session.finished


def test_a_full_disk_for_the_clients_state_ends_the_run_with_exit_1(tmp_path):
    session = ClientSession(small_config(), [1], SessionOptions(state_dir=str(tmp_path)),
                            clock=Clock())

    def full_disk(run_id, round_index, state):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "state.json"))

    session.state_store.save = full_disk
    ends = []
    step(session, 0, 0, FakeServer(session, run_id=""), ends=ends)
    (end,) = ends
    assert isinstance(end, EndOnWriteError) and str(tmp_path) in end.what
    assert end.error.errno == errno.ENOSPC
    assert session.finished and session.model_round == -1 and not session.calls
