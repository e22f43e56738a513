"""The federated clients of one agent process as a ROS-free state machine (``ClientSession``).

Per episode e (round r = e // (I * E)): at step 0 the session makes sure it holds
theta_global(r) (downloading it, in chunks, once the server has reached round r), then answers
every state with an action and feeds each reward to the trainer; when the episode is done it
runs the local update, and after the round's last episode it uploads (n_j, theta_j) of every
member. While a service call is in flight, incoming states queue up. A lost server is asked
again until it is back, the uploads a restarted server lost are sent again, and a session
started mid-round rejoins at the next episode start.

The members are trained as one batched ``LocalTrainer``: client j's numbers are bit-identical
to training it alone. Every member asks the server for its model (the server counts each
client's copy), but only the first member's request carries the data (``shared_copy``); every
member uploads its own model.

The session does no I/O of its own besides the clients' state files: its inputs are the
fleet's steps (``take_fleet_observation`` / ``accept_observation``, then ``process``), the
server's replies (``reply``, ``unreachable``, ``call_failed``), its round_status
(``take_round_status``) and the clock (``tick``); what it wants done comes back from
``take_effects`` as ``Answer``, ``Send``, ``Forget``, ``Log``, ``End`` and
``EndOnWriteError``, which agent_node.py performs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from feddpr_core.config import ExperimentConfig, server_config_refusal
from feddpr_core.credentials import upload_signature
from feddpr_core.hashing import OBSERVATION_SECTIONS, config_hash, param_checksum
from feddpr_core.model_chunks import ChunkAssembler
from feddpr_core.run_identity import RunFollower
from feddpr_core.uav_ids import row_of

from . import learners
from .client_state import ClientStateStore
from .model_guard import default_max_change, global_model_fault
from .retry import reply_deadline_s

# The configuration sections an agent uses (all of them), checked against the server's.
SECTIONS = ("env", "ppo", "fl", "method")
# How long a client refused for its configuration waits for the server's round_status, which
# names the keys that differ, before it ends with the bare refusal.
REFUSAL_WAIT_S = 5.0
MODEL_SERVICE, UPLOAD_SERVICE = "get_global_model", "upload_update"


@dataclass(eq=False)   # identity, not field equality: a call is one request in flight
class Call:
    """A service request the session wants made, and how it stands.

    ``fields`` are the request's fields. An upload call also names its ``upload``: the node
    sends chunk ``upload["chunk"]`` of ``upload["params"]`` as the request's model.
    """

    service: str                        # MODEL_SERVICE or UPLOAD_SERVICE
    fields: dict
    on_reply: Callable[[Any], None]
    what: str                           # "download" or "upload"
    upload: dict | None = None
    retry_at: float = 0.0
    sent_at: float | None = None        # None: not in flight (waiting for retry_at)
    attempts: int = 0                   # resends after a reply did not come in time


@dataclass(frozen=True)
class Answer:
    """Publish the members' actions (members × 2, normalised) for one step."""

    episode: int
    step: int
    actions: np.ndarray


@dataclass(frozen=True)
class Send:
    """Send ``call`` now; the node says ``unreachable(call)`` where the server is not there."""

    call: Call


@dataclass(frozen=True)
class Forget:
    """Stop waiting for ``call``'s reply (cancel it)."""

    call: Call


@dataclass(frozen=True)
class Log:
    level: str                          # "info", "warning" or "error"
    text: str


@dataclass(frozen=True)
class End:
    """End the process: ``code`` 0 once training is over, 2 when refused for a configuration."""

    text: str
    code: int = 0


@dataclass(frozen=True)
class EndOnWriteError:
    """End the process with exit 1: ``what`` could not be written."""

    what: str
    error: OSError


@dataclass
class SessionOptions:
    """The agent node's own parameters the session needs (agent_node.py declares them)."""

    run_id: str = ""                    # the run followed ('' = the first server heard)
    retry_s: float = 0.05
    call_timeout_s: float = 10.0
    max_model_change: float | None = None   # None: model_guard.default_max_change's
    state_dir: str = ""
    upload_keys: dict[int, bytes | None] = field(default_factory=dict)


class ClientSession:
    """The federated clients of UAVs ``uav_ids`` (1-based), from round to round."""

    def __init__(self, cfg: ExperimentConfig, uav_ids: list[int],
                 options: SessionOptions | None = None,
                 clock: Callable[[], float] = time.monotonic):
        options = options or SessionOptions()
        self.cfg, self.uav_ids, self.options, self.clock = cfg, list(uav_ids), options, clock
        self.label = f"UAVs {self.uav_ids}"
        self.state_store = (ClientStateStore(options.state_dir, self.uav_ids)
                            if options.state_dir else None)
        self.run = RunFollower(options.run_id)
        self.layout = learners.model_layout(cfg)
        self.trainer = learners.make_trainer(cfg, self.layout, [row_of(j) for j in self.uav_ids],
                                             cfg.fl.seed)
        # the target critic plans its own flight: it takes each step's exact state too
        self.wants_step_state = getattr(self.trainer, "wants_step_state", False)
        self.episodes_per_round = cfg.episodes_per_round
        self.episodes_per_update = learners.episodes_per_update(cfg)
        self.max_model_change = (default_max_change(cfg.fl.learner)
                                 if options.max_model_change is None
                                 else options.max_model_change)
        # One run, one configuration: the server refuses a model to a client configured
        # otherwise, and its round_status names the keys that differ.
        self.config_hash = config_hash(cfg)
        self.sim_config_hash = config_hash(cfg, OBSERVATION_SECTIONS)
        self.server_status: tuple[str, str] | None = None   # the last (run_id, config) heard
        self.said_sim_mismatch = False
        self.refused: tuple[str, float] | None = None   # refused for our configuration, unsaid
        self.last_handled = (-1, -1)
        self.rows_for: dict[tuple, np.ndarray | None] = {}   # uav_ids of a message -> our rows
        # (episode, step) -> (done, rewards (C,), observations (C, obs_dim), StepState or
        # None) of every member
        self.pending: dict[tuple[int, int], tuple] = {}
        self.model_round = -1          # round of the global model the trainer started from
        self.last_global: np.ndarray | None = None   # that model (model_guard's reference)
        self.refused_round = -1        # a round whose global model was refused: sat out
        self.recording = False         # this episode's transitions go to the trainer
        self.episodes_trained = 0      # episodes of the current round fed to the trainer
        self.uploads: dict[int, dict] = {}           # uav_id -> its upload still to send
        self.last_uploads: dict[int, dict] = {}      # kept until a later round's model arrives
        # Service calls wanted: the members' uploads go together (each its chunks in order),
        # so do the members' shared copies once the first member's model has arrived.
        self.calls: list[Call] = []
        self.finished = False
        self.download = ChunkAssembler(self.layout.total_size)
        self.wanted = {"round": 0, "chunk": 0}    # the first member's download, chunk by chunk
        self.downloaded: np.ndarray | None = None  # the process's one copy of theta_global(r)
        self.downloaded_from = (-1, "")           # its (round, checksum)
        self.mu_global = 0.0                      # its mu_global(r)
        self.copies_due: set[int] = set()         # members whose shared copy is still owed
        self.effects: list = []

    def take_effects(self) -> list:
        """Return what the session wants done since the last call, in order, and forget it."""
        effects, self.effects = self.effects, []
        return effects

    def log(self, level: str, text: str) -> None:
        self.effects.append(Log(level, text))

    def idle(self) -> bool:
        """Answer whether steps can be taken now: no service call pending, not finished."""
        return not self.calls and not self.finished

    def can_answer(self) -> bool:
        """Answer whether a step is queued and nothing (a service call) holds it back."""
        return bool(self.pending) and self.idle()

    # ------------------------------------------------------------------ steps
    def take_fleet_observation(self, run_id: str, sim_config_hash: str, key: tuple[int, int],
                               ids: tuple, done: bool, rewards: np.ndarray,
                               obs: np.ndarray, state=None) -> None:
        """One step from the sim's fleet_observation: ignored where another run's or sim's."""
        if self.run.contradicts(run_id):
            self.say_foreign(run_id, "fleet observations")
            return
        if sim_config_hash and sim_config_hash != self.sim_config_hash:
            if not self.said_sim_mismatch:
                self.said_sim_mismatch = True
                self.log("warning", f"ignoring fleet observations of a sim configured "
                         f"otherwise (env and fl {sim_config_hash[:12]}, ours "
                         f"{self.sim_config_hash[:12]})")
            return
        self.accept_observation(key, ids, done, rewards, obs, state)

    def accept_observation(self, key: tuple[int, int], ids: tuple, done: bool,
                           rewards: np.ndarray, obs: np.ndarray, state=None) -> None:
        """One step of the fleet, queued for process().

        Rewards (n,), observations (n, obs_dim) and the ``feddpr_sim.step_state.StepState``
        (or None) of UAVs ``ids``, from the topic or, composed with the sim, handed over
        directly.
        """
        if key <= self.last_handled:
            return  # a transient-local replay, or the topic's copy of a step handed over
        if ids not in self.rows_for:
            missing = sorted(set(self.uav_ids) - set(ids))
            if missing:
                self.log("warning", f"fleet observation without UAVs {missing}; ignored")
                return
            rows = np.array([ids.index(j) for j in self.uav_ids])
            # every UAV of the message, in order (one group for the fleet): no row selection
            self.rows_for[ids] = None if rows.tolist() == list(range(len(ids))) else rows
        rows = self.rows_for[ids]
        self.last_handled = key
        if rows is not None:
            obs, rewards = obs[rows], rewards[rows]
            state = None if state is None else state.rows(rows)
        self.pending[key] = (done, rewards, obs, state)

    def process(self) -> None:
        """Answer the queued steps in order, until one has to wait for a service call."""
        while self.pending and self.idle():
            key = min(self.pending)
            if not self.answer(key, *self.pending[key]):
                return
            del self.pending[key]

    def answer(self, key: tuple[int, int], done: bool, rewards: np.ndarray,
               obs: np.ndarray, state=None) -> bool:
        """Answer one step of every member; False when it has to wait for a service call."""
        episode, step = key
        target_round = episode // self.episodes_per_round
        if step == 0:
            if self.uploads:
                self.send_uploads()
                return False
            if self.model_round < target_round and self.refused_round != target_round:
                self.start_download(target_round)
                return False
            self.recording = self.model_round == target_round
        if self.recording and self.wants_step_state:
            self.take_step_state(state)
        if step > 0 and self.recording:
            self.trainer.observe(rewards, done)
        if done:
            if self.recording:
                self.finish_episode(episode)
            self.recording = False
            return True
        if self.recording:
            actions = self.trainer.act(obs)
        else:  # joined mid-episode, or sitting a round out: hold position until a round starts
            actions = np.zeros((len(self.uav_ids), 2), dtype=np.float32)
        self.effects.append(Answer(episode, step, actions))
        return True

    def take_step_state(self, state) -> None:
        if state is None:
            raise ValueError("this learner needs the step state (position ... areas) of "
                             "fleet_observation; the sim sent none")
        self.trainer.take_step_state(state)

    def finish_episode(self, episode: int) -> None:
        self.episodes_trained += 1
        if self.episodes_trained % self.episodes_per_update == 0:
            self.trainer.update()
        if episode % self.episodes_per_round != self.episodes_per_round - 1:
            return
        params, counts = self.trainer.local_params(), self.trainer.num_samples()
        if self.state_store is not None:   # nothing changes it before the next round
            if not self.save_state(self.model_round + 1):
                return
        for row, uav_id in enumerate(self.uav_ids):
            checksum, samples = param_checksum(params[row]), int(counts[row])
            key = self.options.upload_keys.get(uav_id)
            signature = "" if key is None else upload_signature(
                key, self.run.run_id, uav_id, self.model_round, samples, checksum)
            self.uploads[uav_id] = {"uav_id": uav_id, "round": self.model_round,
                                    "params": params[row], "chunk": 0,
                                    "checksum": checksum, "num_samples": samples,
                                    "run_id": self.run.run_id, "signature": signature}
        self.send_uploads()

    # ------------------------------------------------------------------ the server
    def say_foreign(self, run_id: str, what: str) -> None:
        line = self.run.refusal(run_id, what)
        if line:
            self.log("warning", line)

    def take_round_status(self, run_id: str, server_config: str) -> None:
        """Take the server's round_status: its run, and its configuration (dotted keys' JSON)."""
        if not self.run.follows(run_id):
            self.say_foreign(run_id, "round_status")
            return
        self.server_status = (run_id, server_config)
        if self.finished and self.refused is None:
            return
        refusal = server_config_refusal(self.cfg, server_config, SECTIONS)   # names the keys
        if refusal:
            self.stop(End(refusal, code=2))
            self.refused = None
        elif self.refused is not None:
            self.say_refusal()

    def refuse_configuration(self, reason: str) -> None:
        """Stop: the server refused our configuration; name the keys its round_status gives.

        The refusal can arrive before the server's round_status (which has the keys): it is
        then said when the status comes, or after REFUSAL_WAIT_S without it.
        """
        self.stop()
        self.refused = (reason, self.clock())
        if self.server_status is not None:
            self.take_round_status(*self.server_status)

    def say_refusal(self) -> None:
        reason, _ = self.refused
        self.refused = None
        self.effects.append(End(f"{self.label}: {reason}", code=2))

    def stop(self, end: End | EndOnWriteError | None = None) -> None:
        """Take no more steps, drop the download under way, and end the run with ``end``."""
        self.finished = True
        self.drop_calls("download")
        if end is not None:
            self.effects.append(end)

    def start_download(self, target_round: int) -> None:
        self.drop_calls("download")
        self.download.reset()
        self.downloaded = None
        self.downloaded_from = (-1, "")
        self.copies_due = set()
        self.wanted = {"round": target_round, "chunk": 0}
        self.request_model_chunk()

    def request_model_chunk(self, delay_s: float = 0.0) -> None:
        """Request the first member's download, one chunk at a time."""
        self.issue(MODEL_SERVICE, {"uav_id": self.uav_ids[0], "chunk_index": self.wanted["chunk"],
                                   "min_round": self.wanted["round"], "shared_copy": False,
                                   "config_hash": self.config_hash},
                   self.on_model_chunk, "download", delay_s)

    def request_shared_copy(self, uav_id: int, delay_s: float = 0.0) -> None:
        """Another member's copy: the server counts it and sends its checksum, no data."""
        self.issue(MODEL_SERVICE, {"uav_id": uav_id, "chunk_index": 0,
                                   "min_round": self.wanted["round"], "shared_copy": True,
                                   "config_hash": self.config_hash},
                   lambda response, uav_id=uav_id: self.on_shared_copy(uav_id, response),
                   "download", delay_s)

    def model_unavailable(self, uav_id: int, response) -> bool:
        """Handle a reply without a model (True) or say there is one (False)."""
        if not self.run.follows(response.run_id):
            # another run's server answered (a second server on the domain): ask again
            self.say_foreign(response.run_id, "model replies")
            self.ask_again(uav_id)
            return True
        if response.config_hash and response.config_hash != self.config_hash:
            # the server's own hash says it (its reply's reason is config_mismatch too)
            self.refuse_configuration(f"config_mismatch: the server runs configuration "
                                      f"{response.config_hash[:12]}, these UAVs "
                                      f"{self.config_hash[:12]}")
            return True
        if response.available:
            return False
        lost = self.last_uploads.get(uav_id)
        if response.reason.startswith("finished"):
            self.stop(End(f"{self.label}: the server says training is over"))
        elif lost is not None and response.round == lost["round"] and not response.holds_upload:
            # A restarted server lost the accepted uploads of its open round (it checkpoints
            # after aggregating): resend every member's; the download starts over after them.
            resend = {uid: {**up, "chunk": 0} for uid, up in self.last_uploads.items()
                      if up["round"] == response.round and uid not in self.uploads}
            self.log("warning", f"server lost the uploads of round {response.round}; sending "
                     f"UAVs {sorted(resend)}'s again")
            self.drop_calls("download")
            self.uploads.update(resend)
            self.send_uploads()
        else:
            self.ask_again(uav_id)  # the server is still in an earlier round (or restarting)
        return True

    def ask_again(self, uav_id: int) -> None:
        """Ask again for UAV ``uav_id``'s model after ``retry_s``: its chunk, or its copy."""
        if uav_id == self.uav_ids[0] and self.downloaded is None:
            self.request_model_chunk(delay_s=self.options.retry_s)
        else:
            self.request_shared_copy(uav_id, delay_s=self.options.retry_s)

    def on_model_chunk(self, response) -> None:
        if self.model_unavailable(self.uav_ids[0], response):
            return
        vector, error = self.download.add(response.model, key=(self.uav_ids[0], response.round))
        if error:
            self.log("warning", f"download of round {response.round}: {error}; retrying")
            self.start_download(self.wanted["round"])
            return
        if vector is None:
            self.wanted["chunk"] = response.model.chunk_index + 1
            self.request_model_chunk()
            return
        fault = global_model_fault(vector, self.last_global, self.max_model_change)
        if fault:
            # Trained from, it would give NaN actions or a wrecked policy: hover through the
            # round instead (the server closes it without us, at its deadline) and take the
            # next round's model.
            self.refused_round = int(response.round)
            self.log("error", f"{self.label}: global model of round {response.round} "
                     f"refused: {fault}; sitting the round out")
            self.process()
            return
        self.downloaded = vector.copy()
        self.downloaded_from = (int(response.round), response.model.checksum)
        self.mu_global = float(response.mu_global)
        self.copies_due = set(self.uav_ids[1:])
        for uav_id in self.uav_ids[1:]:
            self.request_shared_copy(uav_id)
        self.maybe_start_round()

    def on_shared_copy(self, uav_id: int, response) -> None:
        if self.model_unavailable(uav_id, response):
            return
        if (int(response.round), response.model.checksum) != self.downloaded_from:
            self.log("warning", "members were offered different global models; "
                     "downloading again")
            self.start_download(self.wanted["round"])
            return
        self.copies_due.discard(uav_id)
        self.maybe_start_round()

    def maybe_start_round(self) -> None:
        if self.copies_due or self.downloaded is None:
            return
        round_index = self.downloaded_from[0]
        if self.state_store is not None:
            saved = self.state_store.load(self.run.run_id, round_index)
            if saved is not None:       # a restart: go on from where this round started
                self.trainer.load_state_dict(saved)
            elif not self.save_state(round_index):
                return
        self.trainer.start_round(round_index, self.downloaded, self.mu_global)
        self.last_global = self.downloaded
        self.model_round = round_index
        self.episodes_trained = 0
        self.last_uploads = {}
        self.downloaded = None          # the trainer holds it now
        self.process()

    def save_state(self, round_index: int) -> bool:
        """Keep the clients' state for ``round_index``; on a full disk stop (exit 1)."""
        try:
            self.state_store.save(self.run.run_id, round_index, self.trainer.state_dict())
            return True
        except OSError as exc:
            self.stop(EndOnWriteError(f"the clients' state in {self.state_store.directory}",
                                      exc))
            return False

    def send_uploads(self) -> None:
        """Send every member's upload that is not under way, all at once."""
        under_way = {id(call.upload) for call in self.calls if call.upload is not None}
        for upload in self.uploads.values():
            if id(upload) not in under_way:
                self.send_upload_chunk(upload)

    def send_upload_chunk(self, upload: dict, delay_s: float = 0.0) -> None:
        self.issue(UPLOAD_SERVICE, {"uav_id": upload["uav_id"], "round": upload["round"],
                                    "num_samples": upload["num_samples"],
                                    "run_id": upload["run_id"],
                                    "signature": upload["signature"],
                                    "config_hash": self.config_hash},
                   lambda response, upload=upload: self.on_upload_reply(upload, response),
                   "upload", delay_s, upload=upload)

    def on_upload_reply(self, upload: dict, response) -> None:
        uav_id = upload["uav_id"]
        if self.uploads.get(uav_id) is not upload:
            return  # superseded (resent after a server restart)
        if self.run.contradicts(response.run_id):
            # another run's server answered first (its refusal is not ours): send again
            self.say_foreign(response.run_id, "upload replies")
            self.send_upload_chunk(upload, delay_s=self.options.retry_s)
            return
        if not response.accepted:
            # Refused for good (stale round, duplicate, ...): drop it, log why, carry on.
            self.log("warning", f"UAV {uav_id}'s upload of round {upload['round']} "
                     f"refused: {response.reason}")
            del self.uploads[uav_id]
        elif response.complete:
            self.last_uploads[uav_id] = self.uploads.pop(uav_id)
        else:
            upload["chunk"] += 1
            self.send_upload_chunk(upload)
            return
        if not self.calls:
            self.process()

    # ------------------------------------------------------------------ calls
    def issue(self, service: str, fields: dict, on_reply: Callable[[Any], None], what: str,
              delay_s: float = 0.0, upload: dict | None = None) -> None:
        """Want a service call made; now, or after ``delay_s`` (tick sends it)."""
        call = Call(service, fields, on_reply, what, upload, retry_at=self.clock() + delay_s)
        self.calls.append(call)
        if delay_s == 0.0:
            self.send(call)

    def send(self, call: Call) -> None:
        call.sent_at = self.clock()
        self.effects.append(Send(call))

    def drop_calls(self, what: str) -> None:
        """Forget the calls of one kind (their replies are ignored)."""
        for call in [c for c in self.calls if c.what == what]:
            self.calls.remove(call)
            if call.sent_at is not None:
                self.effects.append(Forget(call))

    def unreachable(self, call: Call) -> None:
        """Say that the node could not send ``call`` (no server): resend it after retry_s."""
        call.sent_at, call.retry_at = None, self.clock() + self.options.retry_s

    call_failed = unreachable   # the call raised: the same, send it again after retry_s

    def reply(self, call: Call, response) -> None:
        """Take the reply to ``call``; ignored where the call was dropped since."""
        if call not in self.calls:
            return
        self.calls.remove(call)
        call.on_reply(response)

    def tick(self) -> None:
        """Send the calls whose retry is due, and again those whose reply is late."""
        now = self.clock()
        if self.refused is not None and now - self.refused[1] > REFUSAL_WAIT_S:
            self.say_refusal()          # no round_status came to name the keys
        timeout_s = self.options.call_timeout_s
        for call in list(self.calls):
            if call.sent_at is None:
                if now >= call.retry_at:
                    self.send(call)
            elif now - call.sent_at > reply_deadline_s(timeout_s, call.attempts):
                # The server vanished mid-call, or its reply is slow: ask again, and give the
                # next reply more time (retry.py).
                waited = reply_deadline_s(timeout_s, call.attempts)
                call.attempts += 1
                self.log("warning", f"{call.what}: no reply in {waited:g} s; sending it again "
                         f"(attempt {call.attempts + 1}, waiting up to "
                         f"{reply_deadline_s(timeout_s, call.attempts):g} s)")
                self.effects.append(Forget(call))
                self.send(call)
