from glob import glob

from setuptools import find_packages, setup

package_name = "feddpr_sim"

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
    package_data={package_name: ["native/*.c"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="feddpr maintainers",
    maintainer_email="feddpr-maintainers@example.com",
    description=("UAV-MEC fleet simulator of feddpr: rotary-wing energy model, AoI, no-fly "
                 "zones; ROS-free vectorized core, Gymnasium environment and the sim node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = feddpr_core.executables:sim_node",
        ],
    },
)
