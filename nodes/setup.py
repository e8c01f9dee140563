"""ament_python build of the node package, for colcon in a ROS 2 Jazzy workspace.

The nodes also need the pure-Python library `dcur_ros` (the repository root),
installed with pip since it has no rosdep key (docs/ROS.md).
"""

from setuptools import find_packages, setup

PACKAGE = "dcur_nodes"
VERSION = "0.1.0"
NODES = ("simulator", "logger", "teacher", "player", "student", "policy")

setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="dcur-ros developers",
    maintainer_email="dev@dcur-ros.org",
    description="The ROS 2 nodes of dcur-ros (simulator, logger, teacher, player, student, policy).",
    license="MIT",
    entry_points={
        "console_scripts": [f"{name} = {PACKAGE}.{name}:main" for name in NODES],
    },
)
