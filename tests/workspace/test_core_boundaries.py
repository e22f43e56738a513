"""Every core module of every package imports without ROS: only the declared ROS layer uses it."""
import ast
import subprocess
import sys
from pathlib import Path

from workspace_packages import PYTHON_PACKAGES as PACKAGES, SRC

# The thin adapters, the ROS helpers they share (the launch files' SIGTERM route among them)
# and the message builders (the sim's, a model chunk's): the only modules allowed to use
# rclpy, launch or the generated interfaces.
ROS_LAYER = {"feddpr_sim.sim_node", "feddpr_sim.sim_messages", "feddpr_core.ros_params",
             "feddpr_core.launch_signals",
             "feddpr_core.lean_wait", "feddpr_core.qos", "feddpr_agents.agent_node",
             "feddpr_core.model_transfer", "feddpr_server.server_node",
             "feddpr_bridge.bridge_node", "feddpr_bridge.emulator_node",
             "feddpr_bridge.pilot_node"}
ROS_ROOTS = {"rclpy", "feddpr_msgs", "std_msgs", "geometry_msgs", "nav_msgs", "builtin_interfaces",
             "rcl_interfaces", "std_srvs", "launch"}


def modules():
    for package in PACKAGES:
        root = SRC / package
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            yield name, path


def imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_only_the_declared_ros_layer_imports_ros():
    using_ros = {name for name, path in modules() if imported_roots(path) & ROS_ROOTS}
    assert using_ros == ROS_LAYER


def test_every_core_module_imports_with_ros_absent():
    core = [name for name, _ in modules() if name not in ROS_LAYER]
    assert len(core) > 30                       # every package's modules, not a hand-picked few
    blocker = (
        "import sys, importlib.abc\n"
        f"ROOTS = {sorted(ROS_ROOTS)!r}\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ROOTS:\n"
        "            raise ImportError(f'{name} is blocked: a core module must not need ROS')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib\n"
        f"for name in {core!r}:\n"
        "    importlib.import_module(name)\n")
    path = ":".join(str(SRC / p) for p in PACKAGES)
    result = subprocess.run([sys.executable, "-c", blocker], capture_output=True, text=True,
                            env={"PYTHONPATH": path, "PATH": "/usr/bin:/bin"}, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
