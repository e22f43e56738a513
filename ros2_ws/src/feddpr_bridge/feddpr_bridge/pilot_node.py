"""The pilot node: a trained model flying the fleet, inference only.

It reads every UAV's observation from the sim's ``fleet_observation`` (in ``twin`` or
``realtime`` mode) and answers each step with ``uav_<j>/action`` per UAV, computed by
``feddpr_agents.evaluation.Pilot`` (the policy's output through the training configuration's
action adapter: velocity commands, the obstacle shield). In twin mode the bridges take these
actions to the vehicles. The configuration is the model's own: ``config.yaml`` of its run
directory, unless ``config_file`` names another.

    ros2 run feddpr_bridge pilot_node --ros-args -p model:=RUN_DIR/models/global.npz
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from feddpr_msgs.msg import FleetObservation, UavAction
from rclpy.node import Node

from feddpr_agents.evaluation import Pilot
from feddpr_agents.networks import build_layout
from feddpr_server.checkpoint import CheckpointError, RunPaths, load_model
from feddpr_core.config import ConfigError, load_config
from feddpr_sim.observation import ObservationLayout
from feddpr_core.qos import COMMAND, LOCKSTEP_OBSERVATION
from feddpr_core.ros_params import NodeParameters, one_of, run_node


class PilotNode(Node):
    def __init__(self, **kwargs):
        kwargs.setdefault("namespace", "feddpr")
        super().__init__("pilot", **kwargs)
        params = NodeParameters(self)
        model = params.declare("model", "", "trained model (.npz, e.g. RUN_DIR/models/"
                               "global.npz) flying every UAV",
                               lambda v: None if v else "is required: -p model:=PATH")
        config_file = params.declare("config_file", "", "the model's configuration ('' = "
                                     "config.yaml of the model's run directory)")
        action = params.declare("action", "mean", "mean (deterministic, for vehicles) | "
                                "sample (the stochastic policy, as evaluated in training)",
                                one_of(["mean", "sample"]), constraint="mean | sample")
        path = Path(model)
        config = Path(config_file) if config_file else RunPaths.of_model(path).config
        try:
            self.cfg = load_config(config if config.exists() else None)
            params_vec, _ = load_model(path)
        except CheckpointError as exc:
            raise ConfigError(f"pilot: {exc}") from exc
        except OSError as exc:
            raise ConfigError(f"pilot: cannot read model {path}: {exc}") from exc
        if self.cfg.fl.learner != "ppo":
            raise ConfigError(f"pilot: {path} comes from a run with fl.learner "
                              f"{self.cfg.fl.learner!r}; the pilot flies PPO policies only "
                              "(a target critic flies with its agents, in training)")
        j = self.cfg.env.num_uavs
        layout = build_layout(ObservationLayout(self.cfg.env).obs_dim, self.cfg.ppo)
        if params_vec.shape != (layout.total_size,):
            raise ConfigError(f"pilot: model {path} has {params_vec.size} parameters, the "
                              f"configuration {config} needs {layout.total_size}")
        self.pilot = Pilot(self.cfg, layout, params_vec, j, action)
        self.obs_dim, self.episode = layout.obs_dim, None
        self.action_pubs = {uav: self.create_publisher(UavAction, f"uav_{uav}/action",
                                                       COMMAND)
                            for uav in range(1, j + 1)}
        self.create_subscription(FleetObservation, "fleet_observation", self.on_observation,
                                 LOCKSTEP_OBSERVATION)
        self.steps = 0
        self.get_logger().info(f"flying {j} UAVs with {path} ({action} actions, "
                               f"configuration {config if config.exists() else 'paper.yaml'})")

    def on_observation(self, msg: FleetObservation) -> None:
        if msg.done or msg.obs_dim != self.obs_dim:
            return
        ids = list(msg.uav_ids)
        if sorted(ids) != sorted(self.action_pubs):
            return
        if msg.episode != self.episode:
            self.episode = msg.episode
            self.pilot.reset(msg.episode)
        obs = np.asarray(msg.observation, dtype=np.float32).reshape(len(ids), self.obs_dim)
        order = np.argsort(ids)
        actions = np.empty((len(ids), 2))
        actions[order] = self.pilot.act(obs[order])
        stamp = self.get_clock().now().to_msg()
        for row, uav in enumerate(ids):
            out = UavAction(uav_id=uav, episode=msg.episode, step=msg.step,
                            acceleration=[float(a) for a in actions[row]])
            out.header.stamp, out.header.frame_id = stamp, msg.header.frame_id
            self.action_pubs[uav].publish(out)
        self.steps += 1


def main(args=None) -> int:
    return run_node(PilotNode, "pilot_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
