"""``launch_ros.substitutions``: packages found through the (real) ament index."""

from __future__ import annotations

import os
from typing import Any

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch.substitution import Substitution
from launch.substitutions import SubstitutionFailure
from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions


class FindPackagePrefix(Substitution):
    """The install prefix of a package."""

    def __init__(self, package: Any) -> None:
        self.package = normalize_to_list_of_substitutions(package)

    def perform(self, context: Any) -> str:
        return get_package_prefix(perform_substitutions(context, self.package))


class FindPackageShare(FindPackagePrefix):
    """The share directory of a package."""

    def perform(self, context: Any) -> str:
        return get_package_share_directory(perform_substitutions(context, self.package))


class ExecutableInPackage(FindPackagePrefix):
    """``<prefix>/lib/<package>/<executable>``, which must exist (as the real one checks)."""

    def __init__(self, executable: Any, package: Any) -> None:
        super().__init__(package)
        self.executable = normalize_to_list_of_substitutions(executable)

    def perform(self, context: Any) -> str:
        package = perform_substitutions(context, self.package)
        executable = perform_substitutions(context, self.executable)
        libexec = os.path.join(super().perform(context), "lib", package)
        if not os.path.isdir(libexec):
            raise SubstitutionFailure(f"package '{package}': no libexec directory {libexec}")
        path = os.path.join(libexec, executable)
        if not os.path.isfile(path):
            raise SubstitutionFailure(f"executable '{executable}' not found in {libexec}")
        return path
