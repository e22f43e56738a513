"""The workspace's Python packages, found as colcon finds them: each ``ros2_ws/src/*/setup.py``."""
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "ros2_ws" / "src"
PYTHON_PACKAGES = tuple(sorted(path.parent.name for path in SRC.glob("*/setup.py")))
