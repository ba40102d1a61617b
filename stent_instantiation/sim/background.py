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
* :func:`~stent_instantiation.sim.procedural.procedural_background` — synthetic anatomy
  that needs no data: a smooth body thickness, a vertebral column, optional ribs, pelvis
  rims, bowel gas and straight phantom holders, placed in 3D and projected with the
  C-arm's geometry (:mod:`stent_instantiation.sim.procedural`).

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
    "REBUILD_COMMAND",
    "Background",
    "BackgroundBank",
    "load_bank",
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
