"""The federated server's side of a graph run, without ROS: what ``server_node`` adapts.

``ServerSession`` answers the two services (a chunk of the global model; a chunk of an
upload), takes the sim's episode reports and the clock's ticks, and closes each round as soon
as it can: every upload and the round's episode reports are in, or ``fl.round_deadline_s``
has passed with at least ``fl.min_clients`` uploads. It records each round through
``FederatedRun`` (the in-process run's files) and ``round_timing.jsonl``.

Its outputs go through ``ServerOutputs``, which the node implements: log lines, the
``round_status`` and ``evaluation`` messages, and the end of the run on a failed write. The
clock is injected, so ``tests/server/test_server_session.py`` runs it without ROS and
without waiting.

UAVs are named by their ids, 1..J (``feddpr_core.uav_ids``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from feddpr_core.config import ExperimentConfig, config_json
from feddpr_core.hashing import config_hash
from feddpr_core.model_chunks import ChunkAssembler, chunk_index_error
from feddpr_core.uav_ids import fleet_uav_ids

from .authentication import UploadAuthenticator
from .metrics import append_round_timing
from .rounds import RoundResult
from .trainer import FederatedRun

FINISHED = "finished: training is over"


class ServerOutputs(Protocol):
    """What the session asks of the node that runs it."""

    def log(self, level: str, text: str) -> None:
        """Log ``text`` at ``level`` (info, warning)."""

    def publish_status(self, result: RoundResult | None, train: Mapping | None,
                       duration_s: float, finished: bool) -> None:
        """Publish round_status: the open round, and the one just closed (``result``)."""

    def publish_evaluation(self, round_index: int, evaluation: Mapping[str, Any]) -> None:
        """Publish the evaluation of the global model of round ``round_index``."""

    def end_on_write_error(self, what: str, exc: OSError) -> None:
        """End the run with exit 1: a file of the run could not be written."""


@dataclass
class ModelReply:
    """What a get_global_model call is answered (the node builds the message)."""

    available: bool
    reason: str
    holds_upload: bool = False
    chunk_index: int | None = None     # send this chunk of theta_global
    shared_copy: bool = False          # send the model's size and checksum only


@dataclass
class UploadReply:
    """What an upload_update call is answered."""

    accepted: bool
    complete: bool
    reason: str


class ServerSession:
    """The rounds of one run as the server node serves them."""

    def __init__(self, cfg: ExperimentConfig, run: FederatedRun, outputs: ServerOutputs, *,
                 chunk_size: int, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time):
        self.cfg, self.run, self.out = cfg, run, outputs
        self.rounds = run.rounds
        self.chunk_size = int(chunk_size)
        self.clock, self.wall_clock = clock, wall_clock
        self.num_uavs = cfg.env.num_uavs
        self.episodes_per_round = cfg.episodes_per_round
        self.config_json = config_json(cfg)
        self.config_hash = config_hash(cfg)
        self.assemblers = {uav: ChunkAssembler(self.rounds.param_count)
                           for uav in fleet_uav_ids(self.num_uavs)}
        self.uploaded_params: dict[int, np.ndarray] = {}
        self.refusals_seen: set[tuple[int, int, str]] = set()
        self.episode_metrics: dict[int, SimpleNamespace] = {}
        self.current_eval: Mapping[str, Any] | None = None
        self.round_opened_at = clock()
        self.auth = UploadAuthenticator("", None)     # the run's own, from begin() on
        self.finished = False
        self.write_failed = False

    # ------------------------------------------------------------------ start
    def begin(self, resume: bool, run_id: str = "", keys: Mapping | None = None) -> None:
        """Start the run (resumed from its checkpoint if ``resume``) and say where it stands."""
        summary = self.run.begin(resume)
        self.finished = summary is not None or self.run.next_round >= self.cfg.fl.rounds
        self.auth = UploadAuthenticator(
            self.run.paths.run_identity(keep=resume, given=run_id), keys)
        self.out.log("info", f"run id {self.auth.run_id}; uploads "
                             f"{'must be signed' if self.auth.signed else 'unsigned'}")
        if summary is None and self.finished:
            summary = self.run.finish()
        root = self.run.paths.root
        if self.finished:
            self.out.log("info", f"run in {root} is complete "
                                 f"(final model {summary['final_model_sha256'][:12]})")
            self.out.publish_status(None, None, 0.0, True)
            return
        if self.run.next_round:
            self.out.log("info", f"resumed {root} at round {self.run.next_round}")
        self.open_round()
        self.out.publish_status(None, None, 0.0, False)   # every node checks its config

    # ------------------------------------------------------------------ rounds
    def open_round(self) -> None:
        r = self.run.next_round
        self.current_eval = self.run.evaluation_for(r)
        if self.current_eval is not None:
            self.out.publish_evaluation(r, self.current_eval)
        self.rounds.mark_opened(self.clock())
        self.round_opened_at = self.clock()
        self.uploaded_params = {}

    def round_episodes(self, r: int) -> range:
        first = r * self.episodes_per_round
        return range(first, first + self.episodes_per_round)

    def tick(self) -> None:
        """Close the open round if it can be (deadlines: the node's timer calls this)."""
        if self.finished or self.write_failed:
            return
        now = self.clock()
        r = self.run.next_round
        have_episodes = all(e in self.episode_metrics for e in self.round_episodes(r))
        deadline = self.rounds.deadline_passed(now)
        if not self.rounds.ready_to_close(now if deadline else None):
            return
        if not have_episodes and not deadline:
            return  # the sim's report of the round's last episode is still on its way
        missing = self.rounds.missing_clients
        if missing:
            self.out.log("warning", f"round {r} closes at its deadline without UAVs "
                                    f"{list(missing)} ({len(self.rounds.uploaded_clients)} "
                                    f"of {self.num_uavs} uploaded)")
        result = self.rounds.close_round(now if missing else None)
        episodes = [self.episode_metrics[e] for e in self.round_episodes(r)
                    if e in self.episode_metrics]
        train = (FederatedRun.train_metrics(episodes) if episodes
                 else {"ee": float("nan"), "aoi": float("nan"), "reward": float("nan")})
        local = np.stack([self.uploaded_params.get(u, result.global_params)
                          for u in fleet_uav_ids(self.num_uavs)])   # (J, P), UAV j in row j-1
        duration = now - self.round_opened_at
        try:
            self.run.record_round(r, result, train, self.current_eval, local)
            append_round_timing(self.run.paths.round_timing, r, self.wall_clock(), duration,
                                result.participants)
        except OSError as exc:
            return self.stop_on_write_error(exc)
        self.out.log("info", f"round {r + 1}/{self.cfg.fl.rounds} aggregated from UAVs "
                             f"{list(result.participants)}, mu_global {result.mu_global:.2e}, "
                             f"train EE {train['ee']:.3f} Kbit/J AoI {train['aoi']:.2f} s "
                             f"reward {train['reward']:.1f}, {duration:.1f} s")
        for e in self.round_episodes(r):
            self.episode_metrics.pop(e, None)
        if self.run.next_round >= self.cfg.fl.rounds:
            try:
                summary = self.run.finish()
            except OSError as exc:
                return self.stop_on_write_error(exc)
            self.out.publish_evaluation(self.cfg.fl.rounds, summary["final_eval"])
            self.finished = True
            self.out.publish_status(result, train, duration, True)
            self.out.log("info", f"training complete: final model "
                                 f"{summary['final_model_sha256']}")
            return
        self.out.publish_status(result, train, duration, False)
        self.open_round()

    def stop_on_write_error(self, exc: OSError) -> None:
        """Stop with exit 1 (a full disk, a read-only run directory): resumable as it was."""
        self.write_failed = True   # close nothing more; the sim and agents wait for a restart
        self.out.end_on_write_error(f"the run's files in {self.run.paths.root}", exc)

    def take_episode_metrics(self, episode: int, ee: float, aoi: float, aoi_all: float,
                             reward: float) -> None:
        """Take the sim's report of one training episode (the round's training curve)."""
        self.episode_metrics[int(episode)] = SimpleNamespace(
            energy_efficiency_kbits_per_j=ee, avg_aoi_s=aoi, avg_aoi_all_s=aoi_all,
            cumulative_reward=reward)
        self.tick()

    # ------------------------------------------------------------------ services
    def is_client(self, uav_id: int) -> bool:
        return int(uav_id) in self.rounds.expected_clients

    def unknown_uav(self, uav_id: int) -> str:
        return f"unknown_uav: UAV {uav_id} is not a client of this run (1..{self.num_uavs})"

    def config_mismatch(self, uav_id: int, request_hash: str) -> str:
        """Return why a request made under another configuration is refused ('' if it is not).

        A request without a config_hash (one made by hand) is not checked.
        """
        if not request_hash or request_hash == self.config_hash:
            return ""
        return (f"config_mismatch: the server runs configuration {self.config_hash[:12]}, "
                f"UAV {uav_id} {request_hash[:12]} (round_status.config has the server's)")

    def record_refusal(self, round_index: int, uav_id: int, reason: str) -> None:
        """Log a refused upload and keep it for summary.json.

        Each (round, UAV, reason code) is kept once: a sender repeating itself, chunk after
        chunk, neither floods the log nor grows the summary.
        """
        seen = (int(round_index), int(uav_id), reason.split(":", 1)[0])
        if seen in self.refusals_seen:
            return
        self.refusals_seen.add(seen)
        self.out.log("warning", f"refused upload of UAV {uav_id}: {reason}")
        self.run.refused.append({"round": seen[0], "uav": seen[1], "reason": reason})

    def global_model(self, uav_id: int, request_hash: str, min_round: int, chunk_index: int,
                     shared_copy: bool) -> ModelReply:
        """Answer a get_global_model call: which chunk of theta_global to send, or why none."""
        if not self.is_client(uav_id):
            return ModelReply(False, self.unknown_uav(uav_id))
        mismatch = self.config_mismatch(uav_id, request_hash)
        if mismatch:
            return ModelReply(False, mismatch)
        if self.finished:
            return ModelReply(False, FINISHED)
        holds = int(uav_id) in self.rounds.uploaded_clients
        if self.rounds.round_index < min_round:
            return ModelReply(False, f"waiting: round {self.rounds.round_index} is still open, "
                                     f"round {min_round} not yet", holds_upload=holds)
        error = chunk_index_error(self.rounds.param_count, self.chunk_size, chunk_index)
        if error and not shared_copy:
            return ModelReply(False, f"bad_chunk: {error}", holds_upload=holds)
        if chunk_index == 0:
            self.rounds.offer_global(int(uav_id))   # one model copy down per client and round
        if shared_copy:
            # The agent process holds this model already (for another of its UAVs): the
            # checksum lets it check that, no data travels.
            return ModelReply(True, "ok", holds_upload=holds, shared_copy=True)
        return ModelReply(True, "ok", holds_upload=holds, chunk_index=int(chunk_index))

    def upload(self, uav_id: int, round_index: int, num_samples: int, run_id: str,
               signature: str, request_hash: str, chunk: Any) -> UploadReply:
        """Take one chunk of UAV ``uav_id``'s model (``chunk``: a ModelParameters or alike)."""
        if not self.is_client(uav_id):
            return UploadReply(False, False, self.unknown_uav(uav_id))
        if self.finished:
            return UploadReply(False, False, FINISHED)
        if round_index != self.rounds.round_index:
            # Refuse early: no point assembling chunks of a round that cannot be accepted.
            kind = "stale_round" if round_index < self.rounds.round_index else "future_round"
            return UploadReply(False, False, f"{kind}: upload for round {round_index} but the "
                                             f"server is in round {self.rounds.round_index}")
        refusal = (self.config_mismatch(uav_id, request_hash)
                   or self.auth.refusal(uav_id, run_id, round_index, num_samples,
                                        chunk.checksum, signature))
        if refusal:
            self.record_refusal(round_index, uav_id, refusal)
            return UploadReply(False, False, refusal)
        uav = int(uav_id)
        if self.rounds.held_checksum(uav) == chunk.checksum:
            # a resend after its reply was lost (a lossy link, a second server answering
            # first): the upload is held already, so say so again
            return UploadReply(True, True, "ok: held")
        vector, error = self.assemblers[uav].add(chunk, key=round_index, verify_checksum=False)
        if error:
            return UploadReply(False, False, error)
        if vector is None:
            return UploadReply(True, False, f"chunk {chunk.chunk_index + 1} of {chunk.num_chunks}")
        accepted, reason = self.rounds.submit(uav, int(round_index), int(num_samples), vector,
                                              chunk.checksum)
        if not accepted:
            self.record_refusal(round_index, uav_id, reason)
            return UploadReply(False, False, reason)
        self.uploaded_params[uav] = vector
        self.tick()
        return UploadReply(True, True, reason)
