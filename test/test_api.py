"""The public API: every package's ``__all__`` resolves, and importing stays light."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

PACKAGES = [
    "stent_instantiation",
    "stent_instantiation.geometry",
    "stent_instantiation.detect",
    "stent_instantiation.classify",
    "stent_instantiation.pose",
    "stent_instantiation.shape",
    "stent_instantiation.io",
    "stent_instantiation.evaluation",
    "stent_instantiation.sim",
    "stent_instantiation.sim.xray",
    "stent_instantiation.train",
    "stent_instantiation.cli",
    "stent_instantiation.nodes",
    "stent_instantiation.nodes.tools",
    "msg_adapters",
]


@pytest.mark.parametrize("name", PACKAGES)
def test_all_names_resolve(name: str) -> None:
    package = importlib.import_module(name)
    assert package.__doc__ and "import" in package.__doc__, (
        f"{name}: docstring says what it may import"
    )
    assert package.__all__, name
    missing = [n for n in package.__all__ if not hasattr(package, n)]
    assert not missing, f"{name}.__all__ names what it does not have: {missing}"
    assert set(package.__all__) <= set(dir(package))


def test_top_level_entry_points_are_the_stage_objects() -> None:
    import stent_instantiation as si
    from stent_instantiation.detect.onnx_backend import MarkerDetector
    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.pipeline import Instantiator
    from stent_instantiation.pose.rpnp import rpnp

    assert (si.load_design, si.load_carm, si.Instantiator, si.MarkerDetector, si.rpnp) == (
        load_design,
        load_carm,
        Instantiator,
        MarkerDetector,
        rpnp,
    )
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = si.no_such_name


def _modules_after_import(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_importing_a_light_module_does_not_load_heavy_ones() -> None:
    loaded = _modules_after_import("import stent_instantiation.geometry.carm")
    assert "trimesh" not in loaded and "onnxruntime" not in loaded and "rclpy" not in loaded
    loaded = _modules_after_import("import stent_instantiation.train.onnx_metadata")
    assert "torch" not in loaded
    loaded = _modules_after_import("from stent_instantiation import rpnp")
    assert "trimesh" not in loaded and "stent_instantiation.classify" not in loaded
