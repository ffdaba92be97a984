"""Packaging for hexapod_msgs_py: pip-installable and a valid ament_python package."""
from setuptools import find_packages, setup

PACKAGE = "hexapod_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    python_requires=">=3.11",
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="hexapod_ros team",
    maintainer_email="hexapod-ros@example.org",
    description="Message conventions of the hexapod_ros suite",
    license="Apache-2.0",
)
