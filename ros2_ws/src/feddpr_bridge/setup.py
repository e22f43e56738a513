from glob import glob

from setuptools import find_packages, setup

package_name = "feddpr_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="feddpr maintainers",
    maintainer_email="feddpr-maintainers@example.com",
    description=("Bridge from feddpr policies to real UAV stacks: frames, a safety layer and "
                 "a vehicle emulator; ROS-free core, thin nodes."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "bridge_node = feddpr_core.executables:bridge_node",
            "bridges = feddpr_core.executables:bridges",
            "emulator_node = feddpr_core.executables:emulator_node",
            "pilot_node = feddpr_core.executables:pilot_node",
        ],
    },
)
