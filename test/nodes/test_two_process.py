"""Large images between processes: a driver process into ``stent_instantiation_bringup``.

The graph runs as a user runs it (the console script, the shipped ``config/pipeline.yaml``:
``image_qos: sensor_data``, best effort; no DDS variable in its environment, so bringup
sets the shipped large-image Fast DDS profile itself and says so). The driver is another
process (``python -m stent_instantiation.nodes.tools.graph_run``) publishing 30 simulated
512 x 512 mono16 frames at 15 fps with reliable QoS (after 5 warm-up frames of the same
stream, not counted, on which the graph locks on), with only what docs/ros.md ("Large
images between processes") tells a driver to set. Every frame must reach the ingest node
and come back as target paths. The only parameter changed is the back-pressure limit
(``max_in_flight`` 10, the depth of the nodes' queues), so that a slow machine delays
frames instead of dropping them: this test is about the transport, not the graph's speed.

DDS on loopback, domain 197.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from stent_instantiation.nodes.bringup import (
    DDS_PROFILE_VARIABLE,
    DDS_USER_VARIABLES,
    dds_profile,
    set_dds_environment,
)

ROOT = Path(__file__).resolve().parents[2]
BRINGUP = Path(sys.executable).with_name("stent_instantiation_bringup")
DOMAIN = "197"
FRAMES = 30


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DDS_USER_VARIABLES}
    env.pop("RMW_IMPLEMENTATION", None)
    env.update(ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def test_bringup_sets_the_profile_unless_the_user_chose() -> None:
    env: dict[str, str] = {}
    line = set_dds_environment(env)
    assert env == {DDS_PROFILE_VARIABLE: str(dds_profile())}
    assert dds_profile().is_file()
    assert str(dds_profile()) in line
    for name in DDS_USER_VARIABLES:
        env = {name: "/etc/site/dds.xml" if "FILE" in name else "LARGE_DATA"}
        line = set_dds_environment(env)
        assert env == {name: env[name]}, name  # nothing added, nothing overridden
        assert name in line and "not used" in line
    env = {DDS_PROFILE_VARIABLE: str(dds_profile())}  # as the launch files set it
    assert "the shipped large-image profile" in set_dds_environment(env)
    assert env == {DDS_PROFILE_VARIABLE: str(dds_profile())}
    env = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert set_dds_environment(env) is None
    assert env == {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}


@pytest.mark.slow
def test_a_driver_process_gets_every_frame_through_bringup(tmp_path: Path) -> None:
    overrides = tmp_path / "back_pressure.yaml"
    overrides.write_text(
        yaml.safe_dump(
            {
                "/**/fluoro_ingest": {
                    "ros__parameters": {"max_in_flight": 10, "in_flight_timeout_s": 30.0}
                }
            }
        ),
        encoding="utf-8",
    )
    log = tmp_path / "bringup.log"
    graph_env = _clean_env()
    # docs/ros.md, "Large images between processes": what the driver's process sets.
    driver_env = {**_clean_env(), DDS_PROFILE_VARIABLE: str(dds_profile())}
    out = tmp_path / "driver.json"
    with log.open("w") as f:
        graph = subprocess.Popen(
            [str(BRINGUP), "--ros-args", "--params-file", str(overrides)],
            env=graph_env,
            stdout=f,
            stderr=subprocess.STDOUT,
        )
    try:
        driver = subprocess.run(
            [sys.executable, "-m", "stent_instantiation.nodes.tools.graph_run"]
            + ["--frames", str(FRAMES), "--fps", "15", "--domain-id", DOMAIN]
            + ["--json", str(out)],
            env=driver_env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        graph.terminate()
        try:
            graph.wait(15)
        except subprocess.TimeoutExpired:
            graph.kill()
            graph.wait()
    text = log.read_text()
    assert driver.returncode == 0, driver.stderr[-2000:] + text[-2000:]
    assert f"DDS: {DDS_PROFILE_VARIABLE}={dds_profile()}" in text  # bringup said so
    result = json.loads(out.read_text())
    ingest = result["counts"]["/fluoro_ingest"]
    assert ingest["frames_in"] == FRAMES, result["counts"]  # the transport lost none
    missing = [k for k, x in enumerate(result["latency_ms"]) if x is None]
    # A frame dropped here was dropped by back-pressure: the graph is slower than 15 fps.
    assert ingest["dropped"] == 0, result["counts"]
    assert missing == [], result["counts"]  # all came back
