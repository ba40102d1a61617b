"""Public names of a package loaded from their modules on first use (PEP 562).

Every subpackage declares its public API once, in ``__all__``, and maps each name to the
module that defines it. Importing the package then costs nothing: ``geometry.carm`` stays
light although ``geometry.mesh`` needs trimesh, and ``train.onnx_metadata`` never imports
torch. Written here (a dozen lines) because the standard library has no helper for it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(
    package: str, module_of: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` for its lazily loaded names.

    Args:
        package: the package's ``__name__`` (it must be importing itself now).
        module_of: public name -> the dotted name of the module that defines it.

    Returns:
        ``(__getattr__, __dir__)``, to assign at the package's top level. A name is
        imported from its module once and then cached in the package's namespace.
    """
    namespace = sys.modules[package].__dict__

    def get_attribute(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def list_names() -> list[str]:
        return sorted(set(namespace) | set(module_of))

    return get_attribute, list_names
