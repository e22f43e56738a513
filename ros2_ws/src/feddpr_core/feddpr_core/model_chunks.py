"""A model's flat float32 vector in chunks, and its reassembly (ROS-free).

Fast DDS's default shared-memory segment is 512 KB and the paper's model is ~489 KB, so a
model travels in chunks of at most ``chunk_size`` floats (default 65,536 = 256 KB) whatever its
size; an 8 MB model is 32 chunks. ``checksum`` (SHA-256 of the whole vector, little-endian
float32) is checked on arrival after reassembly. The message of a chunk is built in
model_transfer.py.
"""

from __future__ import annotations

import numpy as np

from feddpr_core.hashing import param_checksum

DEFAULT_CHUNK_SIZE = 65_536


def num_chunks(num_params: int, chunk_size: int) -> int:
    return max(1, -(-int(num_params) // int(chunk_size)))


def chunk_index_error(num_params: int, chunk_size: int, chunk_index: int) -> str:
    """Return why chunk ``chunk_index`` of a model cannot be sent ('' if it can)."""
    total = num_chunks(num_params, chunk_size)
    if 0 <= chunk_index < total:
        return ""
    return f"chunk {chunk_index} out of range: the model has {total} chunks"


class ChunkAssembler:
    """Collects the chunks of one vector; ``add`` returns (vector or None, error or "")."""

    def __init__(self, expected_size: int):
        self.expected_size = int(expected_size)
        self.reset()

    def reset(self) -> None:
        self.key = None
        self.buffer = None
        self.received: set[int] = set()

    def add(self, msg, key=None, verify_checksum: bool = True) -> tuple[np.ndarray | None, str]:
        """Add one chunk (a ``ModelParameters``); another (key, checksum) starts a new vector.

        The server passes verify_checksum=False: its round state machine checks (and
        refuses) the upload.
        """
        if msg.num_parameters != self.expected_size:
            return None, (f"wrong_length: model has {msg.num_parameters} parameters, expected "
                          f"{self.expected_size}")
        total = num_chunks(self.expected_size, max(len(msg.data), 1)) if msg.num_chunks == 0 \
            else msg.num_chunks
        identity = (key, msg.checksum, total)
        if self.key != identity:
            self.reset()
            self.key = identity
            self.buffer = np.zeros(self.expected_size, dtype=np.float32)
        data = np.asarray(msg.data, dtype=np.float32)
        start, end = int(msg.chunk_offset), int(msg.chunk_offset) + data.size
        if not 0 <= msg.chunk_index < total or end > self.expected_size or data.size == 0:
            self.reset()
            return None, (f"bad_chunk: chunk {msg.chunk_index}/{total} covers [{start}, {end}) "
                          f"of a {self.expected_size}-parameter model")
        self.buffer[start:end] = data
        self.received.add(int(msg.chunk_index))
        if len(self.received) < total:
            return None, ""
        vector, checksum = self.buffer, msg.checksum
        self.reset()
        if verify_checksum and param_checksum(vector) != checksum:
            return None, f"bad_checksum: reassembled model does not match checksum {checksum}"
        return vector, ""
