"""The server's ServerSession (session.py) without ROS: services, episode reports and the clock.

A fake node records what the session asks of it; the clock is a number the test moves.
"""
from types import SimpleNamespace

import numpy as np

from feddpr_core.config import load_config
from feddpr_core.hashing import param_checksum
from feddpr_core.model_chunks import num_chunks
from feddpr_server.metrics import read_metrics_csv, read_round_timing
from feddpr_server.session import FINISHED, ServerSession
from feddpr_server.trainer import FederatedRun

CHUNK = 4000


def small_config(**extra):
    return load_config(overrides={"env.num_uavs": 2, "env.num_ues": 20, "env.episode_steps": 4,
                                  "fl.local_iterations": 1, "fl.rounds": 2, "fl.min_clients": 1,
                                  "fl.round_deadline_s": 5.0, "fl.eval_interval": 1000, **extra})


class Node:
    """The session's outputs, recorded."""

    def __init__(self):
        self.logs, self.statuses, self.evaluations, self.write_errors = [], [], [], []

    def log(self, level, text):
        self.logs.append((level, text))

    def publish_status(self, result, train, duration_s, finished):
        self.statuses.append(SimpleNamespace(result=result, train=train, finished=finished))

    def publish_evaluation(self, round_index, evaluation):
        self.evaluations.append(round_index)

    def end_on_write_error(self, what, exc):
        self.write_errors.append(what)


class Clock:
    def __init__(self):
        self.now = 50.0

    def __call__(self):
        return self.now


def started(tmp_path, **extra):
    cfg, node, clock = small_config(**extra), Node(), Clock()
    session = ServerSession(cfg, FederatedRun(cfg, tmp_path / "run", progress=None), node,
                            chunk_size=CHUNK, clock=clock, wall_clock=lambda: 1.0e9)
    session.begin(resume=False)
    return session, node, clock


def chunks(params, checksum):
    total = num_chunks(params.size, CHUNK)
    return [SimpleNamespace(num_parameters=params.size, chunk_index=k, num_chunks=total,
                            chunk_offset=k * CHUNK, checksum=checksum,
                            data=params[k * CHUNK:(k + 1) * CHUNK]) for k in range(total)]


def upload(session, uav_id, params, round_index=0, config_hash=None):
    checksum = param_checksum(params)
    replies = [session.upload(uav_id, round_index, 4, session.auth.run_id, "",
                              session.config_hash if config_hash is None else config_hash, c)
               for c in chunks(params, checksum)]
    return replies


def report_episodes(session, r):
    for e in session.round_episodes(r):
        session.take_episode_metrics(e, 10.0, 20.0, 30.0, 100.0)


def local_model(session, seed):
    rng = np.random.default_rng(seed)
    return (session.rounds.global_params + rng.normal(0, 1e-3, session.rounds.param_count)
            ).astype(np.float32)


def test_a_round_closes_once_every_upload_and_episode_report_is_in(tmp_path):
    session, node, _ = started(tmp_path)
    assert [s.finished for s in node.statuses] == [False]          # the opening status
    reply = session.global_model(1, session.config_hash, 0, 0, False)
    assert reply.available and reply.chunk_index == 0
    shared = session.global_model(2, session.config_hash, 0, 0, True)
    assert shared.available and shared.shared_copy and shared.chunk_index is None
    assert session.rounds.bytes_down == 2 * 4 * session.rounds.param_count   # a copy each

    first = upload(session, 1, local_model(session, 1))
    assert [r.complete for r in first] == [False] * (len(first) - 1) + [True]
    assert first[0].reason.startswith("chunk 1 of")
    upload(session, 2, local_model(session, 2))
    assert session.run.next_round == 0             # the sim's episode reports are not in yet
    report_episodes(session, 0)
    assert session.run.next_round == 1 and len(node.statuses) == 2
    closed = node.statuses[-1]
    assert closed.result.participants == (1, 2) and closed.train["ee"] == 10.0
    (row,) = read_metrics_csv(session.run.paths.metrics)
    assert row["participants"] == "1 2"
    (timing,) = read_round_timing(session.run.paths.round_timing)
    assert timing["uav_ids"] == [1, 2] and timing["closed_at_unix_s"] == 1.0e9
    # a resend of a held upload (its reply lost) is answered again, and changes nothing
    held = upload(session, 1, local_model(session, 1), round_index=1)
    assert held[-1].complete and session.rounds.uploaded_clients == (1,)
    assert upload(session, 1, local_model(session, 1), round_index=1)[0].reason == "ok: held"


def test_refusals_say_why_and_are_kept_once(tmp_path):
    session, node, _ = started(tmp_path)
    params = local_model(session, 3)
    assert session.global_model(3, "", 0, 0, False).reason.startswith("unknown_uav: UAV 3")
    assert session.global_model(1, "f" * 64, 0, 0, False).reason.startswith("config_mismatch")
    assert session.global_model(1, "", 1, 0, False).reason.startswith("waiting: round 0")
    assert session.global_model(1, "", 0, 99, False).reason.startswith("bad_chunk")
    assert upload(session, 1, params, round_index=1)[0].reason.startswith("future_round")
    mismatch = upload(session, 1, params, config_hash="f" * 64)
    assert all(r.reason.startswith("config_mismatch") for r in mismatch)
    warnings = [t for level, t in node.logs if level == "warning"]
    assert len(warnings) == 1 and "refused upload of UAV 1" in warnings[0]   # once per chunk run
    assert session.run.refused == [{"round": 0, "uav": 1, "reason": mismatch[0].reason}]
    nan = params.copy()
    nan[0] = np.nan
    assert upload(session, 2, nan)[-1].reason.startswith("non_finite")
    assert session.rounds.uploaded_clients == ()


def test_the_deadline_closes_a_partial_round_and_the_last_round_finishes(tmp_path):
    session, node, clock = started(tmp_path)
    upload(session, 1, local_model(session, 1))
    report_episodes(session, 0)
    assert session.run.next_round == 0                  # UAV 2 has time until the deadline
    clock.now += 5.1
    session.tick()
    assert session.run.next_round == 1 and node.statuses[-1].result.partial
    assert any("without UAVs [2]" in t for level, t in node.logs if level == "warning")
    for uav in (1, 2):
        upload(session, uav, local_model(session, uav), round_index=1)
    report_episodes(session, 1)
    assert session.finished and node.statuses[-1].finished
    assert node.evaluations[-1] == 2                    # the final model's evaluation
    assert session.global_model(1, "", 0, 0, False).reason == FINISHED
    assert upload(session, 1, local_model(session, 1), round_index=2)[0].reason == FINISHED


def test_a_failed_write_stops_the_session_and_closes_nothing_more(tmp_path, monkeypatch):
    session, node, _ = started(tmp_path)

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(session.run, "record_round", full_disk)
    for uav in (1, 2):
        upload(session, uav, local_model(session, uav))
    report_episodes(session, 0)
    assert node.write_errors == [f"the run's files in {session.run.paths.root}"]
    assert session.write_failed and len(node.statuses) == 1
    session.tick()
    assert len(node.statuses) == 1
