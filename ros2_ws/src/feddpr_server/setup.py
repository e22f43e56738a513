from glob import glob  # noqa: F401 -- for data_files globs, as feddpr_sim uses it

from setuptools import find_packages, setup

package_name = "feddpr_server"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    package_data={package_name: ["*.yaml"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="feddpr maintainers",
    maintainer_email="feddpr-maintainers@example.com",
    description=("Federated server of feddpr: weighted FedAvg, mu_global annealing, round "
                 "state machine, checkpoints and the server node; also the in-process "
                 "trainer."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "server_node = feddpr_core.executables:server_node",
        ],
    },
)
