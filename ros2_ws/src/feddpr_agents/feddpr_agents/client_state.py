"""What a client carries from round to round, on disk, so a restarted agent goes on exactly.

``LocalTrainer.state_dict()`` (the KL beta, the method's state, each client's noise
generator) is everything a client keeps across rounds; the in-process trainer saves it in
its checkpoint. An agent node keeps it with ``ClientStateStore`` (``state_dir`` parameter):
one JSON file per run, group of UAVs and round, holding the state as it is at the start of
that round. A server resumed at round r and agents restarted with it then train round r
from the same state as the uninterrupted run did, and the run ends on the same hash.

Floats go through JSON exactly (Python writes the shortest repr that reads back the same
bits), and the generators' states are integers.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Sequence


class ClientStateStore:
    """The start-of-round states of the clients ``uav_ids`` (1-based) of one run."""

    def __init__(self, directory: str | Path, uav_ids: Sequence[int]):
        self.directory = Path(directory)
        ids = [int(j) for j in uav_ids]
        # short at any fleet size (a name has at most 255 bytes): a range, or a digest
        if ids == list(range(ids[0], ids[-1] + 1)):
            self.label = f"{ids[0]}-{ids[-1]}"
        else:
            self.label = "set" + hashlib.sha256(",".join(map(str, ids)).encode()).hexdigest()[:16]

    def path(self, run_id: str, round_index: int) -> Path:
        return self.directory / f"run_{run_id}_uav_{self.label}_round_{int(round_index)}.json"

    def load(self, run_id: str, round_index: int) -> dict[str, Any] | None:
        """Return the state saved for the start of ``round_index`` of this run, or None."""
        try:
            return json.loads(self.path(run_id, round_index).read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None

    def save(self, run_id: str, round_index: int, state: dict[str, Any]) -> None:
        """Write the state at the start of ``round_index`` atomically; drop older rounds."""
        self.directory.mkdir(parents=True, exist_ok=True)
        target = self.path(run_id, round_index)
        fd, temporary = tempfile.mkstemp(dir=self.directory, prefix=".state-")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(state, f)
            os.replace(temporary, target)
        except OSError:
            Path(temporary).unlink(missing_ok=True)    # a full disk: leave nothing half-made
            raise
        for older in self.directory.glob(f"run_{run_id}_uav_{self.label}_round_*.json"):
            if int(older.stem.rsplit("_", 1)[1]) < int(round_index) - 1:
                older.unlink(missing_ok=True)
