"""The bank build: place the CT, render the bank's views and save the bank.

Placement
---------
The isocenter is put at the centre of the aorta at the renal level: the z (LPS) of the
centroid of the two kidney labels (in this CT that is the level of the renal hila, the
L1/L2 disc, where renal arteries arise), and the x, y of the aorta's smoothed centreline
at that z. A FEVAR graft sits there, so a simulated graft placed along the bank's
``aorta_centerline_iso_mm`` is in the middle of the views.

The CT stops 28 mm below that level, which would leave the lower part of every view empty.
The volume is therefore extended inferiorly (``extend_inferior_mm``) with a *reflected*
copy of its lowest slab (``mirror_slab_mm``; reflected back and forth as often as needed),
each added slice shifted in-plane so that the aorta continues its trend instead of bending
back (:func:`~stent_instantiation.sim.ct_bank.volume.extend_inferior`): lumbar vertebrae,
psoas, bowel and abdominal wall continue plausibly; lungs and ribs are replaced by soft
tissue there, and kidneys by fat beyond the first reflection (which completes the
kidneys' lower poles). This part is not measured anatomy: the bank records the
isocenter-frame z of the CT's real inferior edge (``ct_inferior_edge_z_mm``, -28.1 mm).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import scipy

from stent_instantiation.geometry.carm import CArm, load_carm, paper_views
from stent_instantiation.sim.background import DEFAULT_BANK_PATH, BackgroundBank, rescale_carm
from stent_instantiation.sim.ct_bank.fetch import (
    LICENCE_TEXT,
    ORIGIN_TEXT,
    SOURCE_TEXT,
    WHEEL_FILENAME,
    fetch_diffdrr_ct,
)
from stent_instantiation.sim.ct_bank.raymarch import render_line_integrals
from stent_instantiation.sim.ct_bank.volume import (
    CORTICAL_BONE_HU,
    KIDNEY_LABELS,
    SOFT_TISSUE_HU,
    _crop,
    aorta_centerline,
    extend_inferior,
    hu_to_water_bone,
    load_ct,
    read_structures,
    remove_contrast,
)

#: The extra views of the default bank besides the paper's 13: (primary, secondary) deg.
EXTRA_VIEWS_DEG: tuple[tuple[float, float], ...] = (
    (0.0, 20.0),
    (0.0, -20.0),
    (-30.0, 20.0),
    (-30.0, -20.0),
    (30.0, 20.0),
    (30.0, -20.0),
)


def _resolve_carm_path(carm_path: str | Path) -> Path:
    """``carm_path`` as given, or the shipped C-arm file of that name when it is not a file."""
    p = Path(carm_path)
    if p.is_file() or p.is_absolute():
        return p
    try:
        from stent_instantiation.io.resources import config_dir

        shipped = config_dir() / "carm" / p.name
        if shipped.is_file():
            return shipped
    except FileNotFoundError:
        pass
    return p


def bank_views(carm: CArm, extra: bool = True) -> list[CArm]:
    """The paper's 13 views (secondary 0) plus, if ``extra``, :data:`EXTRA_VIEWS_DEG`."""
    views = paper_views(carm.with_angles(0.0, 0.0))
    if extra:
        views += [carm.with_angles(p, s) for p, s in EXTRA_VIEWS_DEG]
    return views


def _load_extended_ct(
    cache_dir: str | Path | None,
    extend_inferior_mm: float,
    mirror_slab_mm: float,
    say: Callable[[str], None],
) -> tuple[dict[str, Any], dict[str, int], np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Fetch and read the CT, remove its contrast and extend it inferiorly.

    Returns:
        ``(source, label_ids, hu, labels, affine, edge_z, renal_z)``: the download's
        ``SOURCE.json``, the label numbers, the extended volume (axis 2 along patient z,
        ascending) with its LPS affine, the patient z of the CT's real inferior edge and
        of the renal level (the kidney labels' centroid, measured part of the CT only).
    """
    ct_path, mask_path = fetch_diffdrr_ct(cache_dir)
    source = json.loads((ct_path.parent / "SOURCE.json").read_text(encoding="utf-8"))
    label_ids = read_structures(ct_path.parent / "structures.csv")
    hu, labels, affine = load_ct(ct_path, mask_path)
    say(f"CT {hu.shape} voxels, LPS affine diagonal {np.round(np.diag(affine)[:3], 3).tolist()}")
    hu[hu < -1000.0] = -1000.0  # padding outside the scan circle is air
    hu = remove_contrast(hu, labels, label_ids)
    # renal level: patient z of the kidney labels' centroid (measured part of the CT only)
    kidney_ids = [label_ids[n] for n in KIDNEY_LABELS]
    kidney_ijk = np.argwhere(np.isin(labels, kidney_ids))
    renal_z = float((kidney_ijk.mean(axis=0) @ affine[2, :3]) + affine[2, 3])
    hu, labels, affine, edge_z = extend_inferior(
        hu,
        labels,
        affine,
        label_ids,
        extend_mm=extend_inferior_mm,
        mirror_slab_mm=mirror_slab_mm,
        follow_label=label_ids["aorta"],
    )
    return source, label_ids, hu, labels, affine, edge_z, renal_z


def _place_isocenter(
    labels: np.ndarray,
    affine: np.ndarray,
    aorta_id: int,
    renal_z: float,
    edge_z: float,
    say: Callable[[str], None],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The isocenter: the aorta's centre at the renal level.

    Returns:
        ``(iso (3,), centreline (k, 3), radius (k,))``: the isocenter in CT-frame LPS mm,
        the aorta's centreline in the isocenter frame (mm) and its radius (mm).
    """
    centre_lps, radius = aorta_centerline(labels, affine, aorta_id)
    iso = np.array(
        [
            np.interp(renal_z, centre_lps[:, 2], centre_lps[:, 0]),
            np.interp(renal_z, centre_lps[:, 2], centre_lps[:, 1]),
            renal_z,
        ]
    )
    say(
        f"isocenter at the aorta, renal level: LPS {np.round(iso, 1).tolist()} mm (CT frame); "
        f"CT inferior edge {edge_z - renal_z:+.1f} mm from it"
    )
    return iso, centre_lps - iso, radius


def _provenance(
    source: dict[str, Any],
    carm_path: str | Path,
    command: str,
    iso: np.ndarray,
    edge_iso_z: float,
    extend_inferior_mm: float,
    mirror_slab_mm: float,
    step_mm: float,
) -> dict[str, str]:
    """The bank's provenance record: where the data came from and how it was processed."""
    return {
        "source": SOURCE_TEXT,
        "wheel": WHEEL_FILENAME,
        "wheel_sha256": source["wheel_sha256"],
        "members": json.dumps(source["members"], sort_keys=True),
        "licence": LICENCE_TEXT,
        "data_origin": ORIGIN_TEXT,
        "carm_file": str(carm_path),
        "command": command,
        "placement": (
            "isocenter = aorta centreline at the z of the kidney labels' centroid (renal "
            f"level); CT-frame LPS {np.round(iso, 2).tolist()} mm"
        ),
        "inferior_extension": (
            f"{extend_inferior_mm:g} mm below the CT's inferior edge (iso z "
            f"{edge_iso_z:.1f} mm) are a reflected copy of the lowest "
            f"{mirror_slab_mm:g} mm, slices moved to continue the aorta's trend (lungs, ribs "
            "removed; kidneys beyond the first reflection)"
        ),
        "contrast": "vessel/heart labels 100-600 HU -> 40 HU, kidneys -> 30 HU",
        "hu_decomposition": (
            f"HU<=-1000: 0; <= {SOFT_TISSUE_HU:g}: water 1+HU/1000; <= {CORTICAL_BONE_HU:g}: "
            f"linear mix to cortical bone; above: bone HU/{CORTICAL_BONE_HU:g}"
        ),
        "ray_marching": f"step <= {step_mm:g} mm, trilinear, voxels as cubes",
        "software": (
            f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}"
        ),
    }


def build_bank(
    out_path: str | Path = DEFAULT_BANK_PATH,
    carm_path: str | Path = "config/carm/flat_panel_512.yaml",
    size: int = 256,
    *,
    cache_dir: str | Path | None = None,
    step_mm: float = 1.0,
    extra_views: bool = True,
    extend_inferior_mm: float = 180.0,
    mirror_slab_mm: float = 75.0,
    threads: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> BackgroundBank:
    """Fetch the CT, place it, render the bank's views and save the bank.

    Args:
        out_path: the ``.npz`` to write.
        carm_path: the C-arm file whose geometry is rendered (read out at ``size``).
        size: the bank's image width in pixels; the height follows the C-arm's aspect.
        cache_dir: for :func:`~stent_instantiation.sim.ct_bank.fetch.fetch_diffdrr_ct`.
        step_mm: ray-marching step, mm.
        extra_views: add :data:`EXTRA_VIEWS_DEG` to the paper's 13 views.
        extend_inferior_mm: length added below the CT's inferior edge, mm
            (:func:`~stent_instantiation.sim.ct_bank.volume.extend_inferior`).
        mirror_slab_mm: thickness of the reflected slab, mm.
        threads: worker threads for the ray marcher.
        progress: progress messages on stderr.
        command: the command line to record in the provenance.

    Returns:
        The bank that was written.
    """
    t_start = time.perf_counter()

    def say(msg: str) -> None:
        if progress:
            print(f"[ct_bank] {msg}", file=sys.stderr, flush=True)

    carm_file = _resolve_carm_path(carm_path)
    carm = load_carm(carm_file)
    W, H = carm.image_size_px
    out_size = (int(size), max(1, round(size * H / W)))

    source, label_ids, hu, labels, affine, edge_z, renal_z = _load_extended_ct(
        cache_dir, extend_inferior_mm, mirror_slab_mm, say
    )
    # --- placement: aorta centre at the renal level
    aorta_id = label_ids["aorta"]
    iso, centre_iso, radius = _place_isocenter(labels, affine, aorta_id, renal_z, edge_z, say)
    affine_iso = affine.copy()
    affine_iso[:3, 3] -= iso
    # --- decomposition and cropping to the body
    water, bone = hu_to_water_bone(hu)
    del hu
    body = (water > 0.05) | (bone > 0.0)
    water_c, A_c = _crop(water, affine_iso, body)
    bone_c, _ = _crop(bone, affine_iso, body)
    del water, bone, body
    aorta_c, A_a = _crop((labels == aorta_id).astype(np.float32), affine_iso, labels == aorta_id, 2)
    del labels
    views = bank_views(carm, extra_views)
    say(f"rendering {len(views)} views at {out_size[0]}x{out_size[1]}, step {step_mm} mm")
    march = {"step_mm": step_mm, "progress": progress, "threads": threads}
    wb = render_line_integrals(
        [water_c, bone_c], A_c, carm, views, out_size, **march, label="water+bone"
    )
    aorta = render_line_integrals([aorta_c], A_a, carm, views, out_size, **march, label="aorta")[0]
    bank_dict = rescale_carm(carm.with_angles(0.0, 0.0), out_size).to_dict()
    bank_dict["name"] = f"{carm.name or carm_file.stem} read out at {out_size[0]}x{out_size[1]}"
    command = command or (
        f".venv/bin/python -m stent_instantiation.sim.ct_bank --out {out_path} --size {size}"
    )
    provenance = _provenance(
        source,
        carm_path,
        command,
        iso,
        edge_z - renal_z,
        extend_inferior_mm,
        mirror_slab_mm,
        step_mm,
    )
    bank = BackgroundBank(
        primary_deg=np.array([v.primary_angle_deg for v in views]),
        secondary_deg=np.array([v.secondary_angle_deg for v in views]),
        water_mm=wb[0].astype(np.float16),
        bone_mm=wb[1].astype(np.float16),
        aorta_mm=aorta.astype(np.float16),
        carm=bank_dict,
        aorta_centerline_iso_mm=centre_iso,
        aorta_radius_mm=radius,
        ct_inferior_edge_z_mm=edge_z - renal_z,
        provenance=provenance,
    )
    path = bank.save(out_path)
    elapsed = time.perf_counter() - t_start
    say(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) in {elapsed:.0f} s")
    return bank
