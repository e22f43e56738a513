"""UAV ids: 1-based wherever a UAV is named, its row in the fleet's arrays 0-based.

Topics and services (``uav_<j>``), messages (``uav_id``, ``participants``), the server's
rounds, the run's files (``models/uav<j>.npz``, the ``eval_<metric>_uav<j>`` columns and
``participants`` of ``metrics.csv``) and logs all name UAV j, j = 1..J. Arrays over the
fleet, shaped (J, ...), hold UAV j in row j - 1, and a client's random generator is seeded by
its row (``SeedSequence([fl.seed, row])``, so the numbers of committed runs are unchanged).
These two functions are the only conversions between the two.
"""

from __future__ import annotations


def fleet_uav_ids(num_uavs: int) -> range:
    """Return the ids of a fleet of ``num_uavs`` UAVs: 1..J."""
    return range(1, int(num_uavs) + 1)


def row_of(uav_id: int) -> int:
    """Return UAV ``uav_id``'s row in the fleet's arrays."""
    return int(uav_id) - 1


def uav_id_of(row: int) -> int:
    """Return the id of the UAV in row ``row`` of the fleet's arrays."""
    return int(row) + 1
