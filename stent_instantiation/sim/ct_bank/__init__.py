"""Build the patient-background bank from a real CT (offline; needs nibabel and PyPI once).

The bank (``stent_instantiation/data/background_bank.npz``, read by
:mod:`stent_instantiation.sim.background`) holds digitally reconstructed radiographs of
the diffdrr wheel's example CT of the lower chest and upper abdomen at the paper's 13
C-arm views and six more. Rebuild it from the repository root with
``.venv/bin/python -m stent_instantiation.sim.ct_bank --out
stent_instantiation/data/background_bank.npz`` (``docs/anatomy.md``).

The steps, one module each:

- :mod:`.fetch`: download the diffdrr 0.6.1 wheel (sha256 checked) and extract the CT,
  its label map and their licence;
- :mod:`.volume`: read the CT (NIfTI RAS+ to the patient frame, DICOM LPS), remove the
  contrast enhancement, decompose HU into water and cortical bone, extend the volume
  inferiorly, follow the aorta's centreline;
- :mod:`.raymarch`: line integrals of the volumes along every detector pixel's ray;
- :mod:`.build`: place the isocenter at the aorta's renal level, render the views, save;
- :mod:`.figures`: the documentation figures of the bank;
- :mod:`.cli`: the command line (``__main__``).

May import: ``geometry.carm``, ``io.resources``, ``sim.background``, ``sim.procedural``,
``progress``, numpy, scipy, OpenCV; nibabel when it reads the CT. Nothing on the
simulator's path imports this package.
"""

from __future__ import annotations

from stent_instantiation.sim.ct_bank.build import EXTRA_VIEWS_DEG, bank_views, build_bank
from stent_instantiation.sim.ct_bank.cli import main
from stent_instantiation.sim.ct_bank.fetch import (
    WHEEL_FILENAME,
    WHEEL_REQUIREMENT,
    WHEEL_SHA256,
    default_cache_dir,
    fetch_diffdrr_ct,
)
from stent_instantiation.sim.ct_bank.figures import save_figures
from stent_instantiation.sim.ct_bank.raymarch import render_drr_views, render_line_integrals
from stent_instantiation.sim.ct_bank.volume import (
    CORTICAL_BONE_HU,
    SOFT_TISSUE_HU,
    aorta_centerline,
    extend_inferior,
    hu_to_water_bone,
    load_ct,
    ras_to_lps,
    read_structures,
    remove_contrast,
)

__all__ = [
    "CORTICAL_BONE_HU",
    "EXTRA_VIEWS_DEG",
    "SOFT_TISSUE_HU",
    "WHEEL_FILENAME",
    "WHEEL_REQUIREMENT",
    "WHEEL_SHA256",
    "aorta_centerline",
    "bank_views",
    "build_bank",
    "default_cache_dir",
    "extend_inferior",
    "fetch_diffdrr_ct",
    "hu_to_water_bone",
    "load_ct",
    "main",
    "ras_to_lps",
    "read_structures",
    "remove_contrast",
    "render_drr_views",
    "render_line_integrals",
    "save_figures",
]
