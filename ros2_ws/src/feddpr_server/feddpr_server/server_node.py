"""The federated server node: a thin ROS adapter around ``FederatedRun`` and ``RoundState``.

Services (relative names; the node lives in ``/feddpr`` by default):
  get_global_model   feddpr_msgs/GetGlobalModel   one chunk of theta_global(r) and mu_global(r)
  upload_update      feddpr_msgs/UploadUpdate     one chunk of (n_j, theta_j); the last chunk
                                                  goes through RoundState.submit's validation
Topics:
  publishes  round_status     feddpr_msgs/RoundStatus        reliable, transient-local, depth 1
             evaluation       feddpr_msgs/EvaluationMetrics  reliable, transient-local, depth 10
  subscribes episode_metrics  feddpr_msgs/EpisodeMetrics     (from the sim: training curve)

A round closes when every client uploaded and the sim reported the round's episodes, or at
``fl.round_deadline_s`` with at least ``fl.min_clients`` uploads (partial, logged). After every
aggregation the run directory gets the same files as the in-process trainer (metrics CSV,
summary, checkpoint written atomically), so a server killed at any moment and restarted
resumes at the last completed round with the same global model. When training is complete
the server stays up, idle and quiet, holding the final round_status (finished: true) and
answering every call with "finished"; the sim and the agents exit 0 on that, and ros2
launch (feddpr_server's train.launch.py) then stops the server.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from rclpy.node import Node

from feddpr_msgs.msg import EpisodeMetrics, EvaluationMetrics, ModelParameters, RoundStatus
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_core import qos
from feddpr_core.config import ConfigError, config_json
from feddpr_core.hashing import config_hash
from feddpr_core.ros_params import (NodeParameters, at_least, declare_experiment_parameters,
                                    declare_run_id, end_run_on_write_error, run_node)

from feddpr_core.model_chunks import DEFAULT_CHUNK_SIZE, ChunkAssembler, num_chunks
from feddpr_core.model_transfer import chunk_message

from feddpr_core.credentials import CredentialError, load_keyring
from feddpr_core.uav_ids import fleet_uav_ids

from .authentication import UploadAuthenticator
from .checkpoint import CheckpointError, load_model
from .metrics import append_round_timing
from .trainer import FederatedRun, TrainingError, default_run_dir

DEFAULT_NAMESPACE = "feddpr"


class ServerNode(Node):
    def __init__(self, **kwargs):
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("fl_server", **kwargs)
        self.cfg = declare_experiment_parameters(self, sections=("env", "ppo", "fl", "method"))
        params = NodeParameters(self)
        # "" (the default): $ROS_HOME/feddpr/runs/graph, not the caller's working directory
        out_dir = params.declare("out_dir", "", "run directory: metrics, summary, checkpoint "
                                 "('' = $ROS_HOME/feddpr/runs/graph)") or str(default_run_dir())
        resume = bool(params.declare("resume", True, "continue the run in out_dir from its "
                                     "last checkpoint (false: start over)"))
        self.chunk_size = int(params.declare(
            "chunk_size", DEFAULT_CHUNK_SIZE, "floats per model chunk on the services",
            at_least(1), constraint=">= 1"))
        keyring = params.declare("keyring", "", "server keyring of per-UAV upload keys "
                                 "(scripts/feddpr keys); '' = uploads need no signature")
        keys = load_keyring(keyring) if keyring else None     # CredentialError: exit 2
        run_id = declare_run_id(params, server=True)
        initial_model = params.declare(
            "initial_model", "", "theta^(0) from this model file (models/global.npz of a run "
            "with the same model configuration); '' = the configuration's initialisation")
        if initial_model and not Path(initial_model).is_file():
            raise ConfigError(f"invalid parameter 'initial_model': no model file {initial_model}")
        initial = load_model(initial_model)[0] if initial_model else None  # CheckpointError
        self.get_logger().info(f"run directory: {Path(out_dir).resolve()}")

        self.run = FederatedRun(self.cfg, Path(out_dir), progress=None, initial_params=initial)
        self.rounds = self.run.rounds
        self.num_uavs = self.cfg.env.num_uavs
        self.episodes_per_round = (self.cfg.fl.local_iterations
                                   * self.cfg.ppo.episodes_per_iteration)
        self.assemblers = {uav: ChunkAssembler(self.rounds.param_count)
                           for uav in fleet_uav_ids(self.num_uavs)}
        self.uploaded_params: dict[int, np.ndarray] = {}
        self.refusals_seen: set[tuple[int, int, str]] = set()
        self.episode_metrics: dict[int, SimpleNamespace] = {}
        self.current_eval = None
        self.round_opened_wall = time.monotonic()
        self.write_failed = False

        self.config_json = config_json(self.cfg)
        self.config_hash = config_hash(self.cfg)
        self.status_pub = self.create_publisher(RoundStatus, "round_status", qos.ROUND_STATUS)
        self.eval_pub = self.create_publisher(EvaluationMetrics, "evaluation", qos.EVALUATION)
        self.create_subscription(EpisodeMetrics, "episode_metrics", self.on_episode_metrics,
                                 qos.EPISODE_METRICS)
        self.create_service(GetGlobalModel, "get_global_model", self.on_get_global_model,
                            qos_profile=qos.SERVICES)
        self.create_service(UploadUpdate, "upload_update", self.on_upload,
                            qos_profile=qos.SERVICES)

        finished = self.run.begin(resume)
        self.finished = finished is not None or self.run.next_round >= self.cfg.fl.rounds
        run_id = self.run.paths.run_identity(keep=resume, given=run_id)
        self.auth = UploadAuthenticator(run_id, keys)
        self.get_logger().info(f"run id {self.auth.run_id}; uploads "
                               f"{'must be signed' if self.auth.signed else 'unsigned'}")
        if finished is None and self.finished:
            finished = self.run.finish()
        if self.finished:
            self.get_logger().info(f"run in {out_dir} is complete "
                                   f"(final model {finished['final_model_sha256'][:12]})")
            self.publish_status(None, finished=True)
        else:
            if self.run.next_round:
                self.get_logger().info(f"resumed {out_dir} at round {self.run.next_round}")
            self.open_round()
            self.publish_status(None)   # every node checks its configuration against this
        self.create_timer(0.1, self.on_timer)   # deadlines; complete rounds close at once
        self.get_logger().info(
            f"{self.cfg.method.name}: {self.num_uavs} clients, {self.cfg.fl.rounds} rounds, "
            f"{self.rounds.param_count} parameters in chunks of {self.chunk_size}")

    # ------------------------------------------------------------------ rounds
    def open_round(self) -> None:
        r = self.run.next_round
        self.current_eval = self.run.evaluation_for(r)
        if self.current_eval is not None:
            self.publish_evaluation(r, self.current_eval)
        self.rounds.mark_opened(time.monotonic())
        self.round_opened_wall = time.monotonic()
        self.uploaded_params = {}

    def round_episodes(self, r: int) -> list[int]:
        first = r * self.episodes_per_round
        return list(range(first, first + self.episodes_per_round))

    def on_timer(self) -> None:
        self.try_close_round()

    def try_close_round(self) -> None:
        """Close the open round if it can be.

        Called from the timer (deadlines) and as soon as its last upload or episode report
        arrives, so the next round's model is ready when the agents ask for it.
        """
        if self.finished or self.write_failed:
            return
        now = time.monotonic()
        r = self.run.next_round
        have_episodes = all(e in self.episode_metrics for e in self.round_episodes(r))
        deadline = self.rounds.deadline_passed(now)
        if not self.rounds.ready_to_close(now if deadline else None):
            return
        if not have_episodes and not deadline:
            return  # the sim's report of the round's last episode is still on its way
        missing = self.rounds.missing_clients
        if missing:
            self.get_logger().warning(
                f"round {r} closes at its deadline without UAVs {list(missing)} "
                f"({len(self.rounds.uploaded_clients)} of {self.num_uavs} uploaded)")
        result = self.rounds.close_round(now if missing else None)
        episodes = [self.episode_metrics[e] for e in self.round_episodes(r)
                    if e in self.episode_metrics]
        train = (FederatedRun.train_metrics(episodes) if episodes
                 else {"ee": float("nan"), "aoi": float("nan"), "reward": float("nan")})
        local = np.stack([self.uploaded_params.get(u, result.global_params)
                          for u in fleet_uav_ids(self.num_uavs)])   # (J, P), UAV j in row j-1
        try:
            self.run.record_round(r, result, train, self.current_eval, local)
        except OSError as exc:
            return self.stop_on_write_error(exc)
        duration = now - self.round_opened_wall
        try:
            append_round_timing(self.run.paths.round_timing, r, time.time(), duration,
                                result.participants)
        except OSError as exc:
            return self.stop_on_write_error(exc)
        self.get_logger().info(
            f"round {r + 1}/{self.cfg.fl.rounds} aggregated from UAVs "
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
            self.publish_evaluation(self.cfg.fl.rounds, summary["final_eval"])
            self.finished = True
            self.publish_status(result, train=train, duration=duration, finished=True)
            self.get_logger().info(f"training complete: final model "
                                   f"{summary['final_model_sha256']}")
            return
        self.publish_status(result, train=train, duration=duration)
        self.open_round()

    def stop_on_write_error(self, exc: OSError) -> None:
        """Stop with exit 1 (a full disk, a read-only run directory): resumable as it was."""
        self.write_failed = True   # close nothing more; the sim and agents wait for a restart
        end_run_on_write_error(self, f"the run's files in {self.run.paths.root}", exc)

    # ------------------------------------------------------------------ services
    def client_of_run(self, uav_id: int) -> int | None:
        """Return ``uav_id`` if that UAV is a client of this run, else None."""
        return int(uav_id) if int(uav_id) in self.rounds.expected_clients else None

    def config_mismatch(self, request) -> str:
        """Return why a request made under another configuration is refused ('' if it is not).

        A request without a config_hash (one made by hand) is not checked.
        """
        if not request.config_hash or request.config_hash == self.config_hash:
            return ""
        return (f"config_mismatch: the server runs configuration {self.config_hash[:12]}, "
                f"UAV {request.uav_id} {request.config_hash[:12]} (round_status.config has "
                "the server's)")

    def unknown_uav(self, uav_id: int) -> str:
        return f"unknown_uav: UAV {uav_id} is not a client of this run (1..{self.num_uavs})"

    def record_refusal(self, request, reason: str) -> None:
        """Log a refused upload and keep it for summary.json (1-based, as in process).

        Each (round, UAV, reason code) is kept once: a sender repeating itself, chunk after
        chunk, neither floods the log nor grows the summary.
        """
        code = reason.split(":", 1)[0]
        seen = (int(request.round), int(request.uav_id), code)
        if seen in self.refusals_seen:
            return
        self.refusals_seen.add(seen)
        self.get_logger().warning(f"refused upload of UAV {request.uav_id}: {reason}")
        self.run.refused.append({"round": seen[0], "uav": seen[1], "reason": reason})

    def on_get_global_model(self, request, response):
        response.run_id = self.auth.run_id
        response.total_rounds, response.config_hash = self.cfg.fl.rounds, self.config_hash
        response.round = self.rounds.round_index
        response.mu_global = float(self.rounds.mu_global)
        uav = self.client_of_run(request.uav_id)
        if uav is None:
            response.available, response.reason = False, self.unknown_uav(request.uav_id)
            return response
        mismatch = self.config_mismatch(request)
        if mismatch:
            response.available, response.reason = False, mismatch
            return response
        if self.finished:
            response.available = False
            response.reason = "finished: training is over"
            return response
        response.holds_upload = uav in self.rounds.uploaded_clients
        if self.rounds.round_index < request.min_round:
            response.available = False
            response.reason = (f"waiting: round {self.rounds.round_index} is still open, "
                               f"round {request.min_round} not yet")
            return response
        try:
            if request.chunk_index == 0:
                self.rounds.offer_global(uav)   # one model copy down per client and round
            params = self.rounds.global_params
            if request.shared_copy:
                # The agent process holds this model already (for another of its UAVs): the
                # checksum lets it check that, no data travels.
                response.model = ModelParameters(num_parameters=int(params.size),
                                                 num_chunks=num_chunks(params.size,
                                                                       self.chunk_size),
                                                 checksum=self.rounds.global_checksum)
                response.available, response.reason = True, "ok"
                return response
            response.model = chunk_message(params, request.chunk_index, self.chunk_size,
                                           self.rounds.global_checksum, self.run.layout)
        except ValueError as exc:
            response.available, response.reason = False, f"bad_chunk: {exc}"
            return response
        response.available, response.reason = True, "ok"
        return response

    def on_upload(self, request, response):
        response.complete, response.run_id = False, self.auth.run_id
        uav = self.client_of_run(request.uav_id)
        if uav is None:
            response.accepted, response.reason = False, self.unknown_uav(request.uav_id)
            return response
        if self.finished:
            response.accepted, response.reason = False, "finished: training is over"
            return response
        if request.round != self.rounds.round_index:
            # Refuse early: no point assembling chunks of a round that cannot be accepted.
            kind = "stale_round" if request.round < self.rounds.round_index else "future_round"
            response.accepted = False
            response.reason = (f"{kind}: upload for round {request.round} but the server is in "
                               f"round {self.rounds.round_index}")
            return response
        refusal = self.config_mismatch(request)
        if refusal:
            self.record_refusal(request, refusal)
            response.accepted, response.reason = False, refusal
            return response
        refusal = self.auth.refusal(request.uav_id, request.run_id, request.round,
                                    request.num_samples, request.model.checksum,
                                    request.signature)
        if refusal:
            self.record_refusal(request, refusal)
            response.accepted, response.reason = False, refusal
            return response
        if self.rounds.held_checksum(uav) == request.model.checksum:
            # a resend after its reply was lost (a lossy link, a second server answering
            # first): the upload is held already, so say so again
            response.accepted, response.complete, response.reason = True, True, "ok: held"
            return response
        vector, error = self.assemblers[uav].add(request.model, key=request.round,
                                                 verify_checksum=False)
        if error:
            response.accepted, response.reason = False, error
            return response
        if vector is None:
            response.accepted = True
            response.reason = (f"chunk {request.model.chunk_index + 1} "
                               f"of {request.model.num_chunks}")
            return response
        accepted, reason = self.rounds.submit(uav, int(request.round), int(request.num_samples),
                                              vector, request.model.checksum)
        if accepted:
            self.uploaded_params[uav] = vector
        else:
            self.record_refusal(request, reason)
        response.accepted, response.reason, response.complete = accepted, reason, accepted
        if accepted:
            self.try_close_round()
        return response

    def on_episode_metrics(self, msg: EpisodeMetrics) -> None:
        self.episode_metrics[int(msg.episode)] = SimpleNamespace(
            energy_efficiency_kbits_per_j=msg.energy_efficiency, avg_aoi_s=msg.average_aoi,
            avg_aoi_all_s=msg.average_aoi_all, cumulative_reward=msg.cumulative_reward)
        self.try_close_round()

    # ------------------------------------------------------------------ publishing
    def publish_status(self, result, train=None, duration=0.0, finished=False) -> None:
        rounds = self.rounds
        msg = RoundStatus(round=rounds.round_index, total_rounds=self.cfg.fl.rounds,
                          method=self.cfg.method.name, mu_global=float(rounds.mu_global),
                          num_expected=self.num_uavs, finished=finished,
                          bytes_total=int(rounds.total_bytes_down + rounds.total_bytes_up),
                          round_duration=float(duration),
                          global_model_checksum=rounds.global_checksum,
                          config=self.config_json, run_id=self.auth.run_id)
        msg.header.stamp = self.get_clock().now().to_msg()
        if result is not None:
            msg.participants = list(result.participants)
            msg.partial = bool(result.partial)
            msg.bytes_down, msg.bytes_up = int(result.bytes_down), int(result.bytes_up)
        if train is not None:
            msg.train_energy_efficiency = float(train["ee"])
            msg.train_average_aoi = float(train["aoi"])
            msg.train_cumulative_reward = float(train["reward"])
        self.status_pub.publish(msg)

    def publish_evaluation(self, r: int, evaluation: dict) -> None:
        msg = EvaluationMetrics(round=r, method=self.cfg.method.name,
                                energy_efficiency=float(evaluation["ee"]),
                                average_aoi=float(evaluation["aoi"]),
                                average_aoi_all=float(evaluation["aoi_all"]),
                                cumulative_reward=float(evaluation["reward"]),
                                uav_ids=list(range(1, self.num_uavs + 1)),
                                uav_energy_efficiency=[float(v) for v in evaluation["ee_per_uav"]],
                                uav_average_aoi=[float(v) for v in evaluation["aoi_per_uav"]],
                                uav_cumulative_reward=[float(v)
                                                       for v in evaluation["reward_per_uav"]])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.eval_pub.publish(msg)
        self.get_logger().info(f"evaluation of round {r}: EE {msg.energy_efficiency:.3f} Kbit/J, "
                               f"AoI {msg.average_aoi:.2f} s, reward {msg.cumulative_reward:.1f}")


def main(args=None) -> int:
    return run_node(ServerNode, "fl_server", args,
                    errors=(ConfigError, TrainingError, CredentialError, CheckpointError))


if __name__ == "__main__":
    sys.exit(main())
