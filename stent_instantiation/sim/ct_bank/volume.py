"""The CT volume: reading it, removing its contrast, its HU decomposition, its extension.

Frames
------
NIfTI affines map voxel indices to *RAS+* millimetres: +x toward the patient's Right, +y
Anterior, +z Superior. This package's patient frame is DICOM *LPS*: +x toward the
patient's Left, +y Posterior, +z Superior. So ``affine_LPS = diag(-1, -1, 1, 1) @
affine_RAS`` (:func:`ras_to_lps`). Everything below uses LPS affines, ``p = A @ [i, j, k,
1]``. (This CT's axes are L, A, S: index i runs toward the patient's left, j anterior.)

Contrast
--------
The CT is contrast-enhanced (aorta ≈ 400 HU, kidneys ≈ 220 HU); fluoroscopy before an
angiogram is not. Voxels of the vessel and heart labels between 100 and 600 HU are set to
blood (40 HU) and kidney voxels in that range to 30 HU; denser voxels (calcification)
are kept (:func:`remove_contrast`). The aorta's own path length is rendered separately
(``aorta_mm``) so the simulator can fill it with contrast when it wants to.

HU decomposition
----------------
Each voxel is split into a water volume fraction ``w`` and a cortical-bone volume fraction
``b`` (two-material basis; air contributes nothing), piecewise linearly in HU
(:func:`hu_to_water_bone`):

* ``HU <= -1000``: ``w = 0, b = 0`` (air; also the -2048 padding outside the scan circle)
* ``-1000 < HU <= 100``: ``w = 1 + HU / 1000, b = 0`` (lung, fat, water, soft tissue:
  water at the density the HU implies)
* ``100 < HU <= 1600``: ``t = (HU - 100) / 1500``, ``w = 1.1 (1 - t), b = t``
  (trabecular bone, cartilage: a mix of soft tissue and cortical bone)
* ``HU > 1600``: ``w = 0, b = HU / 1600`` (denser than cortical bone: dense calcium,
  metal), with 1600 HU ≈ ICRU-44 cortical bone (1.92 g/cm³) at a ~70 keV effective energy.

The fractions are interpolated trilinearly along each ray and summed: ``water_mm = Σ w ·
Δs``, ``bone_mm = Σ b · Δs``.

Extension and centreline
------------------------
:func:`extend_inferior` continues the volume below its inferior edge with a reflected
copy of its lowest slab; :func:`aorta_centerline` follows the aorta label slice by slice.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy import ndimage

#: Knots of the HU -> (water, bone) decomposition (see the module docstring).
SOFT_TISSUE_HU = 100.0
CORTICAL_BONE_HU = 1600.0

#: Labels (structures.csv names) whose contrast enhancement is removed.
VESSEL_LABELS = (
    "aorta",
    "heart",
    "pulmonary_vein",
    "brachiocephalic_trunk",
    "subclavian_artery_right",
    "subclavian_artery_left",
    "common_carotid_artery_right",
    "common_carotid_artery_left",
    "brachiocephalic_vein_left",
    "brachiocephalic_vein_right",
    "atrial_appendage_left",
    "superior_vena_cava",
    "inferior_vena_cava",
    "portal_vein_and_splenic_vein",
    "iliac_artery_left",
    "iliac_artery_right",
    "iliac_vena_left",
    "iliac_vena_right",
)
KIDNEY_LABELS = ("kidney_right", "kidney_left")
LUNG_LABELS = (
    "lung_upper_lobe_left",
    "lung_lower_lobe_left",
    "lung_upper_lobe_right",
    "lung_middle_lobe_right",
    "lung_lower_lobe_right",
)


_RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def ras_to_lps(affine_ras: np.ndarray) -> np.ndarray:
    """``(4, 4)`` voxel -> LPS mm affine from a NIfTI voxel -> RAS+ mm affine."""
    return _RAS_TO_LPS @ np.asarray(affine_ras, dtype=float)


def read_structures(csv_path: str | Path) -> dict[str, int]:
    """Label names -> label numbers from diffdrr's ``structures.csv`` (columns structure, id)."""
    with open(csv_path, newline="", encoding="utf-8") as f:
        return {row["structure"]: int(row["id"]) for row in csv.DictReader(f)}


def load_ct(
    ct_path: str | Path, mask_path: str | Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read the CT and its label map.

    Returns:
        ``(hu (X, Y, Z) float32, labels (X, Y, Z) int16, affine_lps (4, 4))``; the affine
        maps voxel indices to patient LPS mm (converted from the files' RAS+ affines).

    Raises:
        ImportError: nibabel is not installed (only the bank builder needs it).
        ValueError: the two files do not share a grid.
    """
    try:
        import nibabel as nib  # only the builder needs it
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "building the background bank needs nibabel to read NIfTI files: "
            ".venv/bin/python -m pip install nibabel"
        ) from exc
    ct_img = nib.load(str(ct_path))
    mask_img = nib.load(str(mask_path))
    hu = np.asarray(ct_img.get_fdata(dtype=np.float32), dtype=np.float32)
    labels = np.rint(np.asarray(mask_img.dataobj)).astype(np.int16)
    if hu.shape != labels.shape:
        raise ValueError(f"CT shape {hu.shape} and label map shape {labels.shape} differ")
    if not np.allclose(ct_img.affine, mask_img.affine, atol=1e-3):
        raise ValueError("the CT and the label map have different affines")
    return hu, labels, ras_to_lps(ct_img.affine)


# ---------------------------------------------------------------------- CT processing


def hu_to_water_bone(
    hu: np.ndarray,
    *,
    soft_tissue_hu: float = SOFT_TISSUE_HU,
    cortical_bone_hu: float = CORTICAL_BONE_HU,
) -> tuple[np.ndarray, np.ndarray]:
    """Water and cortical-bone volume fractions of each voxel (see the module docstring).

    Args:
        hu: CT numbers, any shape.
        soft_tissue_hu: the knot below which a voxel is water at density ``1 + HU/1000``.
        cortical_bone_hu: the HU of cortical bone (fraction ``b = 1``).

    Returns:
        ``(water, bone)`` float32 arrays of ``hu``'s shape, >= 0.
    """
    h = np.asarray(hu, dtype=np.float32)
    s, c = np.float32(soft_tissue_hu), np.float32(cortical_bone_hu)
    if not 0.0 <= s < c:
        raise ValueError(
            f"need 0 <= soft_tissue_hu < cortical_bone_hu, got {soft_tissue_hu}, {cortical_bone_hu}"
        )
    w_soft = np.float32(1.0) + s / np.float32(1000.0)
    t = np.clip((h - s) / (c - s), 0.0, 1.0)
    water = np.where(h <= s, np.clip(1.0 + h / np.float32(1000.0), 0.0, None), w_soft * (1.0 - t))
    bone = np.where(h <= c, t, h / c)
    return water.astype(np.float32), bone.astype(np.float32)


def remove_contrast(
    hu: np.ndarray,
    labels: np.ndarray,
    label_ids: dict[str, int],
    *,
    low_hu: float = 100.0,
    high_hu: float = 600.0,
    blood_hu: float = 40.0,
    kidney_hu: float = 30.0,
) -> np.ndarray:
    """A copy of ``hu`` with the iodine enhancement of vessels and kidneys removed.

    Voxels of :data:`VESSEL_LABELS` (and :data:`KIDNEY_LABELS`) with ``low_hu < HU <
    high_hu`` become ``blood_hu`` (``kidney_hu``); denser ones (calcification) stay.
    """
    out = np.array(hu, dtype=np.float32, copy=True)
    enhanced = (out > low_hu) & (out < high_hu)
    vessel_ids = [label_ids[n] for n in VESSEL_LABELS if n in label_ids]
    kidney_ids = [label_ids[n] for n in KIDNEY_LABELS if n in label_ids]
    out[enhanced & np.isin(labels, vessel_ids)] = blood_hu
    out[enhanced & np.isin(labels, kidney_ids)] = kidney_hu
    return out


def _slice_axis(affine: np.ndarray) -> int:
    """The voxel axis that runs most nearly along patient z."""
    return int(np.argmax(np.abs(affine[2, :3])))


def _z_last_ascending(
    hu: np.ndarray, labels: np.ndarray, affine: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reorder the voxel axes so that axis 2 runs along patient z, superior-ward."""
    k = _slice_axis(affine)
    order = [i for i in range(3) if i != k] + [k]
    A = affine.copy()
    A[:, :3] = affine[:, order]
    hu = np.transpose(hu, order)
    labels = np.transpose(labels, order)
    if A[2, 2] < 0:
        n = hu.shape[2]
        A[:, 3] = A[:, 3] + (n - 1) * A[:, 2]
        A[:, 2] = -A[:, 2]
        hu = hu[:, :, ::-1]
        labels = labels[:, :, ::-1]
    return np.ascontiguousarray(hu), np.ascontiguousarray(labels), A


def _shift_slice(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """``a (X, Y)`` moved by whole voxels ``(di, dj)``, edges repeated (no wrap-around)."""
    X, Y = a.shape
    i = np.clip(np.arange(X) - di, 0, X - 1)
    j = np.clip(np.arange(Y) - dj, 0, Y - 1)
    return a[np.ix_(i, j)]


def extend_inferior(
    hu: np.ndarray,
    labels: np.ndarray,
    affine: np.ndarray,
    label_ids: dict[str, int],
    *,
    extend_mm: float = 180.0,
    mirror_slab_mm: float = 75.0,
    follow_label: int | None = None,
    follow_fit_mm: float = 40.0,
    follow_decay_mm: float = 60.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Extend the volume below its inferior edge with a reflected copy of its lowest slab.

    The slab of the lowest ``mirror_slab_mm`` is reflected about the inferior face, then
    back again, as often as needed to add ``extend_mm``. In the added slices lungs and
    ribs become soft tissue (20 and 40 HU, label 0); kidneys become fat (-90 HU, label 0)
    beyond the first reflection.

    A plain reflection would bend the anatomy back at the edge (the spine and aorta run
    obliquely). With ``follow_label`` (the aorta), each added slice is moved in-plane by
    whole voxels so that that label's centre continues the straight-line trend fitted
    over the lowest ``follow_fit_mm``, with the trend fading over ``follow_decay_mm``
    (``c(s) = c(0) + v · L · (1 - exp(-s / L))`` at depth ``s`` below the edge): the
    whole slice (spine, aorta, body) continues smoothly instead of kinking.

    Args:
        hu: ``(X, Y, Z)`` CT numbers.
        labels: ``(X, Y, Z)`` label map.
        affine: ``(4, 4)`` voxel -> patient LPS mm.
        label_ids: label names -> numbers (:func:`read_structures`).
        extend_mm: length added below the inferior face, mm.
        mirror_slab_mm: thickness of the reflected slab, mm.
        follow_label: the label whose centre the added slices follow (the aorta); None:
            a plain reflection.
        follow_fit_mm: the trend is fitted over this lowest part of the volume, mm.
        follow_decay_mm: the trend fades over this depth below the edge, mm.

    Returns:
        ``(hu, labels, affine, inferior_edge_z_mm)``: axis 2 then runs along patient z
        superior-ward, and ``inferior_edge_z_mm`` is the patient z of the original
        volume's inferior face (where the reflected part begins).
    """
    hu, labels, A = _z_last_ascending(hu, labels, affine)
    dz = float(np.linalg.norm(A[:3, 2]))
    edge_z = float((A @ np.array([0.0, 0.0, -0.5, 1.0]))[2])
    n_ext = math.ceil(max(extend_mm, 0.0) / dz)
    if n_ext == 0:
        return hu, labels, A, edge_z
    n_slab = max(1, min(math.ceil(mirror_slab_mm / dz), hu.shape[2]))
    m = np.arange(n_ext)  # m = 0 is the slice just below the original slice 0
    q = m % (2 * n_slab)
    src = np.where(q < n_slab, q, 2 * n_slab - 1 - q)
    ext_hu = hu[:, :, src].copy()
    ext_lab = labels[:, :, src].copy()
    lung = np.isin(ext_lab, [label_ids[n] for n in LUNG_LABELS if n in label_ids])
    rib_ids = [v for n, v in label_ids.items() if n.startswith("rib_") or n == "costal_cartilages"]
    rib = np.isin(ext_lab, rib_ids)
    kidney = np.isin(ext_lab, [label_ids[n] for n in KIDNEY_LABELS if n in label_ids])
    kidney &= (m >= n_slab)[None, None, :]
    ext_hu[lung] = 20.0
    ext_hu[rib] = 40.0
    ext_hu[kidney] = -90.0
    ext_lab[lung | rib | kidney] = 0
    if follow_label is not None:
        n_fit = max(2, min(math.ceil(follow_fit_mm / dz), n_slab))
        L = max(follow_decay_mm / dz, 1e-6)
        followed = labels[:, :, :n_slab] == follow_label
        _follow_trend(ext_hu, ext_lab, followed, src, n_slab, n_fit, L)
    hu = np.concatenate([ext_hu[:, :, ::-1], hu], axis=2)
    labels = np.concatenate([ext_lab[:, :, ::-1], labels], axis=2)
    A = A.copy()
    A[:, 3] = A[:, 3] - n_ext * A[:, 2]
    return hu, labels, A, edge_z


def _follow_trend(
    ext_hu: np.ndarray,
    ext_lab: np.ndarray,
    followed: np.ndarray,
    src: np.ndarray,
    n_slab: int,
    n_fit: int,
    decay_slices: float,
) -> None:
    """Move each added slice in-plane (whole voxels, in place) to continue a label's trend.

    Args:
        ext_hu: ``(X, Y, n_ext)`` added slices (slice ``m`` is ``m + 1`` below the edge).
        ext_lab: their labels.
        followed: ``(X, Y, n_slab)`` bool, the followed label in the reflected slab.
        src: ``(n_ext,)`` the original slice each added slice copies.
        n_slab: slices in the reflected slab.
        n_fit: lowest slices the straight-line trend is fitted over.
        decay_slices: the trend fades over this many slices.
    """
    centres = np.full((n_slab, 2), np.nan)
    for k in range(n_slab):
        ij = np.argwhere(followed[:, :, k])
        if ij.size:
            centres[k] = ij.mean(axis=0)
    fit = np.flatnonzero(~np.isnan(centres[:n_fit, 0]))
    if fit.size < 2 or np.isnan(centres[src, 0]).any():
        return
    slope = np.polyfit(fit.astype(float), centres[fit], 1)[0]  # voxels per slice up
    depth_slices = np.arange(src.size) + 1.0
    L = decay_slices
    target = centres[0] - slope[None, :] * (L * (1.0 - np.exp(-depth_slices / L)))[:, None]
    shift = np.rint(target - centres[src]).astype(int)
    for i in range(src.size):
        di, dj = int(shift[i, 0]), int(shift[i, 1])
        if di or dj:
            ext_hu[:, :, i] = _shift_slice(ext_hu[:, :, i], di, dj)
            ext_lab[:, :, i] = _shift_slice(ext_lab[:, :, i], di, dj)


def aorta_centerline(
    labels: np.ndarray,
    affine: np.ndarray,
    aorta_id: int,
    *,
    max_jump_mm: float = 8.0,
    max_area_growth: float = 2.5,
    smooth_mm: float = 7.5,
) -> tuple[np.ndarray, np.ndarray]:
    """The abdominal and descending thoracic aorta's centreline from a label map.

    Axial slices (axis 2, patient z ascending as :func:`extend_inferior` returns) are
    walked from the lowest one holding the label upward; in each, the connected piece of
    the label nearest to the previous centre is followed. The walk stops at the arch
    (the piece's centre jumps more than ``max_jump_mm`` or its area grows more than
    ``max_area_growth`` times the median so far) or where the label ends. Centres are
    smoothed along the walk (Gaussian, ``smooth_mm``); the radius is the equivalent
    circle of each cross-section, corrected for the vessel's tilt (``r = √(A cos θ / π)``).

    Returns:
        ``(points (k, 3) patient LPS mm, inferior to superior, radius_mm (k,))``.
    """
    A = np.asarray(affine, dtype=float)
    if _slice_axis(A) != 2 or A[2, 2] <= 0:
        raise ValueError("labels must have axis 2 along patient z, ascending (extend_inferior)")
    pixel_area = float(np.linalg.norm(np.cross(A[:3, 0], A[:3, 1])))
    in_plane = A[:2, :2]
    present = np.flatnonzero((labels == aorta_id).any(axis=(0, 1)))
    if present.size == 0:
        raise ValueError(f"label {aorta_id} (aorta) is absent from the label map")
    ks: list[int] = []
    centres: list[np.ndarray] = []
    areas: list[float] = []
    for k in range(int(present[0]), labels.shape[2]):
        pieces, n = ndimage.label(labels[:, :, k] == aorta_id)
        if n == 0:
            break
        index = np.arange(1, n + 1)
        com = np.array(ndimage.center_of_mass(np.ones_like(pieces), pieces, index))
        size = ndimage.sum_labels(np.ones_like(pieces), pieces, index) * pixel_area
        if not centres:
            j = int(np.argmax(size))
        else:
            dist = np.linalg.norm((com - centres[-1]) @ in_plane.T, axis=1)
            j = int(np.argmin(dist))
            if dist[j] > max_jump_mm or size[j] > max_area_growth * float(np.median(areas)):
                break
        ks.append(k)
        centres.append(com[j])
        areas.append(float(size[j]))
    ijk = np.column_stack([np.array(centres), np.array(ks, dtype=float)])
    pts = ijk @ A[:3, :3].T + A[:3, 3]
    dz = float(np.linalg.norm(A[:3, 2]))
    sigma = smooth_mm / dz
    smooth = pts.copy()
    smooth[:, :2] = ndimage.gaussian_filter1d(pts[:, :2], sigma, axis=0, mode="nearest")
    tangent = np.gradient(smooth, axis=0)
    cos_tilt = np.abs(tangent[:, 2]) / np.linalg.norm(tangent, axis=1)
    radius = np.sqrt(np.array(areas) * cos_tilt / math.pi)
    radius = ndimage.gaussian_filter1d(radius, sigma, mode="nearest")
    return smooth, radius


def _crop(
    volume: np.ndarray, affine: np.ndarray, keep: np.ndarray, margin: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The sub-volume holding every ``keep`` voxel (plus ``margin``) and its affine."""
    lo = []
    hi = []
    for axis in range(3):
        other = tuple(i for i in range(3) if i != axis)
        idx = np.flatnonzero(keep.any(axis=other))
        if idx.size == 0:
            raise ValueError("nothing to keep in the volume")
        lo.append(max(int(idx[0]) - margin, 0))
        hi.append(min(int(idx[-1]) + margin + 1, volume.shape[axis]))
    sub = volume[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    A = affine.copy()
    A[:, 3] = affine @ np.array([lo[0], lo[1], lo[2], 1.0])
    return np.ascontiguousarray(sub), A
