"""ament_python build of the node package, for colcon in a ROS 2 Jazzy workspace.

`colcon build` runs this file; the repository's own `pip install -e .` does not (it
maps this folder as `dcur_nodes` through the root pyproject.toml). The nodes also need
the pure-Python library `dcur_ros` from the repository root, installed with pip, since
it has no rosdep key (see docs/ROS.md).
"""

from setuptools import setup
from setuptools.command.build_py import build_py

PACKAGE = "dcur_nodes"
VERSION = "0.1.0"
NODES = ("simulator", "logger", "teacher", "player", "student", "policy")


class BuildPyWithoutSetup(build_py):
    """The package folder is this folder, so keep this file out of the installed package."""

    def find_package_modules(self, package, package_dir):
        modules = super().find_package_modules(package, package_dir)
        return [m for m in modules if not (m[0] == PACKAGE and m[1] == "setup")]


if __name__ == "__main__":
    setup(
        name=PACKAGE,
        version=VERSION,
        package_dir={PACKAGE: "."},
        packages=[PACKAGE],
        data_files=[
            ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
            (f"share/{PACKAGE}", ["package.xml"]),
        ],
        install_requires=["setuptools"],
        zip_safe=True,
        maintainer="dcur-ros developers",
        maintainer_email="dev@dcur-ros.org",
        description="The ROS 2 nodes of dcur-ros (simulator, logger, teacher, player, student, policy).",
        license="MIT",
        cmdclass={"build_py": BuildPyWithoutSetup},
        entry_points={
            "console_scripts": [f"{name} = {PACKAGE}.{name}:main" for name in NODES],
        },
    )
