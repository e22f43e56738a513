"""Shared test set-up: the ROS-free cores import from the workspace sources, one torch thread."""
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from workspace_packages import PYTHON_PACKAGES, SRC  # noqa: E402

for pkg in PYTHON_PACKAGES:
    path = str(SRC / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

os.environ.setdefault("OMP_NUM_THREADS", "1")
try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # the workspace tests run without torch
    pass

# DDS isolation for every test run: a domain of its own, discovery on loopback only.
# `scripts/feddpr test` sets ROS_DOMAIN_ID per run; plain `pytest` gets one from its PID.
# The run's pytest-xdist workers (gw0, gw1) run side by side, so each takes a domain of its
# own: the run's, and 100 above it (below it where that passes 232, the highest domain id).
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
if _WORKER != "gw0":
    _index = int(_WORKER.removeprefix("gw"))
    if _index > 1:
        raise RuntimeError(f"xdist worker {_WORKER}: the suite gives DDS domains to 2 workers "
                           "(-n 2) only")
    _run_domain = int(os.environ["ROS_DOMAIN_ID"])
    os.environ["ROS_DOMAIN_ID"] = str(_run_domain + 100 if _run_domain + 100 <= 232
                                      else _run_domain - 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
