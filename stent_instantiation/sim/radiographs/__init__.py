"""Build the real-radiograph bank from public DICOM files (offline; needs pydicom and PyPI once).

The bank (``stent_instantiation/data/radiograph_bank.npz``, read by
:mod:`stent_instantiation.sim.radiograph_bank`) holds two real computed radiographs of the
``pydicom-data`` 1.0.0 wheel (MIT licence): a chest and a lower leg. Rebuild it from the
repository root with ``.venv/bin/python -m stent_instantiation.sim.radiographs --out
stent_instantiation/data/radiograph_bank.npz`` (``docs/anatomy.md``, "Real radiographs").

May import: ``io.registry_wheel``, ``sim.radiograph_bank``, numpy, OpenCV; pydicom when it
reads the files. Nothing on the simulator's path imports this package.
"""

from __future__ import annotations

from stent_instantiation.sim.radiographs.build import (
    RADIOGRAPH_SOURCES,
    WHEEL,
    build_radiograph_bank,
    main,
)

__all__ = ["RADIOGRAPH_SOURCES", "WHEEL", "build_radiograph_bank", "main"]
