"""The sim node's messages, built from the world's state (SI units, REP 103 / REP 105 frames).

Every UAV flies its own L x L task area; the areas tile the world frame east, then north, so
RViz shows them side by side: ``area_origins`` is where each area's south-west corner sits.
The node decides when to publish and for whom (a message nobody subscribes to is never
built); this module only says what each message holds.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from feddpr_msgs.msg import AoiReport, EpisodeMetrics, TaskArea, UavState

from feddpr_core.config import ExperimentConfig
from feddpr_core.ros_params import float_array

from . import step_state as steps
from .world import FleetWorld


def uav_namespace(uav_id: int) -> str:
    return f"uav_{uav_id}"


def fill_step_state(msg, state: steps.StepState, uav_ids: list[int]) -> None:
    """Write a StepState into a FleetObservation's position ... areas fields (float64)."""
    msg.position = float_array(state.position_m, "d")
    msg.velocity = float_array(state.velocity_mps, "d")
    msg.energy = float_array(state.energy_j, "d")
    msg.data = float_array(state.data_kbit, "d")
    msg.areas = [TaskArea(uav_id=int(uav_id), ue_positions=float_array(area.ue_positions_m, "d"),
                          no_fly_centres=float_array(area.no_fly_centres_m, "d"),
                          no_fly_radii=float_array(area.no_fly_radii_m, "d"))
                 for uav_id, area in zip(uav_ids, state.areas)]


def read_step_state(msg) -> steps.StepState:
    """Return the StepState a FleetObservation carries (its rows in msg.uav_ids order)."""
    def points(values) -> np.ndarray:
        return np.frombuffer(values, dtype=np.float64).reshape(-1, 2)

    return steps.StepState(points(msg.position), points(msg.velocity),
                           np.frombuffer(msg.energy, dtype=np.float64),
                           np.frombuffer(msg.data, dtype=np.float64),
                           tuple(steps.TaskArea(points(a.ue_positions), points(a.no_fly_centres),
                                                np.frombuffer(a.no_fly_radii, dtype=np.float64))
                                 for a in msg.areas))


class FleetMessages:
    """The messages of ``world`` (a FleetWorld) for UAVs ``uav_ids``, in frame ``frame_id``."""

    def __init__(self, cfg: ExperimentConfig, world: FleetWorld, uav_ids: list[int],
                 frame_id: str, altitude_m: float):
        env = cfg.env
        self.cfg, self.world, self.uav_ids = cfg, world, list(uav_ids)
        self.frame_id, self.altitude_m = frame_id, float(altitude_m)
        columns = math.ceil(math.sqrt(env.num_uavs))
        self.area_origins = np.array([[(i % columns) * env.map_size_m,
                                       (i // columns) * env.map_size_m]
                                      for i in range(env.num_uavs)])
        self.horizon_s = env.episode_steps * env.step_s

    def uav_state(self, row: int, stamp, episode: int, active: np.ndarray,
                  reward: np.ndarray, obs: np.ndarray, info) -> UavState:
        """Return UAV ``row``'s state: the last step's ``info`` (None at reset) and its obs."""
        world, env = self.world, self.cfg.env
        hw = world.hardware
        state = UavState(uav_id=self.uav_ids[row], episode=episode, step=world.step_index,
                         done=world.done, active=bool(active[row]),
                         area_size=env.map_size_m,
                         rotor_area=float(hw.rotor_area_m2[row]),
                         coverage_radius=float(hw.coverage_radius_m[row]),
                         max_acceleration=float(hw.max_accel_mps2[row]),
                         reward=float(reward[row]))
        state.header.stamp, state.header.frame_id = stamp, self.frame_id
        ox, oy = self.area_origins[row]
        position, velocity = world.position_m, world.velocity_mps
        state.area_origin = Point(x=float(ox), y=float(oy), z=0.0)
        state.position = Point(x=float(ox + position[row, 0]), y=float(oy + position[row, 1]),
                               z=self.altitude_m)
        state.velocity.x, state.velocity.y = float(velocity[row, 0]), float(velocity[row, 1])
        if info is not None:
            state.energy = float(info.energy_j[row])
            state.power = state.energy / env.step_s
            state.data_processed = float(info.data_kb[row]) * 1000.0
            state.num_served = int(info.num_served[row])
            state.mean_aoi_served = float(info.aoi_served_mean_s[row])
            state.mean_aoi_all = float(info.aoi_all_mean_s[row])
            state.collision = bool(info.collision[row])
        state.observation = float_array(obs[row], "f")
        return state

    def odometry(self, state: UavState) -> Odometry:
        odom = Odometry()
        odom.header = state.header
        odom.child_frame_id = f"{uav_namespace(state.uav_id)}/base_link"
        odom.pose.pose.position = state.position
        odom.pose.pose.orientation.w = 1.0
        odom.twist.twist.linear = state.velocity  # REP 105: twist in the child frame;
        # the body does not rotate here (heading fixed to east), so the two coincide.
        return odom

    def aoi_report(self, row: int, state: UavState, info) -> AoiReport:
        world = self.world
        aoi = world.ue_aoi_s[row]
        served_now = (info.served_ue_mask[row] if info is not None
                      else np.zeros_like(aoi, dtype=bool))
        ox, oy = self.area_origins[row]
        report = AoiReport(uav_id=state.uav_id, episode=state.episode, step=state.step,
                           mean_aoi_served=state.mean_aoi_served,
                           mean_aoi_all=state.mean_aoi_all)
        report.header = state.header
        report.ue_positions = [Point(x=float(ox + p[0]), y=float(oy + p[1]), z=0.0)
                               for p in world.ue_positions_m[row]]
        report.aoi = aoi.astype(float).tolist()
        report.served = served_now.tolist()
        report.ever_served = world.ue_served_ever[row].tolist()
        return report

    def markers(self, row: int, state: UavState, report: AoiReport) -> MarkerArray:
        """Return the UAV, its coverage disc, its UEs (coloured by AoI) and the no-fly zones."""
        ns = uav_namespace(state.uav_id)
        out = MarkerArray()

        def marker(mid: int, kind: int, what: str) -> Marker:
            m = Marker(id=mid, type=kind, action=Marker.ADD, ns=f"{ns}/{what}")
            m.header = state.header
            m.pose.orientation.w = 1.0
            return m

        uav = marker(0, Marker.SPHERE, "uav")
        uav.pose.position = state.position
        uav.scale.x = uav.scale.y = uav.scale.z = 6.0
        uav.color = ColorRGBA(r=0.1, g=0.3, b=1.0, a=1.0)
        out.markers.append(uav)

        disc = marker(1, Marker.CYLINDER, "coverage")
        disc.pose.position = Point(x=state.position.x, y=state.position.y, z=0.5)
        disc.scale.x = disc.scale.y = 2.0 * state.coverage_radius
        disc.scale.z = 0.5
        disc.color = ColorRGBA(r=0.1, g=0.3, b=1.0, a=0.25)
        out.markers.append(disc)

        ues = marker(2, Marker.SPHERE_LIST, "ues")
        ues.scale.x = ues.scale.y = ues.scale.z = 3.0
        ues.points = report.ue_positions
        # Green when just served, red when as old as an episode.
        horizon_s = self.horizon_s
        ues.colors = [ColorRGBA(r=min(a / horizon_s, 1.0), g=1.0 - min(a / horizon_s, 1.0),
                                b=0.0, a=1.0) for a in report.aoi]
        out.markers.append(ues)

        centers, radii = self.world.obstacles(row)
        ox, oy = self.area_origins[row]
        for k, (center, radius) in enumerate(zip(centers, radii)):
            zone = marker(10 + k, Marker.CYLINDER, "no_fly_zones")
            zone.pose.position = Point(x=float(ox + center[0]), y=float(oy + center[1]),
                                       z=self.altitude_m / 2)
            zone.scale.x = zone.scale.y = 2.0 * float(radius)
            zone.scale.z = self.altitude_m
            zone.color = ColorRGBA(r=0.8, g=0.1, b=0.1, a=0.4)
            out.markers.append(zone)
        # Remove zones left over from an episode that had more of them.
        for k in range(len(radii), self.cfg.env.obstacles_max):
            stale = marker(10 + k, Marker.CYLINDER, "no_fly_zones")
            stale.action = Marker.DELETE
            out.markers.append(stale)
        return out

    def episode_metrics(self, episode: int, active: np.ndarray, stamp) -> EpisodeMetrics:
        """Return the episode's metrics (the paper's: EE in Kbits/J, AoI in s, reward)."""
        metrics = self.world.episode_metrics()
        fleet, per_uav = metrics.fleet, metrics.per_uav
        msg = EpisodeMetrics(episode=episode,
                             energy_efficiency=float(fleet.energy_efficiency_kbits_per_j),
                             average_aoi=float(fleet.avg_aoi_s),
                             average_aoi_all=float(fleet.avg_aoi_all_s),
                             cumulative_reward=float(fleet.cumulative_reward),
                             uav_ids=self.uav_ids, uav_active=active.tolist(),
                             uav_energy_efficiency=per_uav.energy_efficiency_kbits_per_j.tolist(),
                             uav_average_aoi=per_uav.avg_aoi_s.tolist(),
                             uav_cumulative_reward=per_uav.cumulative_reward.tolist(),
                             energy_j=float(fleet.total_energy_j),
                             data_kbit=8.0 * float(fleet.total_data_kb),
                             collisions=int(fleet.collisions),
                             uav_energy_j=per_uav.total_energy_j.tolist(),
                             uav_data_kbit=(8.0 * per_uav.total_data_kb).tolist(),
                             uav_collisions=per_uav.collisions.astype(int).tolist())
        msg.header.stamp, msg.header.frame_id = stamp, self.frame_id
        return msg
