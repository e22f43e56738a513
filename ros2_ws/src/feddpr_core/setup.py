from setuptools import find_packages, setup

package_name = "feddpr_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["paper.yaml", "presets/*.yaml"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="feddpr maintainers",
    maintainer_email="feddpr-maintainers@example.com",
    description=("What every feddpr package shares: the typed configuration (the paper's "
                 "Table 2), hashing, credentials, run identity, the numeric contract, the "
                 "model's chunked wire format, and the ROS helpers (QoS, parameters, entry "
                 "points)."),
    license="Apache-2.0",
)
