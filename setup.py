"""Setup for the stent_instantiation ROS 2 (ament_python) package.

Metadata lives here (colcon's ament_python build runs this file); tool configuration
(ruff, pytest) lives in pyproject.toml.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "stent_instantiation"
HERE = Path(__file__).resolve().parent


def _tree(folder: str, patterns: tuple[str, ...] = ("*",)) -> list[tuple[str, list[str]]]:
    """data_files entries that install ``folder`` under share/PACKAGE, keeping sub-folders."""
    groups: dict[str, list[str]] = {}
    base = HERE / folder
    for pattern in patterns:
        for path in sorted(base.rglob(pattern)):
            if path.is_file() and "__pycache__" not in path.parts:
                rel = path.relative_to(HERE)
                groups.setdefault(str(Path("share", PACKAGE, rel.parent)), []).append(str(rel))
    return sorted(groups.items())


# Training the marker U-Net only (never needed at inference). torch 2.13.0 is the CPU build
# on this project's machines; it needs setuptools >= 77.0.3, which colcon-core (< 80) allows.
TRAIN_DEPS = ["torch==2.13.0", "onnx>=1.15"]

ROS_DEPS = [
    # The ros-jazzy-* meta wheels pin the matching ros-* wheels (see DESIGN.md).
    "ros-jazzy-rclpy[fastrtps]>=7.1,<7.2",
    "ros-jazzy-common-interfaces>=5.3,<5.4",
    # rosbag2 (MCAP) files without rosbag2_py: record-sim, play, the shipped test bag.
    "rosbags>=0.11.9,<0.12",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    description=(
        "Real-time 3D shape instantiation of fenestrated stent grafts from a single "
        "fluoroscopy frame (markers, RPnP, graft-gap interpolation) as a ROS 2 package"
    ),
    long_description=(HERE / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    license="Apache-2.0",
    maintainer="stent_instantiation developers",
    maintainer_email="stent-instantiation@example.org",
    python_requires=">=3.10",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    package_data={PACKAGE: ["models/*.onnx", "models/*.md", "data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *_tree("config"),
        # ros2 launch stent_instantiation <file>: share/stent_instantiation/launch
        *_tree("launch", ("*.launch.py",)),
    ],
    install_requires=[
        "numpy>=1.26,<3",
        "scipy>=1.11",
        "opencv-python-headless>=4.8",
        "trimesh>=4.0",
        "PyYAML>=6.0",
        "tqdm>=4.66",  # progress bars of the long-running commands
        "matplotlib>=3.7",  # evaluation plots
        "onnxruntime>=1.16",  # marker segmentation inference (the shipped ONNX model)
    ],
    extras_require={
        "ros": ROS_DEPS,
        "train": TRAIN_DEPS,
        "test": [
            *ROS_DEPS,
            # The tiny training test (a few steps, CPU) runs in CI.
            *TRAIN_DEPS,
            "pytest>=8",
            # property-based tests of the parsers and the per-frame API (test/fuzz)
            "hypothesis>=6.100",
            "ruff>=0.17,<0.18",  # pinned: new releases add rules to the selected sets
            # colcon, to prove in a test that the package builds in a ROS 2 workspace.
            "colcon-common-extensions>=0.3",
            "ros-jazzy-ament-package>=0.16,<0.17",
        ],
    },
    zip_safe=False,
    entry_points={
        "console_scripts": [
            f"stent-instantiation = {PACKAGE}.cli.main:main",
            # The one-process graph (launch/bringup.launch.py starts it as a launch_ros Node).
            f"stent_instantiation_bringup = {PACKAGE}.nodes.bringup:bringup_main",
            *(
                f"{node} = {PACKAGE}.nodes.bringup:{node}_main"
                for node in ("fluoro_ingest", "marker_segmentation", "segment_pose", "graft_mesh")
            ),
        ],
    },
)
