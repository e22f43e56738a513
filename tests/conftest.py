"""Shared test set-up: the ROS-free cores import from the workspace sources, one torch thread."""
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for pkg in ("feddpr_sim", "feddpr_agents", "feddpr_server"):
    path = str(REPO / "ros2_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

os.environ.setdefault("OMP_NUM_THREADS", "1")
try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # the workspace tests run without torch
    pass
