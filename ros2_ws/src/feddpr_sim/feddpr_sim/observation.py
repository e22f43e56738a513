"""The observation of one UAV: a fixed layout of normalized float32 features.

``ObservationLayout(env_cfg)`` names every field (offset, size, bounds) so that the world, the
Gymnasium space, the ROS node and docs/simulator.md agree on one definition. ``ObservationBuilder``
fills a (J, obs_dim) float32 array for the whole fleet in a handful of vectorized operations.

Fields, in order (N = env.num_ues, K = env.observed_obstacles):

=====================  ====  ==========================================  ============
field                  size  value                                       range
=====================  ====  ==========================================  ============
position               2     2 p / L - 1                                 [-1, 1]
velocity               2     v / V_max                                   [-1, 1]
hardware               3     A/0.5 - 1, R/50 - 1, a_max/5 - 1            [0, h_max]
time                   1     t / T (steps done)                          [0, 1]
ue_relative_position   2N    (q_n - p) / L, interleaved (dx_n, dy_n)     [-1, 1]
ue_aoi                 N     tau_n / (T dt)                              [0, 1]
ue_in_coverage         N     1 if ||q_n - p|| <= R_j else 0              {0, 1}
obstacles              3K    nearest K zones by edge distance:           [-1, 1] / [0, 1]
                             (c - p) / L (2), r / r_max (1); (0, 0, 0)
                             pads when fewer than K exist
=====================  ====  ==========================================  ============

h_max is the largest hardware feature of UAVs 1..J (at least 1), so every UAV of the fleet shares
one observation space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feddpr_core.config import EnvConfig

from .physics import (BASE_COVERAGE_RADIUS_M, BASE_MAX_ACCEL_MPS2, BASE_ROTOR_AREA_M2,
                      HardwareProfile, fleet_hardware)


@dataclass(frozen=True)
class ObservationField:
    name: str
    start: int
    size: int
    description: str

    @property
    def stop(self) -> int:
        return self.start + self.size

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


def hardware_features(hardware: HardwareProfile) -> np.ndarray:
    """(J, 3) relative excess of each hardware parameter over the base UAV of (1)-(3)."""
    return np.stack([np.asarray(hardware.rotor_area_m2) / BASE_ROTOR_AREA_M2 - 1.0,
                     np.asarray(hardware.coverage_radius_m) / BASE_COVERAGE_RADIUS_M - 1.0,
                     np.asarray(hardware.max_accel_mps2) / BASE_MAX_ACCEL_MPS2 - 1.0], axis=-1)


class ObservationLayout:
    """Offsets, sizes and bounds of the observation vector for one EnvConfig."""

    def __init__(self, env_cfg: EnvConfig) -> None:
        n, k = env_cfg.num_ues, env_cfg.observed_obstacles
        specs = [
            ("position", 2, "own position, 2 p / L - 1"),
            ("velocity", 2, "own velocity, v / V_max"),
            ("hardware", 3, "A/0.5 - 1, R_cov/50 - 1, a_max/5 - 1"),
            ("time", 1, "steps done / episode_steps"),
            ("ue_relative_position", 2 * n, "(q_n - p) / L, interleaved dx, dy per UE"),
            ("ue_aoi", n, "AoI / (episode_steps * step_s)"),
            ("ue_in_coverage", n, "1 if the UE is within the coverage radius"),
            ("obstacles", 3 * k, "nearest no-fly zones: (c - p) / L, r / r_max; zeros pad"),
        ]
        fields, offset = [], 0
        for name, size, description in specs:
            fields.append(ObservationField(name, offset, size, description))
            offset += size
        self.fields: tuple[ObservationField, ...] = tuple(fields)
        self.obs_dim: int = offset
        self.num_ues = n
        self.observed_obstacles = k

        low = np.full(offset, -1.0, dtype=np.float32)
        high = np.full(offset, 1.0, dtype=np.float32)
        fleet_max = hardware_features(fleet_hardware(env_cfg.num_uavs,
                                                     env_cfg.heterogeneity_alpha)).max(axis=0)
        hw = self["hardware"].slice
        low[hw] = 0.0
        high[hw] = np.maximum(1.0, fleet_max).astype(np.float32)
        for name in ("time", "ue_aoi", "ue_in_coverage"):
            low[self[name].slice] = 0.0
        low[self["obstacles"].start + 2:self["obstacles"].stop:3] = 0.0  # radii
        low.setflags(write=False)
        high.setflags(write=False)
        self.low, self.high = low, high

    def __getitem__(self, name: str) -> ObservationField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"no observation field {name!r}; fields: {[f.name for f in self.fields]}")


class ObservationBuilder:
    """Writes the observations of a fleet; the world calls ``build`` once per step.

    Positions arrive as complex numbers (x + iy), the world's internal representation, so the
    interleaved (dx, dy) UE features are a float view of the complex offsets. Features are
    assembled in a persistent float64 buffer (the hardware features are written once) and
    returned as a new float32 array.
    """

    def __init__(self, layout: ObservationLayout, env_cfg: EnvConfig,
                 hardware_feats: np.ndarray) -> None:
        self.layout = layout
        self.num_uavs = j = hardware_feats.shape[0]
        self._k = layout.observed_obstacles
        self._inv_map_m = 1.0 / env_cfg.map_size_m
        self._inv_speed_mps = 1.0 / env_cfg.max_speed_mps
        self._inv_aoi_s = 1.0 / (env_cfg.episode_steps * env_cfg.step_s)
        self._inv_radius_m = 1.0 / env_cfg.obstacle_radius_max_m
        self._inv_steps = 1.0 / env_cfg.episode_steps
        f = {field.name: field for field in layout.fields}
        self._buffer = np.zeros((j, layout.obs_dim))
        self._buffer[:, f["hardware"].slice] = hardware_feats
        view = self._buffer  # the per-field attributes below are views into it
        self._pos = view[:, f["position"].slice]
        self._vel = view[:, f["velocity"].slice]
        self._time = view[:, f["time"].start]
        self._rel = view[:, f["ue_relative_position"].slice]
        self._aoi = view[:, f["ue_aoi"].slice]
        self._cov = view[:, f["ue_in_coverage"].slice]
        slots = view[:, f["obstacles"].slice].reshape(j, self._k, 3)
        assert self._k == 0 or np.shares_memory(slots, self._buffer)
        self._obst_slots = slots
        self._obst_xy = slots[..., :2]
        self._obst_radius = slots[..., 2]
        self._row_offsets = None
        self._pad_mask = None
        self._offset_for = None  # the position array self._offset_c was computed from
        # 0-d constants: the same operands as the Python floats, without their conversion.
        self._c_pos_scale = np.array(2.0 * self._inv_map_m)
        self._c_one = np.array(1.0)
        self._c_inv_map = np.array(self._inv_map_m)
        self._c_inv_speed = np.array(self._inv_speed_mps)
        self._c_inv_aoi = np.array(self._inv_aoi_s)

    def set_obstacles(self, centers_m: np.ndarray, radii_m: np.ndarray) -> None:
        """Take a new set of padded no-fly zones (J, M, 2) and (J, M) (radius 0 = padding)."""
        j, m = radii_m.shape
        self._centers_c = centers_m.view(np.complex128)[..., 0].copy()
        self._offset_c = np.empty((j, m), dtype=np.complex128)
        self._offset_xy = self._offset_c.view(np.float64).reshape(j, m, 2)
        self._offset_for = None
        self._edge_m = np.empty((j, m))
        radius_feature = np.minimum(radii_m * self._inv_radius_m, 1.0)
        self._row_offsets = (np.arange(j) * m)[:, None]
        # The sort key adds -inf to the distance of a padded slot so that it comes last.
        self._sort_radii_m = np.where(radii_m > 0.0, radii_m, -np.inf)
        self._take = min(self._k, m)
        self._obst_slots[:, self._take:] = 0.0
        # Zero the features of padded slots only when some area has fewer than K zones.
        real = radii_m > 0.0
        needs_mask = int(real.sum(axis=1).min()) < self._k
        # Features of every zone, (J * M, 3): (c - p) / L (rewritten each build), r / r_max.
        # A padded slot's features are multiplied by 0 (as x * 0.0, sign included).
        self._features = np.zeros((j * m, 3))
        self._features_xy = self._features.reshape(j, m, 3)[..., :2]
        if needs_mask:
            self._pad_mask = real.astype(np.float64)[..., None]
            self._features[:, 2] = radius_feature.ravel() * self._pad_mask.ravel()
        else:
            self._pad_mask = None
            self._features[:, 2] = radius_feature.ravel()

    def obstacle_offsets_for(self, position_c: np.ndarray) -> np.ndarray | None:
        """Return the (J, M) complex ``centres - position_c`` of the last build, or None.

        Only if that build used this very position array; the caller may overwrite it (used
        once).
        """
        if self._offset_for is not position_c:
            return None
        self._offset_for = None
        return self._offset_c

    def build(self, *, position_c: np.ndarray, velocity_c: np.ndarray, step_index: int,
              ue_relative_c: np.ndarray, ue_aoi_s: np.ndarray,
              ue_in_coverage: np.ndarray) -> np.ndarray:
        """(J, obs_dim) float32, a new array owned by the caller."""
        j = self.num_uavs
        pos = self._pos
        np.multiply(position_c.view(np.float64).reshape(j, 2), self._c_pos_scale, out=pos)
        np.subtract(pos, self._c_one, out=pos)
        np.multiply(velocity_c.view(np.float64).reshape(j, 2), self._c_inv_speed,
                    out=self._vel)
        self._time[:] = step_index * self._inv_steps
        np.multiply(ue_relative_c.view(np.float64), self._c_inv_map, out=self._rel)
        np.multiply(ue_aoi_s, self._c_inv_aoi, out=self._aoi)
        np.copyto(self._cov, ue_in_coverage)
        if self._k:
            self._write_obstacles(position_c)
        return self._buffer.astype(np.float32)

    def _write_obstacles(self, position_c: np.ndarray) -> None:
        """Write the K no-fly zones nearest by edge distance: (c - p) / L, r / r_max; zeros pad."""
        offset_c = np.subtract(self._centers_c, position_c[:, None], out=self._offset_c)
        self._offset_for = position_c
        edge_m = np.abs(offset_c, out=self._edge_m)
        edge_m -= self._sort_radii_m             # padded slots: +inf, sorted last
        order = edge_m.argsort(axis=1, kind="stable")[:, :self._take]
        order += self._row_offsets               # flat indices into the (J * M) zones
        xy = np.multiply(self._offset_xy, self._c_inv_map, out=self._features_xy)
        if self._pad_mask is not None:
            xy *= self._pad_mask
        self._obst_slots[:, :self._take] = self._features.take(order, axis=0)
