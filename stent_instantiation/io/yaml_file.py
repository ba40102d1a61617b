"""Reading the package's YAML configuration files with errors that name the file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from stent_instantiation.errors import StentInstantiationError


def read_yaml(path: str | Path, error: type[StentInstantiationError], what: str) -> Any:
    """The parsed YAML document of ``path``.

    Raises:
        error: the file cannot be read, is not valid YAML, or is empty; the message
            starts with the path and says which kind of file (``what``) it is.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read {what} file ({exc.strerror or exc})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({exc})") from exc
    if data is None:
        raise error(f"{path}: the {what} file is empty")
    return data
