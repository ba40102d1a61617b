"""package.xml declares what the code imports: every ROS package, every Python library.

The imports of every ``.py`` under stent_instantiation/, msg_adapters/ and launch/ are read
with ``ast`` (nothing is imported). A module is a ROS package when its distribution is a
ROS wheel (``ros-*``), when it is imported as ``<pkg>.msg`` / ``.srv`` / ``.action``, or
when it is one of the known ROS Python packages (``launch`` is not installable here).
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("stent_instantiation", "msg_adapters", "launch")
OWN = {"stent_instantiation", "msg_adapters"}
#: ROS packages imported as Python packages (not interfaces), installed here or not.
ROS_PYTHON_PACKAGES = {
    "rclpy",
    "launch",
    "launch_ros",
    "ament_index_python",
    "rosidl_runtime_py",
    "rosbag2_py",
    "tf2_ros",
    "message_filters",
    "diagnostic_updater",
    "cv_bridge",
}
INTERFACE_SUBMODULES = {"msg", "srv", "action"}
#: Third-party modules -> the rosdep key package.xml must declare.
PYTHON_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "cv2": "python3-opencv",
    "yaml": "python3-yaml",
    "tqdm": "python3-tqdm",
    "matplotlib": "python3-matplotlib",
    "trimesh": "python3-trimesh-pip",
    "onnxruntime": "python3-onnxruntime-pip",
    "rosbags": "python3-rosbags-pip",
    "mpl_toolkits": "python3-matplotlib",  # part of matplotlib
}
#: Imported directly, installed as a requirement of a pip-only dependency:
#: module -> (its distribution, the dependency that requires it).
REQUIRED_BY = {
    "lz4": ("lz4", "rosbags"),
    "backports": ("backports.zstd", "rosbags"),  # below Python 3.14 (compression.zstd)
}
#: Standard library from a later Python (imported under try/except ImportError).
LATER_STDLIB = {"compression"}  # Python 3.14: compression.zstd
#: Imported, but not needed by the installed package: why.
NOT_RUNTIME = {
    "torch": "training only (setup.py's train extra)",
    "onnx": "training and ONNX export only (train extra)",
    "nibabel": "building the CT background bank offline (sim/ct_bank)",
    "pydicom": "building the real-radiograph bank offline (sim/radiographs)",
}


def imported_modules(paths: Iterable[Path]) -> dict[str, set[Path]]:
    """Absolute imports (dotted, ``from a import msg`` as ``a.msg``) -> files importing them."""
    found: dict[str, set[Path]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
                subs = [a.name for a in node.names if a.name in INTERFACE_SUBMODULES]
                names += [f"{node.module}.{sub}" for sub in subs]
            for name in names:
                found.setdefault(name, set()).add(path)
    return found


def source_files() -> list[Path]:
    return sorted(p for folder in SOURCES for p in (ROOT / folder).rglob("*.py"))


def _ros_distribution(top: str, distributions: Mapping[str, list[str]]) -> bool:
    return any(d.startswith("ros-") for d in distributions.get(top, []))


def ros_packages(modules: Mapping[str, set[Path]]) -> dict[str, set[Path]]:
    """The ROS package of each module that belongs to one -> the files importing it."""
    distributions = importlib.metadata.packages_distributions()
    packages: dict[str, set[Path]] = {}
    for name, files in modules.items():
        top, *rest = name.split(".")
        if top in OWN:
            continue
        interface = bool(rest) and rest[0] in INTERFACE_SUBMODULES
        if interface or top in ROS_PYTHON_PACKAGES or _ros_distribution(top, distributions):
            packages.setdefault(top, set()).update(files)
    return packages


def declared(package_xml: str) -> set[str]:
    """Run-time dependencies of a package.xml: ``depend`` and ``exec_depend``."""
    root = ET.fromstring(package_xml)
    return {e.text.strip() for tag in ("depend", "exec_depend") for e in root.iter(tag) if e.text}


def missing_dependencies(package_xml: str, required: Iterable[str]) -> list[str]:
    """The ``required`` packages that ``package_xml`` does not declare, sorted."""
    return sorted(set(required) - declared(package_xml))


def _package_xml() -> str:
    return (ROOT / "package.xml").read_text(encoding="utf-8")


def _where(packages: Mapping[str, set[Path]], names: Iterable[str]) -> str:
    return "; ".join(
        f"{n} (imported in {min(packages[n]).relative_to(ROOT)})" for n in sorted(names)
    )


def test_every_imported_ros_package_is_a_run_time_dependency() -> None:
    packages = ros_packages(imported_modules(source_files()))
    missing = missing_dependencies(_package_xml(), packages)
    assert not missing, "package.xml lacks <exec_depend> for " + _where(packages, missing)


def test_the_check_reports_a_package_missing_from_package_xml() -> None:
    packages = ros_packages(imported_modules(source_files()))
    assert "rcl_interfaces" in packages  # nodes/pipeline_node.py: parameter descriptors
    root = ET.fromstring(_package_xml())
    for element in root.findall("exec_depend"):
        if element.text == "rcl_interfaces":
            root.remove(element)
    without = ET.tostring(root, encoding="unicode")
    assert missing_dependencies(without, packages) == ["rcl_interfaces"]


def test_the_walk_covers_the_launch_files_and_interface_imports() -> None:
    modules = imported_modules(source_files())
    packages = ros_packages(modules)
    launch_files = {p for p in source_files() if p.name.endswith(".launch.py")}
    assert len(launch_files) == 2
    assert {"launch", "launch_ros", "ament_index_python"} <= packages.keys()
    assert packages["launch_ros"] <= launch_files
    # imported only as <pkg>.msg, whatever is installed here
    assert {"sensor_msgs", "geometry_msgs", "builtin_interfaces"} <= packages.keys()
    assert not packages.keys() & {"numpy", "rosbags", "stent_instantiation", "msg_adapters"}


def test_every_third_party_import_has_a_rosdep_key_or_a_reason() -> None:
    modules = imported_modules(source_files())
    ros = ros_packages(modules)
    tops = {name.split(".")[0] for name in modules}
    stdlib = set(sys.stdlib_module_names) | LATER_STDLIB | {"__future__"}
    third_party = tops - stdlib - OWN - ros.keys()
    unknown = third_party - PYTHON_KEYS.keys() - REQUIRED_BY.keys() - NOT_RUNTIME.keys()
    assert not unknown, f"no rosdep key known for {sorted(unknown)}: add it to package.xml"
    keys = {PYTHON_KEYS[m] for m in third_party & PYTHON_KEYS.keys()}
    keys |= {PYTHON_KEYS[REQUIRED_BY[m][1]] for m in third_party & REQUIRED_BY.keys()}
    missing = missing_dependencies(_package_xml(), keys)
    assert not missing, f"package.xml lacks the rosdep keys {missing}"


def test_keys_rosdistro_lacks_are_defined_in_the_package_rosdep_yaml() -> None:
    custom = yaml.safe_load((ROOT / "rosdep.yaml").read_text(encoding="utf-8"))
    assert set(custom) <= declared(_package_xml())
    for platform in ("ubuntu", "debian"):
        assert custom["python3-rosbags-pip"][platform]["pip"]["packages"] == ["rosbags"]
    # setup.py's ROS extra installs the same library
    assert '"rosbags>=' in (ROOT / "setup.py").read_text(encoding="utf-8")


def test_libraries_said_to_come_with_a_dependency_are_its_requirements() -> None:
    for module, (distribution, parent) in REQUIRED_BY.items():
        requirements = importlib.metadata.requires(parent) or []
        names = {re.split(r"[\s;<>=!~\[]", r, maxsplit=1)[0].lower() for r in requirements}
        assert distribution.lower() in names, f"{distribution} is not a requirement of {parent}"
        provided = importlib.metadata.packages_distributions().get(module, [])
        assert distribution in provided, f"{distribution} does not provide {module}"
