"""Poisoned clients, for testing the server's aggregation rules (ROS-free).

``Poisoning`` rewrites the uploads of chosen UAVs the way issue 21's probes did, after local
training and before the upload is signed off with its checksum (an attacker computes a valid
checksum). The in-process trainer applies it (``run_training(..., poisoning=...)``) so that
``scripts/feddpr robust`` can compare the rules of ``feddpr_server.aggregation`` on the same
attack.

- ``sign_flip``: the negated parameters, -theta_j.
- ``scale``: theta_j x 1000 (saturated policies, non-finite actions downstream).
- ``inflate_samples``: -theta_j with num_samples = 10^12, so that eq. (11) weights the
  attacker alone; ``RoundState`` refuses a count above what a client can collect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ATTACKS = ("sign_flip", "scale", "inflate_samples")
SCALE_FACTOR = 1000.0
INFLATED_SAMPLES = 10 ** 12


@dataclass(frozen=True)
class Poisoning:
    """``attack`` on the uploads of the UAVs ``uavs`` (their ids, 1-based)."""

    attack: str
    uavs: tuple[int, ...]

    def __post_init__(self) -> None:
        if self.attack not in ATTACKS:
            raise ValueError(f"unknown attack {self.attack!r}; known: {', '.join(ATTACKS)}")

    def apply(self, uav: int, params: np.ndarray, num_samples: int) -> tuple[np.ndarray, int]:
        """Return the (params, num_samples) UAV ``uav`` uploads."""
        if uav not in self.uavs:
            return params, num_samples
        if self.attack == "scale":
            return (params * np.float32(SCALE_FACTOR)).astype(np.float32), num_samples
        flipped = (-params).astype(np.float32)
        if self.attack == "inflate_samples":
            return flipped, INFLATED_SAMPLES
        return flipped, num_samples
