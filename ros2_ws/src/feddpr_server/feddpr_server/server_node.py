"""The federated server node: a thin ROS adapter around ``ServerSession`` (session.py).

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
from pathlib import Path

from rclpy.node import Node

from feddpr_msgs.msg import EpisodeMetrics, EvaluationMetrics, ModelParameters, RoundStatus
from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
from feddpr_core import qos
from feddpr_core.config import ConfigError
from feddpr_core.credentials import CredentialError, load_keyring
from feddpr_core.model_chunks import DEFAULT_CHUNK_SIZE, num_chunks
from feddpr_core.model_transfer import chunk_message
from feddpr_core.ros_params import (NodeParameters, at_least, declare_experiment_parameters,
                                    declare_run_id, end_run_on_write_error, log_at, run_node)
from feddpr_core.uav_ids import fleet_uav_ids

from .checkpoint import CheckpointError, load_model
from .session import ServerSession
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

        run = FederatedRun(self.cfg, Path(out_dir), progress=None, initial_params=initial)
        self.session = ServerSession(self.cfg, run, self, chunk_size=self.chunk_size)
        self.rounds = run.rounds
        self.status_pub = self.create_publisher(RoundStatus, "round_status", qos.ROUND_STATUS)
        self.eval_pub = self.create_publisher(EvaluationMetrics, "evaluation", qos.EVALUATION)
        self.create_subscription(EpisodeMetrics, "episode_metrics", self.on_episode_metrics,
                                 qos.EPISODE_METRICS)
        self.create_service(GetGlobalModel, "get_global_model", self.on_get_global_model,
                            qos_profile=qos.SERVICES)
        self.create_service(UploadUpdate, "upload_update", self.on_upload,
                            qos_profile=qos.SERVICES)
        self.session.begin(resume, run_id, keys)
        self.create_timer(0.1, self.session.tick)   # deadlines; complete rounds close at once
        self.get_logger().info(
            f"{self.cfg.method.name}: {self.cfg.env.num_uavs} clients, {self.cfg.fl.rounds} "
            f"rounds, {self.rounds.param_count} parameters in chunks of {self.chunk_size}")

    # ------------------------------------------------------------------ ServerOutputs
    def log(self, level: str, text: str) -> None:
        log_at(self.get_logger(), level, text)

    def end_on_write_error(self, what: str, exc: OSError) -> None:
        end_run_on_write_error(self, what, exc)

    # ------------------------------------------------------------------ services
    def on_get_global_model(self, request, response):
        rounds = self.rounds
        response.run_id = self.session.auth.run_id
        response.total_rounds, response.config_hash = self.cfg.fl.rounds, self.session.config_hash
        response.round, response.mu_global = rounds.round_index, float(rounds.mu_global)
        reply = self.session.global_model(request.uav_id, request.config_hash, request.min_round,
                                          request.chunk_index, request.shared_copy)
        response.available, response.reason = reply.available, reply.reason
        response.holds_upload = reply.holds_upload
        params = rounds.global_params
        if reply.shared_copy:
            response.model = ModelParameters(num_parameters=int(params.size),
                                             num_chunks=num_chunks(params.size, self.chunk_size),
                                             checksum=rounds.global_checksum)
        elif reply.chunk_index is not None:
            response.model = chunk_message(params, reply.chunk_index, self.chunk_size,
                                           rounds.global_checksum, self.session.run.layout)
        return response

    def on_upload(self, request, response):
        reply = self.session.upload(request.uav_id, request.round, request.num_samples,
                                    request.run_id, request.signature, request.config_hash,
                                    request.model)
        response.run_id = self.session.auth.run_id
        response.accepted, response.complete = reply.accepted, reply.complete
        response.reason = reply.reason
        return response

    def on_episode_metrics(self, msg: EpisodeMetrics) -> None:
        self.session.take_episode_metrics(msg.episode, msg.energy_efficiency, msg.average_aoi,
                                          msg.average_aoi_all, msg.cumulative_reward)

    # ------------------------------------------------------------------ publishing
    def publish_status(self, result, train, duration_s: float, finished: bool) -> None:
        rounds = self.rounds
        msg = RoundStatus(round=rounds.round_index, total_rounds=self.cfg.fl.rounds,
                          method=self.cfg.method.name, mu_global=float(rounds.mu_global),
                          num_expected=self.cfg.env.num_uavs, finished=finished,
                          bytes_total=int(rounds.total_bytes_down + rounds.total_bytes_up),
                          round_duration=float(duration_s),
                          global_model_checksum=rounds.global_checksum,
                          config=self.session.config_json, run_id=self.session.auth.run_id)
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

    def publish_evaluation(self, r: int, evaluation) -> None:
        msg = EvaluationMetrics(round=r, method=self.cfg.method.name,
                                energy_efficiency=float(evaluation["ee"]),
                                average_aoi=float(evaluation["aoi"]),
                                average_aoi_all=float(evaluation["aoi_all"]),
                                cumulative_reward=float(evaluation["reward"]),
                                uav_ids=list(fleet_uav_ids(self.cfg.env.num_uavs)),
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
