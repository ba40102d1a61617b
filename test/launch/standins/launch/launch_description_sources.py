"""``launch.launch_description_sources.PythonLaunchDescriptionSource``."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions


class PythonLaunchDescriptionSource:
    """A ``*.launch.py`` file: imported, its ``generate_launch_description()`` called."""

    def __init__(self, launch_file_path: Any) -> None:
        self.location = normalize_to_list_of_substitutions(launch_file_path)

    def get_launch_description(self, context: Any) -> Any:
        path = Path(perform_substitutions(context, self.location))
        if not path.is_file():
            raise FileNotFoundError(f"launch file not found: {path}")
        name = path.name.replace(".", "_")
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.generate_launch_description()
