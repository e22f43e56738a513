#!/usr/bin/env python3
"""Service peer for scripts/bench.py: GetGlobalModel / UploadUpdate for a model of P floats.

It serves them chunked exactly as the server node does (feddpr_core.model_transfer), so
the bench can time one download + upload between two processes over DDS.

    python scripts/feddpr_bench_peer.py --params 47340 --namespace /feddpr_bench_1234
(domain and discovery range from the environment). Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--params", type=int, action="append", required=True,
                        help="model sizes to serve; service names get a _<P> suffix")
    parser.add_argument("--namespace", required=True)
    args = parser.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from feddpr_core.model_chunks import DEFAULT_CHUNK_SIZE, ChunkAssembler
    from feddpr_core.model_transfer import chunk_message
    from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
    from feddpr_core.hashing import param_checksum

    rclpy.init()
    node = rclpy.create_node("bench_peer", namespace=args.namespace)
    keep = []
    for p in args.params:
        params = np.random.default_rng(p).standard_normal(p).astype(np.float32)
        checksum = param_checksum(params)
        assembler = ChunkAssembler(p)

        def on_get(request, response, params=params, checksum=checksum):
            response.available, response.reason = True, "ok"
            response.model = chunk_message(params, request.chunk_index, DEFAULT_CHUNK_SIZE,
                                           checksum)
            return response

        def on_upload(request, response, assembler=assembler):
            vector, error = assembler.add(request.model, key=request.round,
                                          verify_checksum=False)
            response.accepted = not error
            response.complete = vector is not None
            response.reason = error or "ok"
            return response

        keep.append(node.create_service(GetGlobalModel, f"get_global_model_{p}", on_get))
        keep.append(node.create_service(UploadUpdate, f"upload_update_{p}", on_upload))

    stop = {"flag": False}

    def on_signal(*_):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("ready", flush=True)
    while not stop["flag"]:
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
