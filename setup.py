"""ament_python package pick_place_cell.

install_requires is empty on purpose: on a ROS 2 install rclpy and the message packages come
from the distribution (apt), and on a machine without ROS ./cell installs them, with pybullet,
ompl, open3d and the rest, from requirements.txt. Listing PyPI's ROS wheels here would fight
colcon on a real Jazzy install.
"""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "pick_place_cell"
NODES = ("sim_bridge_node", "perception_node", "planner_node", "task_node", "mock_driver_node")


def tree(directory):
    """data_files entries installing ``directory`` under share/<package>/, keeping its layout."""
    entries = {}
    for path in glob(os.path.join(directory, "**", "*"), recursive=True):
        if os.path.isfile(path):
            target = os.path.join("share", PACKAGE, os.path.dirname(path))
            entries.setdefault(target, []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["cell_core", "cell_core.*", *NODES,
                                    *(f"{n}.*" for n in NODES)]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *tree("config"),
        *tree("launch"),
        *tree("models"),
    ],
    install_requires=[],
    zip_safe=False,
    maintainer="pick_place_cell maintainers",
    maintainer_email="maintainers@pick-place-cell.invalid",
    description="Continuous bin-to-bin pick-and-place cell on ROS 2",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{node} = cell_core.node_entry:{node}" for node in NODES],
    },
)
