"""Files in and out: the JSON contracts of the command line, YAML, images, shipped resources.

Owns reading and writing what crosses the package's boundary as files (DESIGN.md,
"Contracts"), and where the shipped files are (``resources``); every input is bounded by
the one table of limits (``limits``) and read by the bounded loaders (``text_file``,
``yaml_file``, ``json_file``, ``images`` with ``image_headers``) and the typed field
readers (``fields``), with one-line messages (``messages``).

May import: ``errors``, numpy, OpenCV, PyYAML, onnxruntime and the core types it (de)serialises.
Never imports ROS.
"""

from __future__ import annotations

from stent_instantiation.lazy_exports import lazy_exports

#: Module of this package -> the public names it defines (imported on first use, PEP 562:
#: ``geometry`` imports ``io.yaml_file`` and ``io.solve_json`` imports ``pipeline``, so this
#: package must not import its modules eagerly).
_EXPORTS: dict[str, tuple[str, ...]] = {
    "design_meshes": ("run_demo",),
    "fields": ("NAME_PATTERN",),
    "image_headers": ("ImageHeader", "image_header"),
    "images": ("read_image",),
    "json_file": ("loads_json", "read_json"),
    "limits": (
        "LIMITS",
        "Bound",
        "CArmLimitError",
        "DesignLimitError",
        "DetectionLimitError",
        "limit_error",
        "limits_markdown",
    ),
    "markers_json": ("MARKER_KEYS", "MarkerInputError", "parse_markers_json", "read_markers_file"),
    "messages": ("one_line", "quote", "source_name"),
    "onnx_model": ("inference_session", "model_metadata"),
    "resources": (
        "DEFAULT_CARM",
        "DEFAULT_MODEL_PATH",
        "MODELS_DIR",
        "config_dir",
        "resolve_carm",
        "resolve_design",
        "shipped_carms",
        "shipped_designs",
    ),
    "solve_json": ("SOLVE_FORMAT_VERSION", "solve_document", "write_solve_json"),
    "text_file": ("read_bytes", "read_text"),
    "yaml_file": ("loads_yaml", "read_yaml"),
}
_MODULE_OF = {name: f"{__name__}.{module}" for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)  # derived from _EXPORTS, the one declaration

__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF)
