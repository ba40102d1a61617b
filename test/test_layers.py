"""The package map of DESIGN.md, checked on the source: who may import whom.

Each module's imports are read with ``ast`` (nothing is imported), so a new import that
breaks the layering fails here with the module and the import named.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stent_instantiation"

#: Top-level modules every package may use: errors, timing, progress bars, lazy exports.
FOUNDATION = {"foundation"}
FOUNDATION_MODULES = {"errors", "exit_status", "lazy_exports", "progress", "stopwatch"}
#: ``io``'s bottom tier (files only; geometry and detect build on it): unit ``io.low``.
IO_LOW_MODULES = {
    "resources",
    "limits",
    "messages",
    "text_file",
    "json_file",
    "fields",
    "yaml_file",
    "image_headers",
    "images",
    "onnx_model",
    "file_hash",
    "registry_wheel",
    "__init__",
}
IO_LOW = {"io.low"}
CORE_FRAME_PATH = {"geometry", "detect", "classify", "pose", "shape", "pipeline"}

#: Unit (a package, or ``io.<module>``) -> what else of stent_instantiation it may import.
ALLOWED: dict[str, set[str]] = {
    "foundation": FOUNDATION,
    "io.low": FOUNDATION,
    "geometry": FOUNDATION | IO_LOW,
    "detect": FOUNDATION | IO_LOW | {"geometry"},
    "pose": FOUNDATION | {"geometry"},
    "classify": FOUNDATION | {"geometry", "pose"},
    "shape": FOUNDATION | {"geometry", "pose"},
    "pipeline": FOUNDATION | {"geometry", "pose", "classify", "shape"},
    "io.edge": FOUNDATION | IO_LOW | {"geometry", "pose", "shape", "pipeline"},
    "sim": FOUNDATION | IO_LOW | {"geometry", "pose", "shape"},
    "evaluation": FOUNDATION | IO_LOW | CORE_FRAME_PATH | {"io.edge", "sim"},
    "train": FOUNDATION | IO_LOW | CORE_FRAME_PATH | {"io.edge", "sim", "evaluation"},
    "cli": FOUNDATION | IO_LOW | CORE_FRAME_PATH | {"io.edge", "sim", "evaluation"},
    "nodes": FOUNDATION | IO_LOW | CORE_FRAME_PATH | {"io.edge"},
    "nodes.tools": FOUNDATION
    | IO_LOW
    | CORE_FRAME_PATH
    | {"io.edge", "sim", "cli", "evaluation", "nodes"},
}
ROS_PREFIXES = ("rclpy", "msg_adapters", "rosbags", "builtin_interfaces")


def _unit_of(parts: tuple[str, ...]) -> str:
    """The unit of the module ``stent_instantiation.<parts>``."""
    if parts == ("io",):
        return "io.low"  # the package itself: its __init__ imports nothing eagerly
    if len(parts) == 1:
        return "foundation" if parts[0] in FOUNDATION_MODULES else parts[0]
    if parts[0] == "io":
        return "io.low" if parts[1] in IO_LOW_MODULES else "io.edge"
    if parts[:2] == ("nodes", "tools"):
        return "nodes.tools"
    return parts[0]


def _unit(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return _unit_of(parts[:-1] if parts[-1] == "__init__" and len(parts) > 1 else parts)


def _target(module: str) -> str | None:
    """The unit a ``stent_instantiation.X...`` import names (None: not this package)."""
    parts = tuple(module.split("."))
    if parts[0] != "stent_instantiation" or len(parts) == 1:
        return None
    return _unit_of(parts[1:])


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            if node.module == "stent_instantiation":
                out.extend((node.lineno, f"stent_instantiation.{a.name}") for a in node.names)
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
    return out


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "__init__.py")


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_imports_only_what_its_package_may(path: Path) -> None:
    unit = _unit(path)
    allowed = ALLOWED[unit] | {unit}
    bad = []
    for line, module in _imports(path):
        target = _target(module)
        if target is not None and target not in allowed and target != "__version__":
            bad.append(f"line {line}: {module} ({target})")
        root = module.split(".")[0]
        ros = root in ROS_PREFIXES or root.endswith("_msgs")
        if ros and not unit.startswith("nodes"):
            bad.append(f"line {line}: {module} (ROS outside nodes/)")
        if root == "torch" and unit != "train":
            bad.append(f"line {line}: torch outside train/")
    assert not bad, f"{path.relative_to(ROOT)} ({unit}) may not import: " + "; ".join(bad)


def test_every_module_belongs_to_a_unit_of_the_map() -> None:
    units = {_unit(p) for p in MODULES}
    assert units <= set(ALLOWED), units - set(ALLOWED)
    # The top level holds only the foundation modules and the per-frame pipeline.
    top = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert top == FOUNDATION_MODULES | {"pipeline"}


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("import rclpy\nfrom stent_instantiation.sim.scene import Scene\n")
    found = [_target(m) for _, m in _imports(probe)]
    assert found == [None, "sim"]
    assert "sim" not in ALLOWED["detect"] and "sim" not in ALLOWED["pipeline"]
