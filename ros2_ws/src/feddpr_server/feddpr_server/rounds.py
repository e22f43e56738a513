"""The server's round state machine, shared by the ROS server node and the in-process trainer.

One ``RoundState`` lives for a whole run. Per round r it

1. offers theta_global^(r) (``offer_global``, one model copy of bytes down per recipient),
2. takes uploads (``submit``), each validated; a refused upload changes nothing,
3. says when the round may close (``ready_to_close``): every expected client uploaded, or the
   deadline passed with at least ``min_clients`` uploads,
4. closes it (``close_round``): the aggregation rule (eq. (11) by default, or a robust rule of
   ``aggregation.AGGREGATION_RULES``) over the accepted uploads in UAV-id order, feeds the
   mu_global schedule, advances r and returns a ``RoundResult``.

Both modes push their uploads through ``submit``, so a node-graph run and an in-process run
validate, aggregate and hash identically. Clock times are plain seconds given by the caller
(ROS time in the node, anything monotonic elsewhere); nothing here reads a clock.

Communication accounting: a model copy is its float32 payload, ``4 * P`` bytes; message
headers are not modelled (that is how the paper's 2.93 GB for 300 rounds x 10 UAVs x
(down + up) of a 122,254-parameter model comes out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from feddpr_core.hashing import param_checksum
from feddpr_core.uav_ids import fleet_uav_ids

from .aggregation import AggregationOptions, AggregationRule, aggregation_rule
from .schedules import MuGlobalSchedule

BYTES_PER_PARAM = 4  # float32 on the wire


class RoundError(RuntimeError):
    """The round state machine was used out of order (closing too early, unknown recipient)."""


class Refusal:
    """Reason codes of refused uploads; ``submit`` returns ``"<code>: <explanation>"``."""

    UNKNOWN_UAV = "unknown_uav"
    STALE_ROUND = "stale_round"
    FUTURE_ROUND = "future_round"
    DUPLICATE = "duplicate_upload"
    BAD_NUM_SAMPLES = "bad_num_samples"
    WRONG_LENGTH = "wrong_length"
    NON_FINITE = "non_finite"
    BAD_CHECKSUM = "bad_checksum"
    # refused by the server node before RoundState sees them (authentication.py)
    FOREIGN_RUN = "foreign_run"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"


ACCEPTED = "accepted"


def model_copy_bytes(param_count: int) -> int:
    """Bytes of one model copy on the wire (float32 payload, no header)."""
    return BYTES_PER_PARAM * int(param_count)


@dataclass(frozen=True)
class GlobalOffer:
    """What the server sends a client at the start of a round."""

    round_index: int
    params: np.ndarray          # (P,) float32, read-only
    checksum: str
    mu_global: float


@dataclass(frozen=True)
class RoundResult:
    """Outcome of a closed round."""

    round_index: int            # the round that closed (r); global_params is theta^(r+1)
    global_params: np.ndarray   # (P,) float32, read-only
    checksum: str               # param_checksum(global_params)
    participants: tuple[int, ...]
    missing: tuple[int, ...]
    num_samples: tuple[int, ...]  # aligned with participants
    mu_global: float            # the coefficient round r trained with
    next_mu_global: float       # the coefficient round r + 1 will train with
    bytes_down: int
    bytes_up: int
    partial: bool               # closed at the deadline without every expected client
    opened_at_s: float
    closed_at_s: float | None


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


class RoundState:
    """Round index, theta_global, expected clients and the uploads of the open round.

    Client ids are UAV ids, 1-based as the topics, services and messages name them
    (``feddpr_core.uav_ids``); ``from_config`` expects UAVs 1..J.
    """

    def __init__(self, global_params: Any, client_ids: Iterable[int],
                 schedule: MuGlobalSchedule, *, min_clients: int | None = None,
                 round_deadline_s: float = math.inf, round_index: int = 0,
                 opened_at_s: float = 0.0, aggregation: str = "fedavg",
                 aggregation_options: AggregationOptions | None = None,
                 max_num_samples: int | None = None) -> None:
        params = np.array(global_params, dtype=np.float32).reshape(-1)
        if params.size == 0:
            raise ValueError("global_params is empty")
        if not np.all(np.isfinite(params)):
            raise ValueError("global_params contains NaN/Inf")
        ids = tuple(sorted(int(c) for c in client_ids))
        if not ids or len(set(ids)) != len(ids) or ids[0] < 0:
            raise ValueError(f"client_ids must be distinct integers >= 0, got {ids}")
        min_needed = len(ids) if min_clients is None else int(min_clients)
        if not 1 <= min_needed <= len(ids):
            raise ValueError(f"min_clients must be in [1, {len(ids)}], got {min_clients}")
        if not round_deadline_s > 0:
            raise ValueError(f"round_deadline_s must be > 0, got {round_deadline_s}")
        if round_index < 0:
            raise ValueError(f"round_index must be >= 0, got {round_index}")
        if max_num_samples is not None and max_num_samples < 1:
            raise ValueError(f"max_num_samples must be >= 1, got {max_num_samples}")
        self.aggregation = aggregation
        self._aggregate: AggregationRule = aggregation_rule(aggregation)
        self.aggregation_options = aggregation_options or AggregationOptions()
        self.max_num_samples = max_num_samples
        self._params = _readonly(params)
        self._checksum = param_checksum(params)
        self._expected = ids
        self._expected_set = frozenset(ids)
        self.schedule = schedule
        self.min_clients = min_needed
        self.round_deadline_s = float(round_deadline_s)
        self._round = int(round_index)
        self._opened_at = float(opened_at_s)
        self._uploads: dict[int, tuple[int, np.ndarray, str]] = {}   # n, theta, checksum
        self._bytes_down = 0
        self._offered: set[int] = set()   # clients this state served theta^(r) to, this round
        self._bytes_up = 0
        self.total_bytes_down = 0
        self.total_bytes_up = 0

    @classmethod
    def from_config(cls, cfg: Any, global_params: Any, schedule: MuGlobalSchedule,
                    now_s: float = 0.0) -> "RoundState":
        """Build from cfg: UAVs 1..J, ``fl.min_clients``, ``fl.round_deadline_s``.

        The rule is ``fl.aggregation``; a client cannot collect more than
        I x E x T transitions a round (fl.local_iterations, ppo.episodes_per_iteration,
        env.episode_steps), a target critic no more than one episode a round
        (``learners.max_num_samples``), so a larger num_samples is refused.
        """
        from feddpr_agents import learners

        fl = cfg.fl
        return cls(global_params, fleet_uav_ids(cfg.env.num_uavs), schedule,
                   min_clients=fl.min_clients, round_deadline_s=fl.round_deadline_s,
                   opened_at_s=now_s, aggregation=fl.aggregation,
                   aggregation_options=AggregationOptions(
                       trim_fraction=fl.trim_fraction, byzantine_clients=fl.byzantine_clients,
                       norm_bound_factor=fl.norm_bound_factor),
                   max_num_samples=learners.max_num_samples(cfg))

    # ---- read-only state ------------------------------------------------------------------
    @property
    def round_index(self) -> int:
        return self._round

    @property
    def global_params(self) -> np.ndarray:
        return self._params

    @property
    def global_checksum(self) -> str:
        return self._checksum

    @property
    def param_count(self) -> int:
        return int(self._params.size)

    @property
    def expected_clients(self) -> tuple[int, ...]:
        return self._expected

    @property
    def uploaded_clients(self) -> tuple[int, ...]:
        return tuple(sorted(self._uploads))

    def held_checksum(self, uav_id: int) -> str | None:
        """Return the checksum of the upload held for client ``uav_id`` this round, or None."""
        held = self._uploads.get(int(uav_id))
        return None if held is None else held[2]

    @property
    def missing_clients(self) -> tuple[int, ...]:
        return tuple(c for c in self._expected if c not in self._uploads)

    @property
    def mu_global(self) -> float:
        return float(self.schedule.mu_global(self._round))

    @property
    def opened_at_s(self) -> float:
        return self._opened_at

    @property
    def bytes_down(self) -> int:
        return self._bytes_down

    @property
    def bytes_up(self) -> int:
        return self._bytes_up

    # ---- protocol -------------------------------------------------------------------------
    def mark_opened(self, now_s: float) -> None:
        """Restart the deadline clock, e.g. when the node actually broadcasts the round."""
        self._opened_at = float(now_s)

    def offer_global(self, uav_id: int) -> GlobalOffer:
        """theta_global^(r) for one client; counts one model copy of bytes down."""
        if int(uav_id) not in self._expected_set:
            raise RoundError(f"UAV {uav_id} is not a client of this run "
                             f"(expected {list(self._expected)})")
        self._bytes_down += model_copy_bytes(self.param_count)
        self._offered.add(int(uav_id))
        return GlobalOffer(self._round, self._params, self._checksum, self.mu_global)

    def submit(self, uav_id: int, round_index: int, num_samples: int, params: Any,
               checksum: str) -> tuple[bool, str]:
        """Validate and store one upload. Returns (accepted, reason); a refusal changes nothing."""
        if isinstance(uav_id, bool) or not isinstance(uav_id, (int, np.integer)) \
                or int(uav_id) not in self._expected_set:
            return False, (f"{Refusal.UNKNOWN_UAV}: client {uav_id!r} is not a client of "
                           f"this run (expected UAVs {list(self._expected)})")
        uav = int(uav_id)
        if isinstance(round_index, bool) or not isinstance(round_index, (int, np.integer)):
            return False, (f"{Refusal.STALE_ROUND}: round index must be an integer, got "
                           f"{round_index!r}")
        if int(round_index) < self._round:
            return False, (f"{Refusal.STALE_ROUND}: upload for round {round_index} but the "
                           f"server is in round {self._round}")
        if int(round_index) > self._round:
            return False, (f"{Refusal.FUTURE_ROUND}: upload for round {round_index} but the "
                           f"server is in round {self._round}")
        if uav in self._uploads:
            return False, (f"{Refusal.DUPLICATE}: UAV {uav} already uploaded for round "
                           f"{self._round}")
        if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) \
                or num_samples <= 0:
            return False, (f"{Refusal.BAD_NUM_SAMPLES}: num_samples must be an integer > 0, "
                           f"got {num_samples!r}")
        if self.max_num_samples is not None and num_samples > self.max_num_samples:
            return False, (f"{Refusal.BAD_NUM_SAMPLES}: num_samples {num_samples} is more than "
                           f"the {self.max_num_samples} transitions a client collects in a "
                           "round")
        vector = np.asarray(params)
        if vector.ndim != 1 or vector.size != self.param_count:
            return False, (f"{Refusal.WRONG_LENGTH}: expected a flat vector of "
                           f"{self.param_count} parameters, got shape {vector.shape}")
        try:
            vector = vector.astype(np.float32)  # always a private copy
        except (TypeError, ValueError):
            return False, f"{Refusal.NON_FINITE}: parameters are not numeric"
        if not np.all(np.isfinite(vector)):
            bad = int(np.count_nonzero(~np.isfinite(vector)))
            return False, f"{Refusal.NON_FINITE}: {bad} parameters are NaN or Inf"
        expected = param_checksum(vector)
        if not isinstance(checksum, str) or checksum.lower() != expected:
            return False, (f"{Refusal.BAD_CHECKSUM}: checksum {checksum!r} does not match the "
                           f"parameters (SHA-256 of float32 LE bytes is {expected})")
        self._uploads[uav] = (int(num_samples), _readonly(vector), expected)
        self._bytes_up += model_copy_bytes(self.param_count)
        if uav not in self._offered:
            # It trained on theta^(r), so it was sent a copy: by a server process that died
            # before checkpointing this round (a restart restores the last closed round).
            self._bytes_down += model_copy_bytes(self.param_count)
            self._offered.add(uav)
        return True, ACCEPTED

    def deadline_passed(self, now_s: float) -> bool:
        return float(now_s) - self._opened_at >= self.round_deadline_s

    def ready_to_close(self, now_s: float | None = None) -> bool:
        """All expected clients uploaded, or the deadline passed with >= min_clients uploads."""
        if len(self._uploads) == len(self._expected):
            return True
        if now_s is None:
            return False
        return self.deadline_passed(now_s) and len(self._uploads) >= self.min_clients

    def close_round(self, now_s: float | None = None) -> RoundResult:
        """Aggregate the accepted uploads into theta^(r+1), feed the schedule, advance r.

        ``now_s`` is needed only to close at the deadline without every client; it also
        becomes the opening time of the next round.
        """
        if not self.ready_to_close(now_s):
            raise RoundError(
                f"round {self._round} cannot close yet: {len(self._uploads)} of "
                f"{len(self._expected)} uploads (missing {list(self.missing_clients)}); it "
                f"closes when all upload, or {self.round_deadline_s} s after opening with at "
                f"least {self.min_clients}")
        participants = tuple(sorted(self._uploads))  # id order: arrival order must not matter
        counts = np.array([self._uploads[c][0] for c in participants], dtype=np.int64)
        stacked = np.stack([self._uploads[c][1] for c in participants])
        new_params = self._aggregate(stacked, counts, self._params, self.aggregation_options)
        mu_used = self.mu_global
        self.schedule.observe_round(stacked, counts)
        result = RoundResult(
            round_index=self._round, global_params=_readonly(new_params),
            checksum=param_checksum(new_params), participants=participants,
            missing=self.missing_clients, num_samples=tuple(int(n) for n in counts),
            mu_global=mu_used, next_mu_global=float(self.schedule.mu_global(self._round + 1)),
            bytes_down=self._bytes_down, bytes_up=self._bytes_up,
            partial=len(participants) < len(self._expected), opened_at_s=self._opened_at,
            closed_at_s=None if now_s is None else float(now_s))
        self.total_bytes_down += self._bytes_down
        self.total_bytes_up += self._bytes_up
        self._params = result.global_params
        self._checksum = result.checksum
        self._round += 1
        self._uploads = {}
        self._bytes_down = 0
        self._offered = set()
        self._bytes_up = 0
        if now_s is not None:
            self._opened_at = float(now_s)
        return result

    # ---- checkpointing (between rounds only) ----------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        if self._uploads:
            raise RoundError("cannot snapshot a round with pending uploads; checkpoint "
                             "between rounds")
        return {"round_index": self._round, "global_params": np.array(self._params),
                "total_bytes_down": self.total_bytes_down,
                "total_bytes_up": self.total_bytes_up,
                "bytes_down_open_round": self._bytes_down,
                "schedule": self.schedule.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        params = np.array(state["global_params"], dtype=np.float32).reshape(-1)
        if params.size != self.param_count:
            raise RoundError(f"checkpoint holds {params.size} parameters, this run has "
                             f"{self.param_count}")
        self.schedule.load_state_dict(state["schedule"])
        self._params = _readonly(params)
        self._checksum = param_checksum(params)
        self._round = int(state["round_index"])
        self.total_bytes_down = int(state["total_bytes_down"])
        self.total_bytes_up = int(state["total_bytes_up"])
        self._bytes_down = int(state.get("bytes_down_open_round", 0))
        self._bytes_up = 0
        self._uploads = {}
