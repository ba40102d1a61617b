"""Ray marching through the CT: line integrals of volumes along every detector pixel's ray.

:func:`render_line_integrals` marches the ray from the focal spot through each detector
pixel centre (``geometry/carm.py`` geometry), clipped to the volume's box (voxels as
cubes, so the box is ``[-0.5, n - 0.5]`` in index space), with ``n = ceil(L / step_mm)``
samples at the midpoints of equal sub-intervals (so a constant volume integrates
exactly), trilinear ``scipy.ndimage.map_coordinates``, vectorised in chunks on a thread
pool. :func:`render_drr_views` gives the water- and bone-equivalent path lengths of a CT
(:func:`~stent_instantiation.sim.ct_bank.volume.hu_to_water_bone`).
"""

from __future__ import annotations

import itertools
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy import ndimage

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.progress import progress as progress_bar
from stent_instantiation.sim.background import rescale_carm
from stent_instantiation.sim.ct_bank.volume import (
    CORTICAL_BONE_HU,
    SOFT_TISSUE_HU,
    hu_to_water_bone,
)


def _pack(volumes: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Pairs of real volumes packed as complex64 (one interpolation pass for two maps)."""
    out = []
    for i in range(0, len(volumes), 2):
        if i + 1 < len(volumes):
            c = np.empty(volumes[i].shape, np.complex64)
            c.real = volumes[i]
            c.imag = volumes[i + 1]
            out.append(c)
        else:
            out.append(np.ascontiguousarray(volumes[i], dtype=np.float32))
    return out


def _march(
    packed: Sequence[np.ndarray],
    s_vox: np.ndarray,
    d_vox: np.ndarray,
    t_near: np.ndarray,
    step: np.ndarray,
    n_samp: np.ndarray,
    r0: int,
    r1: int,
) -> list[np.ndarray]:
    """Line integrals of rays ``r0:r1`` through each packed field (one list entry per map).

    Ray ``r`` is sampled at ``t_near[r] + (j + 0.5) step[r]`` mm for ``j < n_samp[r]``
    from the source ``s_vox`` (voxel index) along ``d_vox[r]`` (index per mm).
    """
    n = n_samp[r0:r1]
    total = int(n.sum())
    n_maps = sum(2 if np.iscomplexobj(f) else 1 for f in packed)
    if total == 0:
        return [np.zeros(r1 - r0, np.float32) for _ in range(n_maps)]
    ray = np.repeat(np.arange(r1 - r0), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    t = np.arange(total, dtype=float) - np.repeat(first, n) + 0.5
    t *= step[r0:r1][ray]
    t += t_near[r0:r1][ray]
    coords = s_vox[:, None] + d_vox[r0:r1][ray].T * t[None, :]
    del t
    out: list[np.ndarray] = []
    for field in packed:
        vals = ndimage.map_coordinates(field, coords, order=1, mode="nearest", prefilter=False)
        for part in [vals.real, vals.imag] if np.iscomplexobj(vals) else [vals]:
            sums = np.bincount(ray, weights=part, minlength=r1 - r0)
            out.append((sums * step[r0:r1]).astype(np.float32))
    return out


def _clip_rays(
    s_vox: np.ndarray, d_vox: np.ndarray, hi: np.ndarray, step_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each ray crosses the volume's box ``[-0.5, hi]`` (index space) and its samples.

    Args:
        s_vox: ``(3,)`` the source, voxel index.
        d_vox: ``(n, 3)`` voxel index change per mm along each ray.
        hi: ``(3,)`` the box's upper corner, ``shape - 0.5``.
        step_mm: largest sampling step, mm.

    Returns:
        ``(t_near (n,) mm, step (n,) mm, n_samp (n,) int64)``: the entry distance from the
        source, the ray's step and its number of samples (0: it misses the box).
    """
    lo = -0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - s_vox) / d_vox
        t2 = (hi - s_vox) / d_vox
    parallel = np.abs(d_vox) < 1e-12
    inside = (s_vox >= lo) & (s_vox <= hi)
    t_lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    t_near = np.maximum(t_lo.max(axis=1), 0.0)
    t_far = t_hi.min(axis=1)
    length = np.maximum(t_far - t_near, 0.0)
    n_samp = np.ceil(length / step_mm).astype(np.int64)
    n_samp[length <= 0] = 0
    step = np.where(n_samp > 0, length / np.maximum(n_samp, 1), 0.0)
    return t_near, step, n_samp


def _work_items(n_samp: np.ndarray, chunk_samples: int) -> list[tuple[int, int]]:
    """Contiguous runs ``(r0, r1)`` of rays holding about ``chunk_samples`` samples each."""
    n_rays = n_samp.size
    cum = np.cumsum(n_samp)
    cuts = np.searchsorted(cum, np.arange(chunk_samples, cum[-1], chunk_samples))
    bounds = np.unique(np.concatenate([[0], cuts + 1, [n_rays]]))
    bounds = bounds[bounds <= n_rays]
    return list(itertools.pairwise(bounds.tolist()))


def _camera_rays(geom: CArm, w: int, h: int) -> np.ndarray:
    """``(h · w, 3)`` unit ray directions through every pixel centre, camera frame."""
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    fx, fy = geom.f_px
    cu, cv = geom.principal_point_px
    dirs_cam = np.stack([(uu.ravel() - cu) / fx, (vv.ravel() - cv) / fy, np.ones(h * w)], axis=1)
    dirs_cam /= np.linalg.norm(dirs_cam, axis=1, keepdims=True)
    return dirs_cam


def render_line_integrals(
    volumes: Sequence[np.ndarray],
    affine: np.ndarray,
    carm: CArm,
    views: Sequence[CArm],
    out_size: tuple[int, int],
    step_mm: float = 1.0,
    progress: bool = True,
    *,
    threads: int | None = None,
    chunk_samples: int = 1_500_000,
    label: str = "rendering",
) -> np.ndarray:
    """Line integrals ``∫ f ds`` (unit of ``f`` × mm) of volumes along each pixel's ray.

    Args:
        volumes: ``n`` arrays ``(X, Y, Z)`` of one shape (e.g. material fractions).
        affine: ``(4, 4)`` voxel index -> isocenter/patient LPS mm.
        carm: the detector geometry (SID, SOD, pixel pitch, size, principal point); it is
            read out at ``out_size`` with :func:`~.background.rescale_carm`.
        views: the views to render; only their primary and secondary angles are used.
        out_size: ``(w, h)`` of the rendered maps, pixels.
        step_mm: largest sampling step along a ray, mm.
        progress: print a progress bar on stderr.
        threads: worker threads (default: the number of CPUs).
        chunk_samples: samples per work item (memory ≈ 60 bytes per sample).
        label: text in front of the progress bar.

    Returns:
        ``(n, V, h, w)`` float32.
    """
    if step_mm <= 0:
        raise ValueError(f"step_mm must be > 0, got {step_mm}")
    shape = np.shape(volumes[0])
    if any(np.shape(v) != shape for v in volumes) or len(shape) != 3:
        raise ValueError("volumes must be 3D arrays of one shape")
    w, h = int(out_size[0]), int(out_size[1])
    geom = rescale_carm(carm, (w, h))
    packed = _pack(volumes)
    n_out = len(volumes)
    A = np.asarray(affine, dtype=float)
    A_inv = np.linalg.inv(A)
    hi = np.asarray(shape, dtype=float) - 0.5
    result = np.zeros((n_out, len(views), h * w), np.float32)
    threads = threads or os.cpu_count() or 1
    bar = progress_bar(
        total=len(views) * h * w,
        desc=f"[ct_bank] {label}",
        file=sys.stderr if progress else None,
        unit="ray",
        unit_scale=True,
    )
    dirs_cam = _camera_rays(geom, w, h)

    with ThreadPoolExecutor(max_workers=threads) as pool, bar:
        for vi, view in enumerate(views):
            g = geom.with_angles(view.primary_angle_deg, view.secondary_angle_deg)
            R, _ = g.camera_from_isocenter()
            source = g.source_position_mm
            d_iso = dirs_cam @ R  # rows: R^T d_cam
            s_vox = A_inv[:3, :3] @ source + A_inv[:3, 3]
            d_vox = d_iso @ A_inv[:3, :3].T  # voxel index change per mm along the ray
            t_near, step, n_samp = _clip_rays(s_vox, d_vox, hi, step_mm)
            futures = []
            for a, b in _work_items(n_samp, chunk_samples):
                args = (packed, s_vox, d_vox, t_near, step, n_samp, a, b)
                futures.append((a, b, pool.submit(_march, *args)))
            bar.set_postfix_str(f"view {vi + 1}/{len(views)}", refresh=False)
            for a, b, fut in futures:
                for k, sums in enumerate(fut.result()):
                    result[k, vi, a:b] = sums
                bar.update(b - a)
    return result.reshape(n_out, len(views), h, w)


def render_drr_views(
    volume_hu: np.ndarray,
    affine: np.ndarray,
    carm: CArm,
    views: list[CArm],
    out_size: tuple[int, int],
    step_mm: float = 1.0,
    progress: bool = True,
    *,
    soft_tissue_hu: float = SOFT_TISSUE_HU,
    cortical_bone_hu: float = CORTICAL_BONE_HU,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Water- and bone-equivalent path lengths of a CT at each view.

    Args:
        volume_hu: ``(X, Y, Z)`` CT numbers (HU).
        affine: ``(4, 4)`` voxel index -> isocenter/patient LPS mm. (A NIfTI affine is
            RAS+: convert it with :func:`ras_to_lps` and translate it so that the
            intended isocenter is the origin.)
        carm: the detector geometry (see :func:`render_line_integrals`).
        views: the views (their angles), e.g. ``paper_views(carm)``.
        out_size: ``(w, h)`` pixels.
        step_mm: largest ray-marching step, mm.
        progress: progress bar on stderr.
        soft_tissue_hu: the soft-tissue knot of :func:`hu_to_water_bone`.
        cortical_bone_hu: the cortical-bone knot of :func:`hu_to_water_bone`.
        threads: worker threads.

    Returns:
        ``(water_mm (V, h, w), bone_mm (V, h, w))`` float32, mm.
    """
    water, bone = hu_to_water_bone(
        volume_hu, soft_tissue_hu=soft_tissue_hu, cortical_bone_hu=cortical_bone_hu
    )
    out = render_line_integrals(
        [water, bone], affine, carm, views, out_size, step_mm, progress, threads=threads
    )
    return out[0], out[1]
