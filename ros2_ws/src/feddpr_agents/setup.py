from glob import glob  # noqa: F401 -- for data_files globs, as feddpr_sim uses it

from setuptools import find_packages, setup

package_name = "feddpr_agents"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["*.yaml"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="feddpr maintainers",
    maintainer_email="feddpr-maintainers@example.com",
    description=("Federated RL clients of feddpr: PPO-Penalty/Clip, the FL methods (FedDPR, "
                 "FedAvg, FedProx, FedKL, FMARL) and the per-UAV agent node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "agent_node = feddpr_core.executables:agent_node",
            "agents = feddpr_core.executables:agents",
            "sim_with_agents = feddpr_core.executables:sim_with_agents",
        ],
    },
)
