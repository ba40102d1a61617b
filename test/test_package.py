"""The package is what a ROS 2 (Jazzy) user expects: manifest, ament layout, colcon build."""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MESSAGE_PACKAGES = {
    "std_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "nav_msgs",
    "visualization_msgs",
    "shape_msgs",
    "diagnostic_msgs",
}


def test_package_xml_is_format_3_ament_python() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "stent_instantiation"
    exec_deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", *MESSAGE_PACKAGES} <= exec_deps
    assert {"python3-numpy", "python3-scipy", "python3-opencv", "python3-yaml"} <= exec_deps
    assert "python3-pytest" in {e.text for e in root.findall("test_depend")}
    assert root.find("export/build_type").text == "ament_python"
    # The version agrees with setup.py and the package.
    from stent_instantiation import __version__

    assert root.findtext("version") == __version__
    assert f'version="{__version__}"' in (ROOT / "setup.py").read_text()


def test_setup_cfg_has_ament_script_dirs() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/stent_instantiation"
    assert cfg["install"]["install_scripts"] == "$base/lib/stent_instantiation"
    assert (ROOT / "resource" / "stent_instantiation").is_file()


def _colcon() -> str:
    exe = Path(sys.executable).with_name("colcon")
    return str(exe) if exe.exists() else (shutil.which("colcon") or "")


@pytest.mark.slow
def test_colcon_builds_the_package(tmp_path: Path) -> None:
    colcon = _colcon()
    assert colcon, "colcon is a test dependency (colcon-common-extensions); it is missing"
    src = tmp_path / "src" / "stent_instantiation"
    files = (
        subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        )
        .stdout.decode()
        .split("\0")
    )
    for rel in filter(None, files):
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    result = subprocess.run(
        [colcon, "build", "--base-paths", "src"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / "install" / "stent_instantiation"
    assert (prefix / "share/ament_index/resource_index/packages/stent_instantiation").is_file()
    assert (prefix / "share/stent_instantiation/package.xml").is_file()
    designs = sorted(
        p.name for p in (prefix / "share/stent_instantiation/config/designs").iterdir()
    )
    assert designs == sorted(p.name for p in (ROOT / "config/designs").glob("*.yaml"))
    script = prefix / "lib/stent_instantiation/stent-instantiation"
    assert script.is_file()
    # The installed command runs and finds its shipped designs through the ament prefix.
    site = next((prefix / "lib").glob("python3*/site-packages"))
    run_env = dict(env, AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=str(site))
    out = subprocess.run(
        [sys.executable, str(script), "design", "list"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=run_env,
        check=True,
    ).stdout
    assert "share/stent_instantiation/config/designs/fenestrated.yaml" in out
