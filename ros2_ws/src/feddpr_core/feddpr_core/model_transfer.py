"""Model parameters over ROS: a chunk of a flat float32 vector as a ``ModelParameters``.

How a model is cut into chunks and put back together is ROS-free: model_chunks.py.
"""

from __future__ import annotations

import numpy as np

from feddpr_msgs.msg import ModelParameters
from feddpr_core.ros_params import float_array

from .model_chunks import chunk_index_error, num_chunks


def chunk_message(params: np.ndarray, chunk_index: int, chunk_size: int, checksum: str,
                  layout=None) -> ModelParameters:
    """Chunk ``chunk_index`` of ``params`` (P,), with the layout on every chunk."""
    error = chunk_index_error(params.size, chunk_size, chunk_index)
    if error:
        raise ValueError(error)
    total = num_chunks(params.size, chunk_size)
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
