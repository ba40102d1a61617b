"""Patient backgrounds for the X-ray simulator: what lies in the beam besides the stent graft.

A background is two maps over the detector, in millimetres of *basis material* crossed by
each pixel's central ray (source to pixel centre):

``water_mm``
    Water-equivalent path length: liquid water, density 1.0 g/cm³.
``bone_mm``
    Bone-equivalent path length: cortical bone (ICRU-44 cortical bone, 1.92 g/cm³).

The X-ray physics module turns them into the line integral of attenuation at each photon
energy, ``μ_water(E) · water_mm + μ_bone(E) · bone_mm`` (two-material basis decomposition:
any tissue is modelled as a mix of water and cortical bone with the same attenuation).

Two sources of backgrounds:

* :class:`BackgroundBank` — digitally reconstructed radiographs of a real CT of the abdomen
  and lower chest, pre-rendered at a set of C-arm views by
  :mod:`stent_instantiation.sim.ct_bank` and shipped as
  ``stent_instantiation/data/background_bank.npz`` (see ``docs/anatomy.md``). Load it with
  :func:`load_bank` and draw with :meth:`BackgroundBank.sample`; loading and sampling need
  only numpy and opencv.
* :func:`procedural_background` — synthetic anatomy that needs no data: a smooth body
  thickness, a vertebral column, optional ribs, pelvis rims, bowel gas and straight
  phantom holders, placed in 3D and projected with the C-arm's geometry.

Frames and pixels follow :mod:`stent_instantiation.geometry.carm`: pixel ``(u, v)`` is (column,
row), the image is the raw image as seen from the X-ray source (in the AP view a point on
the patient's left is at smaller ``u``), patient frame DICOM LPS with origin at the
isocenter. Nothing here mirrors images: anatomy has a side.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stent_instantiation.geometry.carm import CArm

__all__ = [
    "BANK_FORMAT_VERSION",
    "DEFAULT_BANK_PATH",
    "PROCEDURAL_KINDS",
    "REBUILD_COMMAND",
    "Background",
    "BackgroundBank",
    "load_bank",
    "procedural_background",
    "rescale_carm",
]

#: The shipped bank (built by :mod:`stent_instantiation.sim.ct_bank`).
DEFAULT_BANK_PATH: Path = Path(__file__).resolve().parent.parent / "data" / "background_bank.npz"

#: The command that rebuilds the shipped bank (run from the repository root).
REBUILD_COMMAND = (
    ".venv/bin/python -m stent_instantiation.sim.ct_bank "
    "--out stent_instantiation/data/background_bank.npz"
)

#: Version of the ``.npz`` layout written by :meth:`BackgroundBank.save`.
BANK_FORMAT_VERSION = 1

#: The kinds :func:`procedural_background` knows.
PROCEDURAL_KINDS = ("abdomen", "phantom", "flat")

#: ``aorta_mm`` above this (mm) is "the aorta projects here" (:attr:`Background.aorta_mask`).
AORTA_MASK_THRESHOLD_MM = 1.0


# ---------------------------------------------------------------------- background


@dataclass(frozen=True, eq=False)
class Background:
    """Basis-material path lengths over one detector image.

    Attributes:
        water_mm: ``(H, W)`` float32, water-equivalent path length along each pixel's
            central ray, mm, >= 0.
        bone_mm: ``(H, W)`` float32, cortical-bone-equivalent path length, mm, >= 0.
        aorta_mm: ``(H, W)`` float32 or None: path length through the aortic lumen, mm
            (already counted in ``water_mm`` as blood). A simulator that fills the aorta
            with contrast adds ``μ_iodine_mix(E) · aorta_mm``. None when unknown
            (procedural backgrounds other than ``"phantom"``).
        description: where the background came from (bank view, procedural kind), text.

    ``H, W`` are the C-arm's ``image_size_px[1], image_size_px[0]``.
    """

    water_mm: np.ndarray
    bone_mm: np.ndarray
    aorta_mm: np.ndarray | None = None
    description: str = ""

    def __post_init__(self) -> None:
        water = np.ascontiguousarray(self.water_mm, dtype=np.float32)
        bone = np.ascontiguousarray(self.bone_mm, dtype=np.float32)
        if water.ndim != 2 or bone.shape != water.shape:
            raise ValueError(
                f"water_mm and bone_mm must be 2D arrays of one shape, got {water.shape} "
                f"and {bone.shape}"
            )
        object.__setattr__(self, "water_mm", water)
        object.__setattr__(self, "bone_mm", bone)
        if self.aorta_mm is not None:
            aorta = np.ascontiguousarray(self.aorta_mm, dtype=np.float32)
            if aorta.shape != water.shape:
                raise ValueError(f"aorta_mm must have shape {water.shape}, got {aorta.shape}")
            object.__setattr__(self, "aorta_mm", aorta)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` in pixels."""
        return self.water_mm.shape  # type: ignore[return-value]

    @property
    def aorta_mask(self) -> np.ndarray | None:
        """``(H, W)`` bool: where the contrast-fillable aorta projects (None if unknown)."""
        if self.aorta_mm is None:
            return None
        return self.aorta_mm > AORTA_MASK_THRESHOLD_MM

    def line_integral(self, mu_water_per_mm: float, mu_bone_per_mm: float) -> np.ndarray:
        """``(H, W)`` float32 ``μ_w · water_mm + μ_b · bone_mm`` (dimensionless).

        Args:
            mu_water_per_mm: linear attenuation coefficient of water at one energy, 1/mm.
            mu_bone_per_mm: linear attenuation coefficient of cortical bone, 1/mm.
        """
        return (
            np.float32(mu_water_per_mm) * self.water_mm + np.float32(mu_bone_per_mm) * self.bone_mm
        )


# ---------------------------------------------------------------------- geometry helpers


def rescale_carm(carm: CArm, size: tuple[int, int]) -> CArm:
    """The same C-arm read out at another detector resolution ``size = (w, h)`` pixels.

    The detector's physical extent is kept: the pixel pitch becomes
    ``pixel_spacing_mm * W / w`` (and ``* H / h``), and the principal point moves with the
    pixel-centre convention, ``c' = (c + 0.5) * w / W - 0.5``.
    """
    w, h = int(size[0]), int(size[1])
    W, H = carm.image_size_px
    d = carm.to_dict()
    d["image_size_px"] = [w, h]
    d["pixel_spacing_mm"] = [carm.pixel_spacing_mm[0] * W / w, carm.pixel_spacing_mm[1] * H / h]
    d["principal_point_px"] = [
        (carm.principal_point_px[0] + 0.5) * w / W - 0.5,
        (carm.principal_point_px[1] + 0.5) * h / H - 0.5,
    ]
    return CArm.from_dict(d, source=carm.source)


def _view_direction(primary_deg: np.ndarray, secondary_deg: np.ndarray) -> np.ndarray:
    """``(..., 3)`` unit isocenter-to-detector directions for the angles (carm.py formula)."""
    a = np.radians(np.asarray(primary_deg, dtype=float))
    b = np.radians(np.asarray(secondary_deg, dtype=float))
    return np.stack([np.sin(a) * np.cos(b), -np.cos(a) * np.cos(b), np.sin(b)], axis=-1)


def _px_per_mm_at_isocenter(carm: CArm) -> np.ndarray:
    """``(2,)`` image scale of the isocenter plane, pixels per mm (columns, rows)."""
    return carm.f_px / carm.source_to_isocenter_mm


# ---------------------------------------------------------------------- bank


@dataclass(frozen=True, eq=False)
class BackgroundBank:
    """Pre-rendered CT backgrounds at ``V`` C-arm views (see :mod:`~.ct_bank`).

    Attributes:
        primary_deg: ``(V,)`` primary angle of each view, degrees (LAO +, RAO -).
        secondary_deg: ``(V,)`` secondary angle, degrees (CRAN +, CAUD -).
        water_mm: ``(V, h, w)`` float16/float32 water-equivalent path lengths, mm.
        bone_mm: ``(V, h, w)`` cortical-bone-equivalent path lengths, mm.
        aorta_mm: ``(V, h, w)`` path length through the aorta label, mm.
        carm: the C-arm file's keys (plain values) of the geometry the views were rendered
            with, at the bank's resolution ``(w, h)``; the angles in it are those of view 0.
        aorta_centerline_iso_mm: ``(k, 3)`` the aorta's centreline in the isocenter
            (patient, LPS) frame, mm, smoothed, ordered from inferior to superior.
        aorta_radius_mm: ``(k,)`` equivalent-circle lumen radius at each centreline point, mm.
        ct_inferior_edge_z_mm: patient-frame z (mm) of the CT's inferior edge. Anatomy
            below it is a reflected copy of the lowest slab of the CT, not measured data.
        provenance: where the data came from and how the bank was made (text values).
    """

    primary_deg: np.ndarray
    secondary_deg: np.ndarray
    water_mm: np.ndarray
    bone_mm: np.ndarray
    aorta_mm: np.ndarray
    carm: Mapping[str, Any]
    aorta_centerline_iso_mm: np.ndarray
    aorta_radius_mm: np.ndarray
    ct_inferior_edge_z_mm: float = -math.inf
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = np.asarray(self.primary_deg, dtype=float).reshape(-1)
        s = np.asarray(self.secondary_deg, dtype=float).reshape(-1)
        V = p.size
        if s.size != V:
            raise ValueError(f"primary_deg has {V} views, secondary_deg {s.size}")
        for name in ("water_mm", "bone_mm", "aorta_mm"):
            a = np.asarray(getattr(self, name))
            if a.ndim != 3 or a.shape[0] != V:
                raise ValueError(f"{name} must have shape (V={V}, h, w), got {a.shape}")
            if a.shape != np.shape(self.water_mm):
                raise ValueError(f"{name} has shape {a.shape}, water_mm {np.shape(self.water_mm)}")
        c = np.asarray(self.aorta_centerline_iso_mm, dtype=float)
        r = np.asarray(self.aorta_radius_mm, dtype=float).reshape(-1)
        if c.ndim != 2 or c.shape[1] != 3 or r.size != c.shape[0]:
            raise ValueError(
                f"aorta_centerline_iso_mm must be (k, 3) with aorta_radius_mm (k,), got "
                f"{c.shape} and {r.shape}"
            )
        object.__setattr__(self, "primary_deg", p)
        object.__setattr__(self, "secondary_deg", s)
        object.__setattr__(self, "aorta_centerline_iso_mm", c)
        object.__setattr__(self, "aorta_radius_mm", r)
        object.__setattr__(self, "carm", dict(self.carm))
        object.__setattr__(self, "provenance", dict(self.provenance))
        bank = self.bank_carm  # validates the geometry
        if (bank.width, bank.height) != (self.water_mm.shape[2], self.water_mm.shape[1]):
            raise ValueError(
                f"carm image_size_px {list(bank.image_size_px)} does not match the maps' "
                f"(w, h) = {(self.water_mm.shape[2], self.water_mm.shape[1])}"
            )

    # -------------------------------------------------------------- properties

    @property
    def n_views(self) -> int:
        """Number of views ``V``."""
        return int(self.primary_deg.size)

    @property
    def bank_carm(self) -> CArm:
        """The rendering geometry as a :class:`CArm` (at the bank's resolution)."""
        return CArm.from_dict(self.carm, source="<background bank>")

    def view_carm(self, index: int) -> CArm:
        """The rendering geometry of view ``index`` (bank resolution)."""
        return self.bank_carm.with_angles(
            float(self.primary_deg[index]), float(self.secondary_deg[index])
        )

    def nearest_view(self, carm: CArm) -> tuple[int, float]:
        """``(index, angle_deg)``: the view whose viewing direction is closest to ``carm``'s.

        The distance is the angle between the isocenter-to-detector directions.
        """
        dirs = _view_direction(self.primary_deg, self.secondary_deg)
        d = _view_direction(np.array(carm.primary_angle_deg), np.array(carm.secondary_angle_deg))
        cosines = np.clip(dirs @ d, -1.0, 1.0)
        i = int(np.argmax(cosines))
        return i, float(np.degrees(np.arccos(cosines[i])))

    # -------------------------------------------------------------- sampling

    def sample(
        self,
        carm: CArm,
        rng: np.random.Generator,
        jitter: bool = True,
        *,
        max_shift_px: float = 4.0,
        max_intensity_change: float = 0.10,
    ) -> Background:
        """A background for ``carm``: the nearest view, resampled to ``carm``'s detector.

        The view nearest to ``carm``'s angles (:meth:`nearest_view`) is resampled with one
        affine warp (bilinear) about the principal points: a bank pixel at offset ``δ``
        from the bank's principal point lands at ``(m_target / m_bank) · δ`` from
        ``carm``'s, where ``m = f_px / source_to_isocenter_mm`` is the image scale of the
        isocenter plane (pixels per mm). So the anatomy at the isocenter keeps its size in
        mm whatever the target's resolution, pixel pitch, SID or SOD. This is exact for the
        isocenter plane and approximate elsewhere: a bank rendered for one geometry is
        reused for another, with the bank's perspective (depth magnification) and the
        nearest view's angles (up to half the bank's angular step off). Outside the bank's
        field of view the edge values are repeated.

        Args:
            carm: the target geometry (image size, intrinsics, angles).
            rng: the random generator; the only source of randomness.
            jitter: add a random shift of up to ``max_shift_px`` pixels in u and v and
                scale ``water_mm`` and ``bone_mm`` each by a factor within
                ``1 ± max_intensity_change``. No flips: anatomy has a side.
            max_shift_px: largest shift per axis, target pixels.
            max_intensity_change: largest relative change of each map's scale.

        Returns:
            A :class:`Background` of shape ``(carm.height, carm.width)`` with ``aorta_mm``.
        """
        index, mismatch_deg = self.nearest_view(carm)
        bank = self.bank_carm
        scale = _px_per_mm_at_isocenter(carm) / _px_per_mm_at_isocenter(bank)  # target/bank
        shift = np.zeros(2)
        gains = np.ones(2)
        if jitter:
            shift = rng.uniform(-max_shift_px, max_shift_px, size=2)
            gains = 1.0 + rng.uniform(-max_intensity_change, max_intensity_change, size=2)
        stack = np.stack(
            [self.water_mm[index], self.bone_mm[index], self.aorta_mm[index]], axis=-1
        ).astype(np.float32)
        if np.any(scale < 0.8):  # shrinking: low-pass first so bilinear does not alias
            sigma = 0.5 * np.sqrt(np.maximum(1.0 / np.minimum(scale, 1.0) ** 2 - 1.0, 0.0))
            stack = cv2.GaussianBlur(stack, (0, 0), sigmaX=sigma[0] + 1e-3, sigmaY=sigma[1] + 1e-3)
        cu_t, cv_t = carm.principal_point_px
        cu_b, cv_b = bank.principal_point_px
        # inverse map (target pixel -> bank pixel)
        M = np.array(
            [
                [1.0 / scale[0], 0.0, cu_b - (cu_t + shift[0]) / scale[0]],
                [0.0, 1.0 / scale[1], cv_b - (cv_t + shift[1]) / scale[1]],
            ]
        )
        warped = cv2.warpAffine(
            stack,
            M,
            (carm.width, carm.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        warped = np.maximum(warped, 0.0)
        description = (
            f"background bank view {index} (primary {self.primary_deg[index]:+.0f}°, "
            f"secondary {self.secondary_deg[index]:+.0f}°) for requested "
            f"(primary {carm.primary_angle_deg:+.1f}°, secondary {carm.secondary_angle_deg:+.1f}°),"
            f" {mismatch_deg:.1f}° off; scale {scale[0]:.3f}"
            + (
                f"; jitter shift ({shift[0]:+.2f}, {shift[1]:+.2f}) px, gains water "
                f"{gains[0]:.3f} bone {gains[1]:.3f}"
                if jitter
                else ""
            )
        )
        return Background(
            water_mm=warped[..., 0] * np.float32(gains[0]),
            bone_mm=warped[..., 1] * np.float32(gains[1]),
            aorta_mm=warped[..., 2],
            description=description,
        )

    # -------------------------------------------------------------- files

    def save(self, path: str | Path) -> Path:
        """Write the bank as a compressed ``.npz`` (maps as float16); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            format_version=np.array(BANK_FORMAT_VERSION),
            primary_deg=self.primary_deg.astype(np.float64),
            secondary_deg=self.secondary_deg.astype(np.float64),
            water_mm=np.asarray(self.water_mm).astype(np.float16),
            bone_mm=np.asarray(self.bone_mm).astype(np.float16),
            aorta_mm=np.asarray(self.aorta_mm).astype(np.float16),
            carm_json=np.array(json.dumps(self.carm, sort_keys=True)),
            aorta_centerline_iso_mm=self.aorta_centerline_iso_mm.astype(np.float64),
            aorta_radius_mm=self.aorta_radius_mm.astype(np.float64),
            ct_inferior_edge_z_mm=np.array(float(self.ct_inferior_edge_z_mm)),
            provenance_json=np.array(json.dumps(self.provenance, sort_keys=True, indent=1)),
        )
        return path


def load_bank(path: str | Path | None = None) -> BackgroundBank:
    """Load a background bank (default: the shipped ``stent_instantiation/data`` one).

    Raises:
        FileNotFoundError: the file is absent; the message names the rebuild command.
        ValueError: the file is not a background bank of a known format version.
    """
    p = DEFAULT_BANK_PATH if path is None else Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"background bank not found: {p}. Rebuild it from the repository root with: "
            f"{REBUILD_COMMAND} (needs nibabel and a network connection to PyPI the first "
            "time; see docs/anatomy.md)"
        )
    with np.load(p, allow_pickle=False) as z:
        keys = set(z.files)
        required = {
            "format_version",
            "primary_deg",
            "secondary_deg",
            "water_mm",
            "bone_mm",
            "aorta_mm",
            "carm_json",
            "aorta_centerline_iso_mm",
            "aorta_radius_mm",
        }
        missing = sorted(required - keys)
        if missing:
            raise ValueError(f"{p}: not a background bank (missing {', '.join(missing)})")
        version = int(z["format_version"])
        if version != BANK_FORMAT_VERSION:
            raise ValueError(
                f"{p}: background bank format version {version}, this code reads "
                f"{BANK_FORMAT_VERSION}; rebuild it with: {REBUILD_COMMAND}"
            )
        return BackgroundBank(
            primary_deg=z["primary_deg"],
            secondary_deg=z["secondary_deg"],
            water_mm=z["water_mm"],
            bone_mm=z["bone_mm"],
            aorta_mm=z["aorta_mm"],
            carm=json.loads(str(z["carm_json"])),
            aorta_centerline_iso_mm=z["aorta_centerline_iso_mm"],
            aorta_radius_mm=z["aorta_radius_mm"],
            ct_inferior_edge_z_mm=float(z["ct_inferior_edge_z_mm"])
            if "ct_inferior_edge_z_mm" in keys
            else -math.inf,
            provenance=json.loads(str(z["provenance_json"])) if "provenance_json" in keys else {},
        )


# ---------------------------------------------------------------------- procedural


class _Projector:
    """The C-arm's projection plus the helpers the procedural primitives need.

    Primitives are rendered with the *local* parallel-projection approximation: a shape
    centred at ``c`` is imaged with the ray direction and magnification of the ray through
    ``c`` (exact at its centre; the beam diverges by under 10° over a 512-px detector).
    """

    def __init__(self, carm: CArm) -> None:
        self.carm = carm
        self.W, self.H = carm.image_size_px
        self.P = carm.projection_matrix()
        C = carm.camera_axes_in_isocenter()
        self.e1, self.e2, self.d = C[:, 0], C[:, 1], C[:, 2]  # image u, image v, ray
        self.frame = np.ascontiguousarray(C.T)
        self.f = carm.f_px
        self.m_iso = _px_per_mm_at_isocenter(carm)
        self.pp = np.asarray(carm.principal_point_px, dtype=float)

    def project(self, points_iso_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (n, 2) px, scale (n, 2) px per mm)`` of ``(n, 3)`` isocenter-frame points."""
        p = np.atleast_2d(np.asarray(points_iso_mm, dtype=float))
        h = p @ self.P[:, :3].T + self.P[:, 3]
        z = h[:, 2:3]
        return h[:, :2] / z, self.f[None, :] / z

    def add_quadric(
        self,
        out: np.ndarray,
        center: np.ndarray,
        semi_axes_mm: tuple[float, float, float],
        weight: float,
        rotation: np.ndarray | None = None,
        z_half_mm: float | None = None,
        z_soft_mm: float = 1.0,
    ) -> None:
        """Add ``weight ×`` the chord length (mm) through an ellipsoid to ``out (H, W)``.

        ``semi_axes_mm`` are along the columns of ``rotation`` (patient frame; default
        identity: x, y, z). ``z_half_mm`` turns it into a vertical elliptic cylinder of
        half-height ``z_half_mm`` (the third semi-axis is then ignored), with edges
        softened over ``z_soft_mm``; the height is cut at the ray's mid-chord point.

        For an ellipsoid ``xᵀ M x <= 1`` and rays ``x = q₁ e₁ + q₂ e₂ + t d`` the chord is
        ``(2 / √α) √(1 - qᵀ N q)`` with ``α = dᵀ M d``, ``g = [e₁ᵀ M d, e₂ᵀ M d]``,
        ``N = Q - g gᵀ / α``, ``Q_ij = e_iᵀ M e_j``.
        """
        center = np.asarray(center, dtype=float)
        a = np.asarray(semi_axes_mm, dtype=float)
        inv_sq = 1.0 / (a * a)
        if z_half_mm is not None:
            inv_sq[2] = 0.0
        if rotation is None:
            Rm = None
            M = np.diag(inv_sq)
        else:
            Rm = np.asarray(rotation, dtype=float)
            M = (Rm * inv_sq) @ Rm.T
        E = self.frame  # (3, 3): rows e1, e2, d
        F = E @ M @ E.T  # the quadric in (q1, q2, t) coordinates
        alpha = float(F[2, 2])
        if alpha < 1e-9:
            return  # ray along an infinite cylinder's axis: nothing sensible to add
        g = F[:2, 2]
        N = F[:2, :2] - np.outer(g, g) / alpha
        h = self.P @ np.append(center, 1.0)
        u_c, v_c = h[0] / h[2], h[1] / h[2]
        s = self.f / h[2]  # px per mm at the shape's depth
        if z_half_mm is None:
            # the projected ellipse qᵀ N q <= 1 has half extents sqrt(diag(N⁻¹)) (mm)
            det = N[0, 0] * N[1, 1] - N[0, 1] ** 2
            if det <= 0.0:
                return
            half = np.sqrt(np.array([N[1, 1], N[0, 0]]) / det) * s + 1.5
            u0, u1 = int(u_c - half[0]), int(u_c + half[0]) + 2
            v0, v1 = int(v_c - half[1]), int(v_c + half[1]) + 2
        else:
            ext = a.copy()
            ext[2] = z_half_mm + 2.0 * z_soft_mm
            offsets = _CORNER_SIGNS * ext
            corners = center + (offsets if Rm is None else offsets @ Rm.T)
            hc = corners @ self.P[:, :3].T + self.P[:, 3]
            uc, vc = hc[:, 0] / hc[:, 2], hc[:, 1] / hc[:, 2]
            u0, u1 = math.floor(uc.min()) - 1, math.ceil(uc.max()) + 2
            v0, v1 = math.floor(vc.min()) - 1, math.ceil(vc.max()) + 2
        u0, u1 = max(u0, 0), min(u1, self.W)
        v0, v1 = max(v0, 0), min(v1, self.H)
        if u0 >= u1 or v0 >= v1:
            return
        q1 = ((np.arange(u0, u1, dtype=np.float32) - np.float32(u_c)) / np.float32(s[0]))[None, :]
        q2 = ((np.arange(v0, v1, dtype=np.float32) - np.float32(v_c)) / np.float32(s[1]))[:, None]
        n00, n01, n11 = float(N[0, 0]), float(2.0 * N[0, 1]), float(N[1, 1])
        form = (n00 * q1) * q1 + (n11 * q2) * q2
        if abs(n01) > 1e-12:
            form += (n01 * q1) * q2
        chord = np.sqrt(np.maximum(1.0 - form, 0.0))
        scale = float(weight) * 2.0 / math.sqrt(alpha)
        if z_half_mm is not None:
            # z of the ray's mid-chord point: q1 e1z + q2 e2z + t_mid dz, t_mid = -gᵀq / α
            k1 = float(self.e1[2] - g[0] * self.d[2] / alpha)
            k2 = float(self.e2[2] - g[1] * self.d[2] / alpha)
            dz = k1 * q1 + k2 * q2
            inv_soft = 0.5 / max(z_soft_mm, 1e-6)
            window = np.clip(0.5 + (float(z_half_mm) - np.abs(dz)) * inv_soft, 0.0, 1.0)
            chord = chord * window
        out[v0:v1, u0:u1] += scale * chord

    def add_hollow(
        self,
        out: np.ndarray,
        center: np.ndarray,
        semi_axes_mm: tuple[float, float, float],
        shell_mm: float,
        shell_weight: float,
        core_weight: float,
        rotation: np.ndarray | None = None,
        z_half_mm: float | None = None,
    ) -> None:
        """A shape with a cortical shell of ``shell_mm`` and a core of another density."""
        self.add_quadric(out, center, semi_axes_mm, shell_weight, rotation, z_half_mm)
        inner = tuple(max(x - shell_mm, 0.3) for x in semi_axes_mm)
        self.add_quadric(
            out,
            center,
            inner,  # type: ignore[arg-type]
            core_weight - shell_weight,
            rotation,
            None if z_half_mm is None else max(z_half_mm - shell_mm, 0.3),
        )

    def polyline(
        self,
        canvas: np.ndarray,
        points_iso_mm: np.ndarray,
        width_mm: float,
        value: float,
        factor: int,
    ) -> None:
        """Draw a projected 3D polyline, ``width_mm`` wide at its depth, on a canvas that is
        ``factor`` times coarser than the image (anti-aliased, additive via max)."""
        uv, s = self.project(points_iso_mm)
        pts = np.round(((uv + 0.5) / factor - 0.5) * 16).astype(np.int32)  # 4 fractional bits
        thick = max(round(width_mm * float(np.mean(s)) / factor), 1)
        layer = np.zeros_like(canvas)
        cv2.polylines(layer, [pts.reshape(-1, 1, 2)], False, float(value), thick, cv2.LINE_AA, 4)
        np.maximum(canvas, layer, out=canvas)


_CORNER_SIGNS = np.array([[i, j, k] for i in (-1.0, 1.0) for j in (-1.0, 1.0) for k in (-1.0, 1.0)])


def _low_frequency_field(
    rng: np.random.Generator, shape: tuple[int, int], cells: int
) -> np.ndarray:
    """``(H, W)`` float32 smooth noise with zero mean, unit-ish amplitude, ``cells`` lobes."""
    grid = rng.standard_normal((cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _coin(rng: np.random.Generator, value: bool | None, p: float) -> bool:
    """``value`` if given, else a random draw with probability ``p`` (always draws once)."""
    draw = bool(rng.random() < p)
    return draw if value is None else bool(value)


def procedural_background(
    carm: CArm,
    rng: np.random.Generator,
    *,
    kind: str = "abdomen",
    tissue_mm: tuple[float, float] = (150.0, 300.0),
    spine: bool = True,
    ribs: bool | None = None,
    pelvis: bool | None = None,
    gas: bool | None = None,
    holders: int | None = None,
) -> Background:
    """A synthetic background for ``carm``'s view, image size and magnification.

    Shapes are placed in the patient (isocenter, LPS) frame around an aorta at the
    isocenter and projected with ``carm`` (local parallel approximation per shape), so
    sizes in mm, sides and view angles are right: the spine lies posterior and to the
    patient's right of the isocenter and moves across the image as the primary angle
    changes.

    Kinds:
        ``"abdomen"``: an elliptic body (water-equivalent thickness at the centre drawn
        from ``tissue_mm``, thinner toward the flanks, thicker in lateral views) with
        smooth low-frequency variation; a lumbar/lower-thoracic vertebral column
        (vertebral bodies with cortical shell and endplates, pedicles, spinous and
        transverse processes: about 5–40 mm bone-equivalent, up to ~50 where parts
        overlap in oblique views); optionally lower ribs, iliac
        wings with their crests, bowel gas pockets and straight holder bars.
        ``"phantom"``: the paper's bench set-up: a 3D-printed aneurysm phantom (a hollow
        resin tube with a fusiform bulge along the patient z axis through the isocenter)
        on a thin support, with 1–3 holder bars; no bone; ``aorta_mm`` is its lumen.
        ``"flat"``: a uniform water layer of the mean of ``tissue_mm``; no bone.

    Args:
        carm: the target geometry (image size, intrinsics, angles).
        rng: the only source of randomness; equal seeds give equal backgrounds.
        kind: one of :data:`PROCEDURAL_KINDS`.
        tissue_mm: ``(low, high)`` water-equivalent thickness at the body centre, mm.
        spine: draw the vertebral column (``"abdomen"``).
        ribs, pelvis, gas: draw them; None: decide at random.
        holders: number of straight holder bars; None: at random (0–2 for ``"abdomen"``,
            1–3 for ``"phantom"``).

    Returns:
        :class:`Background` of shape ``(carm.height, carm.width)``, float32, >= 0.
    """
    if kind not in PROCEDURAL_KINDS:
        raise ValueError(f"kind must be one of {', '.join(PROCEDURAL_KINDS)}, got {kind!r}")
    lo, hi = float(tissue_mm[0]), float(tissue_mm[1])
    if not (0.0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"tissue_mm must be (low, high) with 0 <= low <= high, got {tissue_mm!r}")
    H, W = carm.height, carm.width
    if kind == "flat":
        water = np.full((H, W), 0.5 * (lo + hi), dtype=np.float32)
        return Background(water, np.zeros((H, W), np.float32), None, "procedural flat")
    proj = _Projector(carm)
    if kind == "phantom":
        return _phantom(proj, rng, holders)
    return _abdomen(proj, rng, lo, hi, spine, ribs, pelvis, gas, holders)


def _body_chord(
    proj: _Projector, A: float, B: float, cx: float, cy: float, u: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """``(len(v), len(u))`` chord (mm) through a vertical elliptic cylinder (the body).

    Semi-axes ``A`` (lateral, patient x) and ``B`` (AP, patient y), axis through
    ``(cx, cy)`` (mm); evaluated at pixel coordinates ``u`` (columns) and ``v`` (rows)
    with the parallel approximation at the isocenter's magnification.
    """
    q1 = ((u - proj.pp[0]) / proj.m_iso[0])[None, :]
    q2 = ((v - proj.pp[1]) / proj.m_iso[1])[:, None]
    inv = np.array([1.0 / A**2, 1.0 / B**2])
    d = proj.d[:2]
    alpha = float(np.sum(inv * d * d))
    if alpha < 1e-9:
        return np.full((v.size, u.size), 2.0 * B, dtype=np.float32)
    # c = q1 e1 + q2 e2 - centre, axial components only
    c0 = q1 * proj.e1[0] + q2 * proj.e2[0] - cx
    c1 = q1 * proj.e1[1] + q2 * proj.e2[1] - cy
    b = inv[0] * c0 * d[0] + inv[1] * c1 * d[1]
    cq = inv[0] * c0 * c0 + inv[1] * c1 * c1 - 1.0
    disc = np.maximum(b * b - alpha * cq, 0.0)
    return (2.0 * np.sqrt(disc) / alpha).astype(np.float32)


def _holders(
    proj: _Projector, rng: np.random.Generator, n: int, water: np.ndarray, bone: np.ndarray
) -> None:
    """Straight bars across the image (3D-printed holders, clamps): high-contrast strips."""
    H, W = proj.H, proj.W
    m = float(np.mean(proj.m_iso))
    for _ in range(n):
        angle = rng.uniform(0.0, math.pi)
        offset = rng.uniform(-0.4, 0.4) * min(H, W)
        width_px = max(rng.uniform(5.0, 20.0) * m, 2.0)
        w_mm = rng.uniform(10.0, 40.0)
        b_mm = rng.uniform(0.0, 8.0) if rng.random() < 0.5 else 0.0
        c = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
        n_vec = np.array([-math.sin(angle), math.cos(angle)])
        t_vec = np.array([math.cos(angle), math.sin(angle)])
        p0 = c + offset * n_vec - 2.0 * max(H, W) * t_vec
        p1 = c + offset * n_vec + 2.0 * max(H, W) * t_vec
        layer = np.zeros((H, W), np.float32)
        cv2.line(
            layer,
            tuple(round(float(x) * 16) for x in p0),
            tuple(round(float(x) * 16) for x in p1),
            1.0,
            round(width_px),
            cv2.LINE_AA,
            4,
        )
        water += w_mm * layer
        if b_mm > 0.0:
            bone += b_mm * layer


def _abdomen(
    proj: _Projector,
    rng: np.random.Generator,
    lo: float,
    hi: float,
    spine: bool,
    ribs: bool | None,
    pelvis: bool | None,
    gas: bool | None,
    holders: int | None,
) -> Background:
    H, W = proj.H, proj.W
    # ---- random draws, always in the same order (determinism for a seed)
    centre_mm = rng.uniform(lo, hi)
    fat = rng.uniform(0.85, 0.95)  # water equivalence of fat-rich soft tissue
    B = 0.5 * centre_mm / fat  # AP semi-axis of the body, mm
    A = max(rng.uniform(150.0, 190.0), 1.1 * B)  # lateral semi-axis, mm
    cx = rng.uniform(-15.0, 15.0)
    # the back (LPS +y) lies 110-140 mm behind the aorta, the belly at least 50 mm in front
    cy = min(rng.uniform(110.0, 140.0) - B, B - 50.0)
    do_ribs = _coin(rng, ribs, 0.5)
    do_pelvis = _coin(rng, pelvis, 0.4)
    do_gas = _coin(rng, gas, 0.7)
    n_holders = int(rng.integers(0, 3)) if holders is None else int(holders)

    # ---- soft tissue: elliptic body x smooth variation, at quarter resolution
    small = (max(H // 4, 8), max(W // 4, 8))
    u_small = (np.arange(small[1]) + 0.5) * (W / small[1]) - 0.5
    v_small = (np.arange(small[0]) + 0.5) * (H / small[0]) - 0.5
    body = _body_chord(proj, A, B, cx, cy, u_small, v_small) * np.float32(fat)
    field_ = 1.0 + 0.06 * _low_frequency_field(rng, small, 4)
    field_ += 0.04 * _low_frequency_field(rng, small, 9)
    if do_gas:
        gas_small = np.zeros(small, np.float32)
        scale = np.mean(proj.m_iso) / 4.0  # quarter-res px per mm
        for _ in range(int(rng.integers(2, 9))):
            centre = (
                int(rng.uniform(0, small[1])),
                int(rng.uniform(small[0] * 0.35, small[0])),
            )
            axes = (
                max(int(rng.uniform(8.0, 30.0) * scale), 1),
                max(int(rng.uniform(5.0, 18.0) * scale), 1),
            )
            cv2.ellipse(
                gas_small, centre, axes, rng.uniform(0, 180), 0, 360, rng.uniform(5.0, 25.0), -1
            )
        gas_small = cv2.GaussianBlur(gas_small, (0, 0), 1.5)
        field_ -= gas_small / np.float32(max(centre_mm, 1.0))
    water = cv2.resize(body * field_, (W, H), interpolation=cv2.INTER_LINEAR)

    bone = np.zeros((H, W), np.float32)
    # ---- vertebral column (patient frame; the aorta is at the isocenter)
    x0 = -rng.uniform(5.0, 15.0)  # the spine is to the patient's right of the aorta
    y0 = rng.uniform(25.0, 40.0)  # and posterior to it (LPS: +y posterior)
    tilt = math.radians(rng.uniform(-4.0, 4.0))
    pitch = rng.uniform(30.0, 36.0)
    phase = rng.uniform(0.0, pitch)
    a_b, b_b = rng.uniform(20.0, 25.0), rng.uniform(15.0, 18.0)  # body semi-axes
    rho_t = rng.uniform(0.12, 0.22)  # trabecular bone-equivalent fraction
    if spine:
        for k in range(-14, 15):
            z = phase + k * pitch
            x = x0 + z * math.tan(tilt)
            half_h = 0.5 * pitch - rng.uniform(3.0, 4.5)  # minus half a disc
            c = np.array([x, y0, z])
            uv, _ = proj.project(c)
            if not (-0.3 * W < uv[0, 0] < 1.3 * W and -0.3 * H < uv[0, 1] < 1.3 * H):
                continue
            proj.add_hollow(bone, c, (a_b, b_b, half_h), 1.3, 1.0, rho_t, None, half_h)
            for top in (-1.0, 1.0):  # endplates seen edge-on (concave, so partly)
                proj.add_quadric(
                    bone,
                    c + np.array([0.0, 0.0, top * (half_h - 0.8)]),
                    (a_b, b_b, 1.0),
                    0.3,
                    None,
                    0.8,
                )
            for side in (-1.0, 1.0):
                ped = c + np.array([side * 0.62 * a_b, b_b + 6.0, 0.25 * half_h])
                proj.add_hollow(bone, ped, (4.5, 8.0, 7.0), 1.5, 1.0, 0.25)
                trans = c + np.array([side * (a_b + 13.0), b_b + 10.0, 0.1 * half_h])
                proj.add_quadric(bone, trans, (13.0, 3.5, 4.5), 0.5)
            spinous = c + np.array([0.0, b_b + 30.0, -0.2 * half_h])
            proj.add_quadric(bone, spinous, (4.0, 16.0, 0.8 * half_h), 0.55)

    # ---- ribs and pelvis: drawn at half resolution, blurred, upsampled
    if do_ribs or do_pelvis:
        f = 2
        canvas = np.zeros((max(H // f, 4), max(W // f, 4)), np.float32)
        if do_ribs:
            z_top = rng.uniform(20.0, 120.0)  # level of the lowest rib heads above isocenter
            # ribs sweep forward but stay inside the body (its front is at cy - B)
            sweep = min(120.0, 0.85 * (y0 + 15.0 - (cy - B)))
            reach = min(115.0, 0.85 * (A - abs(x0 - cx)) - a_b - 12.0)
            for k in range(3):
                z_r = z_top + k * 25.0
                for side in (-1.0, 1.0):
                    theta = np.linspace(0.0, 1.5, 24)
                    pts = np.stack(
                        [
                            x0 + side * (a_b + 12.0 + reach * np.sin(theta)),
                            y0 + 15.0 - sweep * (1.0 - np.cos(theta)),
                            z_r - 70.0 * theta,
                        ],
                        axis=1,
                    )
                    proj.polyline(canvas, pts, 10.0, rng.uniform(3.0, 5.0), f)
        if do_pelvis:
            z_c = -rng.uniform(95.0, 140.0)  # iliac crest top below the isocenter
            for side in (-1.0, 1.0):
                theta = np.linspace(-0.2, 1.9, 28)
                wing = np.stack(
                    [
                        x0 + side * (40.0 + 95.0 * np.sin(theta)),
                        y0 - 10.0 - 70.0 * (1.0 - np.cos(theta)) * 0.6,
                        z_c - 55.0 * (1.0 - np.sin(theta + 0.35)),
                    ],
                    axis=1,
                )
                uv, _ = proj.project(wing)
                low = proj.project(wing - [0.0, 0.0, 120.0])[0]
                poly = np.concatenate([uv, low[::-1]])
                pts = np.round(((poly + 0.5) / f - 0.5) * 16).astype(np.int32)
                layer = np.zeros_like(canvas)
                cv2.fillPoly(layer, [pts.reshape(-1, 1, 2)], rng.uniform(2.0, 4.0), cv2.LINE_AA, 4)
                np.maximum(canvas, layer, out=canvas)
                proj.polyline(canvas, wing, 9.0, rng.uniform(7.0, 11.0), f)
        canvas = cv2.GaussianBlur(canvas, (0, 0), 1.0)
        bone += cv2.resize(canvas, (W, H), interpolation=cv2.INTER_LINEAR)

    _holders(proj, rng, n_holders, water, bone)
    np.maximum(water, 0.0, out=water)
    np.maximum(bone, 0.0, out=bone)
    parts = [f"body {centre_mm:.0f} mm"]
    for name, on in (("spine", spine), ("ribs", do_ribs), ("pelvis", do_pelvis), ("gas", do_gas)):
        if on:
            parts.append(name)
    parts.append(f"{n_holders} holder(s)")
    return Background(water, bone, None, "procedural abdomen: " + ", ".join(parts))


def _phantom(proj: _Projector, rng: np.random.Generator, holders: int | None) -> Background:
    H, W = proj.H, proj.W
    support_mm = rng.uniform(5.0, 20.0)
    r0 = rng.uniform(9.0, 13.0)  # neck lumen radius, mm
    bulge = rng.uniform(10.0, 25.0)  # aneurysm adds this to the radius
    z_b = rng.uniform(-40.0, 10.0)
    sig_b = rng.uniform(20.0, 40.0)
    wall = rng.uniform(1.5, 3.0)
    resin = 1.15  # VeroClear-like resin, water-equivalent per mm
    cx, cy = rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0)
    n_holders = int(rng.integers(1, 4)) if holders is None else int(holders)
    water = np.full((H, W), support_mm, np.float32) + np.float32(2.0) * _low_frequency_field(
        rng, (H, W), 3
    )
    # the phantom: a vertical tube through (cx, cy) whose lumen radius follows a fusiform
    # bulge, evaluated per pixel at the z where the ray passes closest to the tube's axis
    u = np.arange(W, dtype=np.float32)
    v = np.arange(H, dtype=np.float32)
    q1 = ((u - float(proj.pp[0])) / float(proj.m_iso[0]))[None, :]
    q2 = ((v - float(proj.pp[1])) / float(proj.m_iso[1]))[:, None]
    d = [float(x) for x in proj.d]
    e1 = [float(x) for x in proj.e1]
    e2 = [float(x) for x in proj.e2]
    dxy2 = d[0] ** 2 + d[1] ** 2
    aorta = np.zeros((H, W), np.float32)
    if dxy2 > 1e-6:
        px = (q1 * e1[0] - cx) + q2 * e2[0]
        py = (q1 * e1[1] - cy) + q2 * e2[1]
        t_mid = (px * d[0] + py * d[1]) * (-1.0 / dxy2)
        rho2 = (px + t_mid * d[0]) ** 2 + (py + t_mid * d[1]) ** 2
        z_mid = (q1 * e1[2] + q2 * e2[2]) + t_mid * d[2]
        r_in = r0 + bulge * np.exp(-0.5 * ((z_mid - z_b) / sig_b) ** 2)
        k = np.float32(2.0 / math.sqrt(dxy2))
        chord_in = k * np.sqrt(np.maximum(r_in * r_in - rho2, 0.0))
        chord_out = k * np.sqrt(np.maximum((r_in + wall) ** 2 - rho2, 0.0))
        water += np.float32(resin) * (chord_out - chord_in)
        aorta = chord_in.astype(np.float32)
    bone = np.zeros((H, W), np.float32)
    _holders(proj, rng, n_holders, water, bone)
    np.maximum(water, 0.0, out=water)
    return Background(
        water,
        bone,
        np.maximum(aorta, 0.0),
        f"procedural phantom: lumen {r0:.0f}-{r0 + bulge:.0f} mm radius, {n_holders} holder(s)",
    )
