"""Where the package's shipped files are: ``config/`` and the marker models.

The marker networks (``models/*.onnx``) sit inside the package, so their path is fixed
(:data:`MODELS_DIR`). The ``config/`` folder is looked up in this order: the source tree
next to the package (editable installs and checkouts),
``<sys.prefix>/share/stent_instantiation/config`` (pip), then every prefix of
``AMENT_PREFIX_PATH`` (a colcon workspace that has been sourced).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "stent_instantiation"

#: The folder of the shipped marker networks and their model card, inside the package.
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
#: The shipped marker network (:class:`stent_instantiation.detect.MarkerDetector`'s default).
DEFAULT_MODEL_PATH = MODELS_DIR / "marker_unet.onnx"


def config_dir() -> Path:
    """The folder holding ``designs/`` and ``carm/`` (raises FileNotFoundError)."""
    candidates = [Path(__file__).resolve().parents[2] / "config"]
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "config")
    for candidate in candidates:
        if (candidate / "designs").is_dir():
            return candidate
    raise FileNotFoundError(
        "cannot find the package's config/ folder; looked in: "
        + ", ".join(str(c) for c in candidates)
    )


def shipped_designs() -> list[Path]:
    """The design files shipped in ``config/designs/``, sorted by name."""
    return sorted((config_dir() / "designs").glob("*.yaml"))


def shipped_carms() -> list[Path]:
    """The C-arm files shipped in ``config/carm/``, sorted by name."""
    return sorted((config_dir() / "carm").glob("*.yaml"))


def _resolve(name_or_path: str | os.PathLike[str], folder: str) -> Path:
    path = Path(name_or_path)
    is_yaml = path.suffix.lower() in (".yaml", ".yml")
    if path.exists() or (is_yaml and len(path.parts) > 1):
        return path
    stem = path.stem if is_yaml else path.name
    try:
        shipped = config_dir() / folder / f"{stem}.yaml"
    except FileNotFoundError:
        return path
    return shipped if shipped.exists() else path


def resolve_design(name_or_path: str | os.PathLike[str]) -> Path:
    """A design file path: an existing path as given, else a shipped design's name.

    ``"fenestrated"`` and ``"fenestrated.yaml"`` both resolve to the shipped file.
    """
    return _resolve(name_or_path, "designs")


def resolve_carm(name_or_path: str | os.PathLike[str]) -> Path:
    """A C-arm file path: an existing path as given, else a shipped C-arm's name."""
    return _resolve(name_or_path, "carm")


#: The default C-arm (a flat-panel angiography system, 512 x 512).
DEFAULT_CARM = "flat_panel_512"
