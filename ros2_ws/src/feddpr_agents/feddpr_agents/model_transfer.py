"""Model parameters over ROS: flat float32 vectors in ``ModelParameters`` chunks.

Fast DDS's default shared-memory segment is 512 KB and the paper's model is ~489 KB, so a
model travels in chunks of at most ``chunk_size`` floats (default 65,536 = 256 KB) whatever its
size; an 8 MB model is 32 chunks. ``checksum`` (SHA-256 of the whole vector, little-endian
float32) is checked on arrival after reassembly.
"""

from __future__ import annotations

import numpy as np

from feddpr_msgs.msg import ModelParameters
from feddpr_sim.ros_params import float_array
from feddpr_sim.hashing import param_checksum

DEFAULT_CHUNK_SIZE = 65_536


def num_chunks(num_params: int, chunk_size: int) -> int:
    return max(1, -(-int(num_params) // int(chunk_size)))


def chunk_message(params: np.ndarray, chunk_index: int, chunk_size: int, checksum: str,
                  layout=None) -> ModelParameters:
    """Chunk ``chunk_index`` of ``params`` (P,), with the layout on every chunk."""
    total = num_chunks(params.size, chunk_size)
    if not 0 <= chunk_index < total:
        raise ValueError(f"chunk {chunk_index} out of range: the model has {total} chunks")
    start = chunk_index * chunk_size
    msg = ModelParameters(num_parameters=int(params.size), chunk_index=chunk_index,
                          num_chunks=total, chunk_offset=start, checksum=checksum)
    # one block copy; assigning the ndarray converts float by float (~2 ms per transfer)
    msg.data = float_array(params[start:start + chunk_size], "f")
    if layout is not None:
        msg.tensor_names = list(layout.names)
        msg.tensor_ndims = [len(shape) for shape in layout.shapes]
        msg.tensor_shapes = [int(d) for shape in layout.shapes for d in shape]
    return msg


class ChunkAssembler:
    """Collects the chunks of one vector; ``add`` returns (vector or None, error or "")."""

    def __init__(self, expected_size: int):
        self.expected_size = int(expected_size)
        self.reset()

    def reset(self) -> None:
        self.key = None
        self.buffer = None
        self.received: set[int] = set()

    def add(self, msg: ModelParameters, key=None,
            verify_checksum: bool = True) -> tuple[np.ndarray | None, str]:
        """Add one chunk; chunks with another (key, checksum) start a new vector.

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
