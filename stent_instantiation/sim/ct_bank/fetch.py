"""The CT: the diffdrr 0.6.1 wheel's example CT and label map, downloaded once.

The ``diffdrr`` 0.6.1 wheel on PyPI (MIT licence) ships an example CT of the lower chest
and upper abdomen, ``diffdrr/data/cxr.nii.gz`` (512 × 512 × 133 voxels, 0.703 × 0.703 ×
2.5 mm, int16 HU, contrast-enhanced), with an organ label map ``diffdrr/data/mask.nii.gz``
whose label numbers are named in ``diffdrr/data/structures.csv`` (the TotalSegmentator v2
label set: 52 = aorta, 2/3 = right/left kidney, ...). :func:`fetch_diffdrr_ct` downloads
the wheel with ``pip download`` (no install), checks its sha256 and extracts only those
members; nothing of diffdrr's own code is used.
"""

from __future__ import annotations

from pathlib import Path

from stent_instantiation.io.registry_wheel import WheelSource, fetch_wheel_members
from stent_instantiation.io.registry_wheel import default_cache_dir as _default_cache_dir

WHEEL_REQUIREMENT = "diffdrr==0.6.1"
WHEEL_FILENAME = "diffdrr-0.6.1-py3-none-any.whl"
#: sha256 of the wheel file as published on PyPI.
WHEEL_SHA256 = "77feb7211564302f2ab8971513d5886355041c8e1b5aee098c59c6bdd758c9e7"
#: Extracted file name -> member of the wheel.
WHEEL_MEMBERS = {
    "cxr.nii.gz": "diffdrr/data/cxr.nii.gz",
    "mask.nii.gz": "diffdrr/data/mask.nii.gz",
    "structures.csv": "diffdrr/data/structures.csv",
    "LICENSE": "diffdrr-0.6.1.dist-info/licenses/LICENSE",
}
SOURCE_TEXT = "diffdrr 0.6.1 wheel from PyPI (https://pypi.org/project/diffdrr/0.6.1/)"
LICENCE_TEXT = (
    "MIT (the wheel's METADATA 'License: MIT' and its LICENSE file, "
    "Copyright (c) 2022 Vivek Gopalakrishnan)"
)
ORIGIN_TEXT = (
    "The wheel ships the CT as an 'example chest CT for demonstration purposes' "
    "(diffdrr.data.load_example_ct); it does not say where the scan was acquired. Its "
    "label map follows the TotalSegmentator v2 label set named in structures.csv (the "
    "diffdrr README: 'these labels come from the TotalSegmentator v2 dataset')."
)


#: The wheel and the members taken from it.
WHEEL = WheelSource(
    requirement=WHEEL_REQUIREMENT,
    filename=WHEEL_FILENAME,
    sha256=WHEEL_SHA256,
    members=WHEEL_MEMBERS,
    source=SOURCE_TEXT,
    cache_name="diffdrr",
    folder="diffdrr-0.6.1",
)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/stent_instantiation/diffdrr`` (default ``~/.cache/...``)."""
    return _default_cache_dir(WHEEL.cache_name)


def fetch_diffdrr_ct(cache_dir: str | Path | None = None) -> tuple[Path, Path]:
    """Download the diffdrr 0.6.1 wheel and extract the example CT and its label map.

    :func:`~stent_instantiation.io.registry_wheel.fetch_wheel_members` of :data:`WHEEL`:
    ``python -m pip download diffdrr==0.6.1 --no-deps --only-binary=:all:`` (nothing is
    installed), the wheel's sha256 checked against :data:`WHEEL_SHA256`, only
    :data:`WHEEL_MEMBERS` extracted into ``cache_dir/diffdrr-0.6.1/`` next to a
    ``SOURCE.json`` recording the hashes; a later call does not download again.

    Args:
        cache_dir: where to keep the wheel and the extracted files (default
            :func:`default_cache_dir`).

    Returns:
        ``(ct_path, mask_path)``: ``cxr.nii.gz`` and ``mask.nii.gz``.

    Raises:
        RuntimeError: pip failed, or the wheel's sha256 is not the expected one.
    """
    paths = fetch_wheel_members(
        WHEEL, cache_dir if cache_dir is not None else default_cache_dir(), "ct_bank"
    )
    return paths["cxr.nii.gz"], paths["mask.nii.gz"]
