"""The installed workspace is what `ros2 run <pkg> <node>` resolves on a real Jazzy install.

`ros2 run` looks in `<prefix>/lib/<pkg>/<node>` of every prefix on AMENT_PREFIX_PATH that
carries the ament index marker `share/ament_index/resource_index/packages/<pkg>`.
"""
import ast
import os
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

from workspace_packages import PYTHON_PACKAGES, SRC

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / "ros2_ws" / "install"
ALL_PACKAGES = ["feddpr_msgs", *PYTHON_PACKAGES]
# Python import roots that are ROS packages (a package.xml must name them) or rosdep keys.
ROS_IMPORTS = {"rclpy", "feddpr_msgs", "std_msgs", "std_srvs", "geometry_msgs", "nav_msgs",
               "visualization_msgs", "rcl_interfaces", "builtin_interfaces", "feddpr_core",
               "feddpr_sim", "feddpr_agents", "feddpr_server", "launch", "launch_ros"}
ROSDEP_KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "torch": "python3-torch"}


def console_scripts(pkg: str) -> dict[str, str]:
    """Return node name -> 'module:function', read from the package's setup.py."""
    tree = ast.parse((SRC / pkg / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    entries = [ast.literal_eval(elt) for elt in value.elts]
                    return {e.split("=")[0].strip(): e.split("=")[1].strip() for e in entries}
    return {}


def find_prefix(pkg: str) -> Path:
    """Resolve pkg the way ament_index does: first prefix on AMENT_PREFIX_PATH with its marker."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / pkg
        if prefix and marker.is_file():
            return Path(prefix)
    raise AssertionError(f"{pkg} has no ament index marker on AMENT_PREFIX_PATH "
                         f"(is env.sh sourced?): {os.environ.get('AMENT_PREFIX_PATH')}")


@pytest.mark.parametrize("pkg", ALL_PACKAGES)
def test_package_is_indexed_in_its_install_prefix(pkg):
    prefix = find_prefix(pkg)
    assert prefix == INSTALL / pkg
    assert (prefix / "share" / pkg / "package.xml").is_file()


@pytest.mark.parametrize("pkg", [p for p in PYTHON_PACKAGES if p != "feddpr_core"])
def test_every_node_is_an_executable_in_lib_pkg(pkg):
    scripts = console_scripts(pkg)
    assert scripts, f"{pkg} declares no console_scripts"
    for node in scripts:
        exe = find_prefix(pkg) / "lib" / pkg / node
        assert exe.is_file(), f"ros2 run {pkg} {node} would find nothing at {exe}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"


@pytest.mark.parametrize("pkg", PYTHON_PACKAGES)
def test_ament_python_package_layout(pkg):
    assert (SRC / pkg / "resource" / pkg).is_file()
    cfg = (SRC / pkg / "setup.cfg").read_text()
    assert f"script_dir=$base/lib/{pkg}" in cfg
    assert f"install_scripts=$base/lib/{pkg}" in cfg


@pytest.mark.parametrize("pkg", ALL_PACKAGES)
def test_package_xml_is_format_3_with_real_dependencies(pkg):
    package = parse_package(str(SRC / pkg / "package.xml"))
    assert package.package_format == 3
    assert package.name == pkg
    depends = {d.name for d in package.build_depends + package.exec_depends}
    if pkg == "feddpr_msgs":
        assert {"std_msgs", "geometry_msgs", "rosidl_default_runtime"} <= depends
        assert "rosidl_interface_packages" in {g.name for g in package.member_of_groups}
    else:
        needed = {ROSDEP_KEYS.get(root, root) for root in imported_roots(pkg)
                  if root in ROS_IMPORTS or root in ROSDEP_KEYS} - {pkg}
        needed = {{"launch": "ros2launch"}.get(name, name) for name in needed}
        missing = needed - depends - {"python3-torch", "builtin_interfaces", "rcl_interfaces"}
        assert not missing, f"{pkg}/package.xml lacks dependencies its code imports: {missing}"
        assert package.get_build_type() == "ament_python"


def test_the_core_package_depends_on_no_other_feddpr_package():
    """Dependencies point one way: core <- sim <- agents <- server, the bridge over all."""
    others = set(PYTHON_PACKAGES) - {"feddpr_core"}
    assert not imported_roots("feddpr_core") & others
    package = parse_package(str(SRC / "feddpr_core" / "package.xml"))
    assert not {d.name for d in package.build_depends + package.exec_depends} & others
    for pkg in others:
        assert "feddpr_core" in {d.name for d in parse_package(
            str(SRC / pkg / "package.xml")).exec_depends}, pkg


def imported_roots(pkg: str) -> set[str]:
    """Top-level modules that the package's Python files (launch files included) import."""
    roots = set()
    for path in (SRC / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                roots |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
    return roots
