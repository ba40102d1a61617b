"""The node scripts' exit statuses and one-line messages (nodes/script_boundary.py).

The failures are monkeypatched into the scripts (no graph runs), except for parameter
files that rcl or a node refuses at start-up (DDS on loopback, domain 95).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.lifecycle import TransitionCallbackReturn

from stent_instantiation.errors import DesignError
from stent_instantiation.nodes import bringup, script_boundary
from stent_instantiation.nodes.bringup import BRINGUP_TRANSITIONS, drive_lifecycle
from stent_instantiation.nodes.script_boundary import (
    DEBUG_ENV,
    ConfigureError,
    RosArgumentsError,
    classify,
    debug_requested,
)

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
HINT = f"(please report; rerun with --debug or {DEBUG_ENV}=1 for the traceback)"


def singular() -> None:
    np.linalg.solve(np.zeros((2, 2)), np.ones(2))


@pytest.fixture
def no_ros(monkeypatch):
    """The node script without ROS: ``init_ros`` records its arguments, nothing spins."""
    calls: list[list[str]] = []
    monkeypatch.setattr(bringup, "init_ros", lambda args: calls.append(list(args)))
    monkeypatch.setattr(bringup.rclpy, "try_shutdown", lambda **_: None)
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    return calls


def failing_pipeline(monkeypatch, error: BaseException | None = None) -> None:
    def create(**_):
        if error is None:
            singular()
        raise error

    monkeypatch.setattr(bringup, "create_pipeline", create)


def test_a_bad_design_is_exit_2_with_one_line(no_ros, monkeypatch, capsys) -> None:
    failing_pipeline(monkeypatch, DesignError("d.yaml: segments[0].radius_mm must be > 0, got -1"))
    assert bringup._node_main("graft_mesh", ["graft_mesh"]) == 2
    err = capsys.readouterr().err
    assert err == "graft_mesh: error: d.yaml: segments[0].radius_mm must be > 0, got -1\n"


def test_an_internal_error_is_exit_1_and_the_traceback_only_with_debug(
    no_ros, monkeypatch, capsys
) -> None:
    failing_pipeline(monkeypatch)
    assert bringup._node_main("segment_pose", ["segment_pose", "--ros-args", "-r", "a:=b"]) == 1
    err = capsys.readouterr().err
    assert err == (
        f"segment_pose: internal error: numpy.linalg.LinAlgError: Singular matrix {HINT}\n"
    )
    # --debug (before --ros-args; not passed on to rclpy), or the environment variable.
    assert bringup._node_main("segment_pose", ["segment_pose", "--debug", "--ros-args"]) == 1
    assert no_ros[-1] == ["segment_pose", "--ros-args"]
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "in singular" in err
    assert err.splitlines()[-1].startswith("segment_pose: internal error: numpy.linalg")
    monkeypatch.setenv(DEBUG_ENV, "1")
    assert bringup._node_main("segment_pose", ["segment_pose"]) == 1
    assert "Traceback" in capsys.readouterr().err
    monkeypatch.setenv(DEBUG_ENV, "0")
    assert bringup._node_main("segment_pose", ["segment_pose"]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_bringup_script_statuses(no_ros, monkeypatch, capsys, tmp_path) -> None:
    missing = tmp_path / "nope.yaml"
    assert bringup.bringup_main(["--params", str(missing)]) == 2
    assert capsys.readouterr().err == (
        f"stent_instantiation_bringup: error: {missing}: parameter file not found\n"
    )
    assert no_ros == []  # refused before rclpy starts

    def run(_args):
        singular()

    monkeypatch.setattr(bringup, "run_bringup", run)
    assert bringup.bringup_main([]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: numpy.linalg.LinAlgError" in err
    assert bringup.bringup_main(["--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err

    def interrupted(_args):
        raise KeyboardInterrupt

    monkeypatch.setattr(bringup, "run_bringup", interrupted)
    assert bringup.bringup_main([]) == 130
    assert capsys.readouterr().err == "stent_instantiation_bringup: interrupted\n"


class FakeNode:
    """A node whose ``configure`` fails with ``error``."""

    def __init__(self, error: BaseException) -> None:
        self.configure_error = error

    def get_name(self) -> str:
        return "graft_mesh"

    def lifecycle_state(self) -> str:
        return "unconfigured"

    def trigger_configure(self):
        return TransitionCallbackReturn.FAILURE


def test_a_configure_refusing_its_input_is_bad_input_and_a_defect_is_not() -> None:
    bad = DesignError("d.yaml: cannot read design file (No such file or directory)")
    with pytest.raises(ConfigureError, match=r"graft_mesh: configure failed: d\.yaml") as err:
        drive_lifecycle([FakeNode(bad)], BRINGUP_TRANSITIONS)
    assert isinstance(err.value, RuntimeError) and err.value.__cause__ is bad
    assert classify("stent_instantiation_bringup", err.value).status == 2
    defect = np.linalg.LinAlgError("Singular matrix")
    with pytest.raises(RuntimeError, match="configure failed: Singular matrix") as err:
        drive_lifecycle([FakeNode(defect)], BRINGUP_TRANSITIONS)
    assert not isinstance(err.value, ConfigureError)
    assert classify("stent_instantiation_bringup", err.value).status == 1


def test_classification() -> None:
    value = InvalidParameterValueException("mesh_period_s", 1e9, "out of range")
    assert classify("graft_mesh", value).status == 2
    assert classify("graft_mesh", value).message.startswith("graft_mesh: error: bad parameter: ")
    gone = FileNotFoundError(2, "No such file or directory", "/x/model.onnx")
    assert classify("p", gone).message == "p: error: /x/model.onnx: No such file or directory"
    assert classify("p", OSError(5, "I/O error", "/dev/x")).status == 1  # not about the path
    assert classify("p", FileNotFoundError("no name")).status == 1
    long = classify("p", DesignError("a\nb" + "c" * 1000)).message
    assert "\n" not in long and long.startswith("p: error: a\\nbccc") and len(long) == 300
    assert classify("p", MemoryError()).message == f"p: internal error: MemoryError {HINT}"
    assert debug_requested(["x", "--ros-args", "--debug"], {}) == (
        False,
        ["x", "--ros-args", "--debug"],
    )
    assert debug_requested(["x"], {DEBUG_ENV: "yes"}) == (True, ["x"])


def test_parameter_files_rcl_or_a_node_refuses_are_exit_2(tmp_path, monkeypatch, capfd) -> None:
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "95")  # a node is made for the typed file
    broken = tmp_path / "broken.yaml"
    broken.write_text("/**:\n  ros__parameters:\n    design_file: [unclosed\n")
    assert (
        bringup._node_main("graft_mesh", ["graft_mesh", "--ros-args", "--params-file", str(broken)])
        == 2
    )
    lines = capfd.readouterr().err.splitlines()
    assert lines[-1].startswith("graft_mesh: error: bad ROS arguments: failed to initialize rcl")
    assert str(broken) in lines[-1]
    typed = tmp_path / "typed.yaml"
    typed.write_text('/**:\n  ros__parameters:\n    mesh_period_s: "abc"\n')
    assert (
        bringup._node_main("graft_mesh", ["graft_mesh", "--ros-args", "--params-file", str(typed)])
        == 2
    )
    last = capfd.readouterr().err.splitlines()[-1]
    assert last.startswith("graft_mesh: error: bad parameter of node 'graft_mesh': Trying to set")
    assert "'mesh_period_s' to 'abc'" in last
    with pytest.raises(RosArgumentsError, match="bad ROS arguments"):
        script_boundary.init_ros(["x", "--ros-args", "--params-file", str(broken)])
