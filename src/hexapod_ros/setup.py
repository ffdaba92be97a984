"""Packaging for hexapod_ros: pip-installable and a valid ament_python package."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "hexapod_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    # The YAML defaults live in the repository's top-level config/ (the package's
    # hexapod_ros/config is a link to it) and ship inside the package, so an installed
    # wheel, an editable install and a colcon install all find the same defaults.
    package_data={PACKAGE: ["config/*.yaml", "config/*.xml", "config/cia402/*.eds", "protocol/*.dbc"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob(f"{PACKAGE}/config/*.yaml") + glob(f"{PACKAGE}/config/*.xml")),
        (f"share/{PACKAGE}/config/cia402", glob(f"{PACKAGE}/config/cia402/*.eds")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.11",
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="hexapod_ros team",
    maintainer_email="hexapod-ros@example.org",
    description="ROS 2 suite for the 3-CPS/RPPS hexapod and its active surface",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hexapod-ros = hexapod_ros.cli.main:main",
            # `ros2 run hexapod_ros <node>` entry points (one per node module's main())
            "driver_node = hexapod_ros.nodes.driver_node:main",
            "pose_command_node = hexapod_ros.nodes.pose_command_node:main",
            "surface_manager_node = hexapod_ros.nodes.surface_manager_node:main",
            "surface_sector = hexapod_ros.nodes.sector:main",
            "recorder_node = hexapod_ros.nodes.recorder_node:main",
            "surface_markers_node = hexapod_ros.nodes.surface_markers_node:main",
            "hexapod_markers_node = hexapod_ros.nodes.hexapod_markers_node:main",
        ],
    },
)
