"""The launch files, run with stand-ins for ``launch`` / ``launch_ros`` (not installable here).

A fake ament install prefix is built from setup.py itself (its ``data_files`` as symlinks
to the source tree, its console scripts as stub files in ``lib/stent_instantiation``), the
real ``ament_index_python`` is pointed at it, and each launch file is included from its
installed path as ``ros2 launch`` would. The stand-in ``LaunchService`` records every
process instead of starting it: the checks below read those command lines.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import runpy
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
STANDINS = Path(__file__).resolve().parent / "standins"
PACKAGE = "stent_instantiation"
GRAPH = "stent_instantiation.launch.py"
BRINGUP = "bringup.launch.py"
FILES = (GRAPH, BRINGUP)
NODES = ("fluoro_ingest", "marker_segmentation", "segment_pose", "graft_mesh")
ARGUMENTS = {
    "namespace",
    "params_file",
    "use_rviz",
    "image_topic",
    "carm_topic",
    "camera_info_topic",
    "lifecycle",
    "log_level",
}
BRINGUP_EXECUTABLE = "stent_instantiation_bringup"
DDS_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: The user's own DDS configuration: any of them set, the launch files set no profile.
DDS_USER_VARIABLES = (
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
)
#: Executables of other packages a launch file may start (faked only if package.xml
#: declares the package).
EXTERNAL_EXECUTABLES = {"rviz2": ("rviz2",)}


def _setup_kwargs() -> dict[str, Any]:
    """The keyword arguments setup.py gives ``setup()`` (nothing is built)."""
    captured: dict[str, Any] = {}
    path = list(sys.path)  # importing setuptools puts its vendored packages on sys.path
    try:
        with mock.patch("setuptools.setup", side_effect=lambda **kw: captured.update(kw)):
            runpy.run_path(str(ROOT / "setup.py"), run_name="setup")
    finally:
        sys.path[:] = path
    return captured


def _exec_depends() -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text for tag in ("depend", "exec_depend") for e in root.iter(tag) if e.text}


def _fake_prefix(prefix: Path, package: str) -> Path:
    marker = prefix / "share/ament_index/resource_index/packages" / package
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()
    (prefix / "lib" / package).mkdir(parents=True, exist_ok=True)
    return prefix


@dataclass
class Install:
    """The fake install: prefix, console scripts (name -> ``module:function``)."""

    prefix: Path
    scripts: dict[str, str]
    ament_prefix_path: str

    @property
    def share(self) -> Path:
        return self.prefix / "share" / PACKAGE

    @property
    def lib(self) -> Path:
        return self.prefix / "lib" / PACKAGE


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Install:
    kwargs = _setup_kwargs()
    base = tmp_path_factory.mktemp("install")
    prefix = base / PACKAGE
    for dest, sources in kwargs["data_files"]:
        for source in sources:
            target = prefix / dest / Path(source).name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.symlink_to(ROOT / source)
    scripts = {}
    for entry in kwargs["entry_points"]["console_scripts"]:
        name, target = (part.strip() for part in entry.split("="))
        scripts[name] = target
        script = prefix / "lib" / PACKAGE / name
        script.parent.mkdir(parents=True, exist_ok=True)
        script.write_text(f"# console script stub: {target}\n")
        script.chmod(0o755)
    prefixes = [prefix]
    for package, executables in EXTERNAL_EXECUTABLES.items():
        if package in _exec_depends():
            other = _fake_prefix(base / package, package)
            for exe in executables:
                (other / "lib" / package / exe).write_text("# stub\n")
            prefixes.append(other)
    return Install(prefix, scripts, os.pathsep.join(map(str, prefixes)))


@pytest.fixture()
def standins(monkeypatch: pytest.MonkeyPatch, install: Install) -> Iterator[Any]:
    """The stand-in ``launch`` package (and ``launch_ros``), only inside the test."""

    def ours(name: str) -> bool:
        return name.split(".")[0] in ("launch", "launch_ros")

    saved = {name: sys.modules.pop(name) for name in list(sys.modules) if ours(name)}
    sys.path.insert(0, str(STANDINS))
    monkeypatch.setenv("AMENT_PREFIX_PATH", install.ament_prefix_path)
    for name in DDS_USER_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    try:
        launch = importlib.import_module("launch")
        assert Path(launch.__file__).is_relative_to(STANDINS)
        yield launch
    finally:
        for name in [n for n in sys.modules if ours(n)]:
            del sys.modules[name]
        sys.modules.update(saved)
        sys.path.remove(str(STANDINS))


def run_launch(launch: Any, path: Path, outer: tuple[Any, ...] = (), **arguments: str) -> list[Any]:
    """Include ``path`` with ``arguments`` (as ``ros2 launch`` does) after ``outer`` actions
    in one scoped group; returns the processes it starts."""
    from launch.actions import GroupAction, IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    include = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(str(path)), launch_arguments=arguments.items()
    )
    service = launch.LaunchService()
    service.include_launch_description(launch.LaunchDescription([GroupAction([*outer, include])]))
    assert service.run() == 0
    return service.processes


@dataclass
class RosArgs:
    """What follows ``--ros-args`` on a command line."""

    namespace: str | None = None
    node: str | None = None
    remaps: dict[str, str] = field(default_factory=dict)
    params_files: list[str] = field(default_factory=list)
    #: ``--params-file`` and ``-p`` in order: ``("file", path)`` / ``("param", "k:=v")``.
    params: list[tuple[str, str]] = field(default_factory=list)
    log_levels: list[str] = field(default_factory=list)


def ros_args(cmd: list[str]) -> RosArgs:
    parsed = RosArgs()
    rest = cmd[cmd.index("--ros-args") + 1 :]
    assert len(rest) % 2 == 0, rest
    for flag, value in zip(rest[::2], rest[1::2], strict=True):
        if flag == "-r":
            source, target = value.split(":=")
            if source == "__ns":
                parsed.namespace = target
            elif source == "__node":
                parsed.node = target
            else:
                parsed.remaps[source] = target
        elif flag == "--params-file":
            parsed.params_files.append(value)
            parsed.params.append(("file", value))
        elif flag == "-p":
            parsed.params.append(("param", value))
        elif flag == "--log-level":
            parsed.log_levels.append(value)
        else:
            raise AssertionError(f"unexpected ROS argument {flag} {value}")
    return parsed


def ours(install: Install, processes: list[Any]) -> list[Any]:
    """The processes running this package's console scripts."""
    return [p for p in processes if Path(p.cmd[0]).parent == install.lib]


def _node_source() -> str:
    return "\n".join(
        p.read_text(encoding="utf-8") for p in (ROOT / PACKAGE / "nodes").rglob("*.py")
    )


def _installed_source(install: Install, path: str) -> Path:
    """The source file an installed path comes from (it must be installed from the tree)."""
    assert Path(path).is_relative_to(install.prefix), f"{path} is outside the install"
    source = Path(path).resolve()
    assert source.is_file() and source.is_relative_to(ROOT), f"{path} -> {source}"
    return source.relative_to(ROOT)


def test_setup_py_installs_both_launch_files(install: Install) -> None:
    for name in FILES:
        assert (install.share / "launch" / name).resolve() == ROOT / "launch" / name


@pytest.mark.parametrize("name", FILES)
def test_every_argument_has_a_default_and_a_description(
    standins: Any, install: Install, name: str
) -> None:
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    source = PythonLaunchDescriptionSource(str(install.share / "launch" / name))
    declared = source.get_launch_description(None).get_launch_arguments()
    frames = {"source_frame", "isocenter_frame", "hardware_id"} if name == GRAPH else set()
    assert {a.name for a in declared} == ARGUMENTS | frames
    for argument in declared:
        assert argument.default_value is not None, argument.name
        assert argument.description != "no description given", argument.name
        assert len(argument.description) > 20, argument.name


def test_the_graph_starts_the_four_console_scripts(standins: Any, install: Install) -> None:
    processes = run_launch(standins, install.share / "launch" / GRAPH)
    assert [p.executable for p in processes] == list(NODES)  # no RViz by default
    for process in processes:
        assert process.package == PACKAGE
        assert install.scripts[process.executable] == (
            f"{PACKAGE}.nodes.bringup:{process.executable}_main"
        )
        assert process.cmd[0] == str(install.lib / process.executable)
        args = ros_args(process.cmd)
        assert args.node == process.executable  # the name the code uses
        # autostart after the parameter file (a later entry wins, and the file lists it)
        assert args.params == [
            ("file", str(install.share / "config" / "pipeline.yaml")),
            ("param", "autostart:=true"),
        ]


@pytest.mark.parametrize(("lifecycle", "autostart"), [("auto", "true"), ("manual", "false")])
def test_the_lifecycle_argument_sets_autostart(
    standins: Any, install: Install, lifecycle: str, autostart: str
) -> None:
    pytest.importorskip("rclpy")
    from stent_instantiation.nodes.pipeline_node import COMMON_PARAMS

    assert "autostart" in {p.name for p in COMMON_PARAMS}  # the parameter exists
    params_file = yaml.safe_load((ROOT / "config" / "pipeline.yaml").read_text(encoding="utf-8"))
    assert "autostart" in params_file["/**"]["ros__parameters"]  # hence: after the file
    graph = run_launch(standins, install.share / "launch" / GRAPH, lifecycle=lifecycle)
    for process in graph:
        assert ros_args(process.cmd).params[-1] == ("param", f"autostart:={autostart}")
    (bringup,) = run_launch(standins, install.share / "launch" / BRINGUP, lifecycle=lifecycle)
    assert bringup.cmd[bringup.cmd.index("--lifecycle") + 1] == lifecycle
    with pytest.raises(RuntimeError, match="lifecycle"):
        run_launch(standins, install.share / "launch" / GRAPH, lifecycle="managed")


def test_bringup_starts_the_bringup_console_script(standins: Any, install: Install) -> None:
    pytest.importorskip("rclpy")
    from stent_instantiation.nodes.bringup import add_bringup_arguments

    processes = run_launch(
        standins, install.share / "launch" / BRINGUP, namespace="cath1", log_level="warn"
    )
    assert len(processes) == 1
    (process,) = processes
    cmd = process.cmd
    assert process.package == PACKAGE and process.executable == BRINGUP_EXECUTABLE
    assert cmd[0] == str(install.lib / BRINGUP_EXECUTABLE)
    assert install.scripts[BRINGUP_EXECUTABLE] == f"{PACKAGE}.nodes.bringup:bringup_main"
    parser = argparse.ArgumentParser()
    add_bringup_arguments(parser)
    args = parser.parse_args(cmd[1:])  # bringup_main's own options, then --ros-args
    assert args.params == install.share / "config" / "pipeline.yaml"
    assert args.lifecycle == "auto"
    assert args.ros_args == cmd[cmd.index("--ros-args") + 1 :]
    parsed = ros_args(cmd)
    assert parsed.namespace == "/cath1"
    assert parsed.log_levels == ["warn"]
    assert parsed.node is None  # a __node remapping would rename all four nodes
    assert parsed.params_files == []  # the file is bringup's --params


@pytest.mark.parametrize("name", FILES)
def test_every_file_named_is_installed_from_the_source_tree(
    standins: Any, install: Install, name: str
) -> None:
    processes = run_launch(standins, install.share / "launch" / name, use_rviz="true")
    named: dict[Path, str] = {}
    for process in ours(install, processes):
        files = ros_args(process.cmd).params_files
        if "--params" in process.cmd:  # bringup's own option
            files.append(process.cmd[process.cmd.index("--params") + 1])
        assert files, process.cmd
        for path in files:
            named[_installed_source(install, path)] = "parameters"
    (rviz,) = [p for p in processes if p.package == "rviz2"]
    named[_installed_source(install, rviz.arguments[rviz.arguments.index("-d") + 1])] = "rviz"
    for process in processes:
        named[_installed_source(install, process.env[DDS_VARIABLE])] = "dds"
    assert named == {
        Path("config/pipeline.yaml"): "parameters",
        Path("config/stent_instantiation.rviz"): "rviz",
        Path("config/fastdds_large_images.xml"): "dds",
    }


@pytest.mark.parametrize("name", FILES)
@pytest.mark.parametrize("namespace", ["cath1", "/cath1"])
def test_the_namespace_reaches_every_process(
    standins: Any, install: Install, name: str, namespace: str
) -> None:
    path = install.share / "launch" / name
    processes = run_launch(standins, path, namespace=namespace, use_rviz="true")
    assert len(ours(install, processes)) == (4 if name == GRAPH else 1)
    assert len(processes) == len(ours(install, processes)) + 1  # and RViz
    assert {ros_args(p.cmd).namespace for p in processes} == {"/cath1"}
    # without one, the root namespace; inside a pushed namespace, nested in it
    assert {ros_args(p.cmd).namespace for p in run_launch(standins, path)} == {None}
    from launch_ros.actions import PushRosNamespace

    nested = run_launch(standins, path, outer=(PushRosNamespace("site"),), namespace="cath1")
    assert {ros_args(p.cmd).namespace for p in nested} == {"/site/cath1"}


@pytest.mark.parametrize("name", FILES)
def test_input_remappings_and_log_level_reach_every_node(
    standins: Any, install: Install, name: str
) -> None:
    processes = run_launch(
        standins,
        install.share / "launch" / name,
        image_topic="/carm/image_raw",
        carm_topic="carm/geometry",
        log_level="debug",
    )
    expected = {"fluoro/image_raw": "/carm/image_raw", "fluoro/carm": "carm/geometry"}
    for process in ours(install, processes):
        assert ros_args(process.cmd).remaps == expected  # CameraInfo: the image's sibling
        assert ros_args(process.cmd).log_levels == ["debug"]
    # the remapped names are the relative names the nodes subscribe to
    source = _node_source()
    for topic in [*expected, "fluoro/camera_info"]:
        assert re.search(rf"[\"']{re.escape(topic)}[\"']", source), topic


@pytest.mark.parametrize("name", FILES)
def test_camera_info_topic_remaps_the_ingest_nodes_camera_info(
    standins: Any, install: Install, name: str
) -> None:
    pytest.importorskip("rclpy")
    from stent_instantiation.nodes.fluoro_ingest import camera_info_topic

    path = install.share / "launch" / name
    processes = run_launch(standins, path, camera_info_topic="driver/info")
    for process in ours(install, processes):
        assert ros_args(process.cmd).remaps["fluoro/camera_info"] == "driver/info"
    # with a remapped image the node asks for the image's sibling: that name is remapped too
    processes = run_launch(
        standins, path, image_topic="/carm/image_raw", camera_info_topic="/carm/info"
    )
    sibling = camera_info_topic("/carm/image_raw")
    assert sibling == "/carm/camera_info"
    for process in ours(install, processes):
        remaps = ros_args(process.cmd).remaps
        assert remaps["fluoro/camera_info"] == remaps[sibling] == "/carm/info"


def _rviz_topics(config: Path) -> set[str]:
    topics: set[str] = set()

    def walk(item: Any) -> None:
        if isinstance(item, dict):
            if isinstance(item.get("Topic"), dict) and "Value" in item["Topic"]:
                topics.add(item["Topic"]["Value"])
            for value in item.values():
                walk(value)
        elif isinstance(item, list):
            for value in item:
                walk(value)

    walk(yaml.safe_load(config.read_text(encoding="utf-8")))
    return topics


@pytest.mark.parametrize("name", FILES)
def test_rviz_starts_only_when_asked_and_shows_the_namespaced_graph(
    standins: Any, install: Install, name: str
) -> None:
    path = install.share / "launch" / name
    assert not [p for p in run_launch(standins, path) if p.package == "rviz2"]
    processes = run_launch(standins, path, use_rviz="true", image_topic="/carm/image_raw")
    (rviz,) = [p for p in processes if p.package == "rviz2"]
    assert rviz.executable == "rviz2" and "rviz2" in _exec_depends()
    config = Path(rviz.arguments[rviz.arguments.index("-d") + 1])
    topics = _rviz_topics(config)
    assert "stent/graft_mesh" in topics and "fluoro/image_raw" in topics
    # relative names: RViz resolves them in its namespace, the graph's; no remap needed
    assert not [t for t in topics if t.startswith("/")], topics
    remaps = ros_args(rviz.cmd).remaps
    assert remaps == {"fluoro/image_raw": "/carm/image_raw"}  # only the image follows
    source = _node_source()
    for topic in topics - {"fluoro/image_raw"}:
        assert f'"{topic}"' in source, f"no node publishes {topic}"


@pytest.mark.parametrize("name", FILES)
def test_the_dds_profile_is_set_unless_the_user_set_one(
    standins: Any, install: Install, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = install.share / "launch" / name
    profile = str(install.share / "config" / "fastdds_large_images.xml")
    assert Path(profile).is_file()
    assert {p.env[DDS_VARIABLE] for p in run_launch(standins, path)} == {profile}
    assert (ROOT / "config" / "fastdds_large_images.xml").samefile(profile)
    for variable, value in (
        (DDS_VARIABLE, "/etc/site/dds_profile.xml"),
        ("FASTDDS_DEFAULT_PROFILES_FILE", "/etc/site/dds_profile.xml"),
        ("FASTDDS_BUILTIN_TRANSPORTS", "LARGE_DATA"),
    ):
        monkeypatch.setenv(variable, value)
        for process in run_launch(standins, path):
            assert process.env[variable] == value
            assert process.env.get(DDS_VARIABLE) != profile, variable
        monkeypatch.delenv(variable)
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    assert all(DDS_VARIABLE not in p.env for p in run_launch(standins, path))


@pytest.mark.parametrize("name", FILES)
def test_the_dds_choice_is_logged(standins: Any, install: Install, name: str) -> None:
    from launch.actions import GroupAction, IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    path = install.share / "launch" / name
    service = standins.LaunchService()
    include = IncludeLaunchDescription(PythonLaunchDescriptionSource(str(path)))
    service.include_launch_description(standins.LaunchDescription([GroupAction([include])]))
    assert service.run() == 0
    profile = str(install.share / "config" / "fastdds_large_images.xml")
    assert [m for m in service.context.log if m.startswith("DDS:")] == [
        f"DDS: {DDS_VARIABLE}={profile} for the launched processes (large images between "
        "processes, docs/ros.md; set it yourself to choose another)"
    ]


def _docs_biplane_launch_file() -> str:
    text = (ROOT / "docs" / "ros.md").read_text(encoding="utf-8")
    section = text.split("## Launch files", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)
    (block,) = [b for b in blocks if "def generate_launch_description" in b]
    return block


def test_the_biplane_example_of_the_docs_runs_two_separate_graphs(
    standins: Any, install: Install, tmp_path: Path
) -> None:
    example = tmp_path / "biplane.launch.py"
    example.write_text(_docs_biplane_launch_file(), encoding="utf-8")
    processes = ours(install, run_launch(standins, example))
    assert len(processes) == 8
    images: dict[str, set[str]] = {}
    frames: dict[str, set[str]] = {}
    for process in processes:
        args = ros_args(process.cmd)
        images.setdefault(args.namespace, set()).add(args.remaps["fluoro/image_raw"])
        params = [v for kind, v in args.params if kind == "param"]
        frames.setdefault(args.namespace, set()).update(
            v for v in params if v.split(":=")[0] in ("source_frame", "isocenter_frame")
        )
        assert args.params[0][0] == "file"  # the overrides come after the params file
    assert images == {"/carm_a": {"/carm_a/image_raw"}, "/carm_b": {"/carm_b/image_raw"}}
    # /tf_static is global: each plane has its own frame ids
    assert frames == {
        f"/{p}": {f"source_frame:={p}_source", f"isocenter_frame:={p}_isocenter"}
        for p in ("carm_a", "carm_b")
    }


def test_the_stand_in_refuses_executables_and_packages_that_do_not_exist(
    standins: Any, install: Install, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ament_index_python.packages import PackageNotFoundError
    from launch.substitutions import SubstitutionFailure
    from launch_ros.actions import Node

    def run(node: Any) -> None:
        service = standins.LaunchService()
        service.include_launch_description(standins.LaunchDescription([node]))
        service.run()

    with pytest.raises(SubstitutionFailure, match="no_such_node"):
        run(Node(package=PACKAGE, executable="no_such_node"))
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(install.prefix))  # rviz2 not installed
    with pytest.raises(PackageNotFoundError):
        run(Node(package="rviz2", executable="rviz2"))
