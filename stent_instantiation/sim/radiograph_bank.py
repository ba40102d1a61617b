"""Real radiographs as patient backgrounds: the held-out real-anatomy texture of issue #16.

The CT bank (:mod:`stent_instantiation.sim.background`) is one CT, rendered by this
project's own ray marcher: a detector trained on it has learnt that one patient and that
one renderer. Real radiographs have more: rib edges and crossings, lung vessels, gas,
the display processing of a real reader (edge enhancement, equalisation), collimator
edges. :class:`RadiographBank` holds real computed radiographs (``docs/anatomy.md``,
"Real radiographs") converted to water-equivalent path length maps, and
:meth:`RadiographBank.sample` cuts a :class:`~stent_instantiation.sim.background.Background`
out of one for any C-arm, so the simulator can render a stent graft in front of real
anatomy (``RenderOptions(background="radiograph")``).

**Nothing trains on these images.** They are the held-out real-anatomy set of the
detection evaluation (``evaluation.detection --real``); training draws from the CT bank
and the procedural backgrounds only. A test checks that the training data source never
loads this bank.

The conversion (done once, offline, by :mod:`stent_instantiation.sim.radiographs`): a
computed radiograph's stored value is close to linear in the logarithm of the exposure,
i.e. in minus the line integral of attenuation. Each image is turned into an attenuation
index ``a`` (0..1, 1 = most attenuation) by its stored range, and ``water_mm = w_lo + a ·
(w_hi − w_lo)`` with a water range per image chosen for its body part (a chest:
60-260 mm). All the texture is put in ``water_mm`` (``bone_mm`` is zero): a single
radiograph cannot separate bone from soft tissue. The pixel size of each image is the
nominal one recorded in the bank (the source files do not say theirs; ``docs/anatomy.md``
says how it was estimated); sampling scales by 0.8-1.25 around it, so the exact value
matters little.

Loading and sampling need only numpy and OpenCV.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.background import Background, _px_per_mm_at_isocenter

__all__ = [
    "DEFAULT_RADIOGRAPH_BANK_PATH",
    "RADIOGRAPH_BANK_FORMAT_VERSION",
    "RADIOGRAPH_REBUILD_COMMAND",
    "Radiograph",
    "RadiographBank",
    "load_radiograph_bank",
]

#: The shipped bank (built by :mod:`stent_instantiation.sim.radiographs`).
DEFAULT_RADIOGRAPH_BANK_PATH: Path = (
    Path(__file__).resolve().parent.parent / "data" / "radiograph_bank.npz"
)
#: The command that rebuilds it (from the repository root; needs pydicom and PyPI once).
RADIOGRAPH_REBUILD_COMMAND = (
    ".venv/bin/python -m stent_instantiation.sim.radiographs "
    "--out stent_instantiation/data/radiograph_bank.npz"
)
#: Version of the ``.npz`` layout.
RADIOGRAPH_BANK_FORMAT_VERSION = 1
#: Range of the random scale applied around each image's nominal pixel size.
SCALE_RANGE = (0.8, 1.25)
#: Largest relative change of the water map's contrast (``1 ± this``).
CONTRAST_CHANGE = 0.15


@dataclass(frozen=True, eq=False)
class Radiograph:
    """One real radiograph as an attenuation index.

    Attributes:
        name: short name (``"RG1_chest"``).
        attenuation: ``(h, w)`` float32 in [0, 1], 1 = most attenuation.
        mm_per_px: nominal pixel size of ``attenuation``, mm (at the patient).
        water_range_mm: ``(w_lo, w_hi)``: ``water_mm = w_lo + a · (w_hi − w_lo)``.
        provenance: where it came from (file, wheel, licence, DICOM fields), decoded JSON.
    """

    name: str
    attenuation: np.ndarray
    mm_per_px: float
    water_range_mm: tuple[float, float]
    provenance: dict[str, Any]

    def __post_init__(self) -> None:
        a = np.asarray(self.attenuation, dtype=np.float32)
        if a.ndim != 2 or min(a.shape) < 16:
            raise ValueError(f"Radiograph.attenuation must be 2D, >= 16 px, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Radiograph {self.name!r}: attenuation has non-finite values")
        if not (math.isfinite(self.mm_per_px) and self.mm_per_px > 0):
            raise ValueError(f"Radiograph.mm_per_px must be > 0, got {self.mm_per_px!r}")
        lo, hi = (float(x) for x in self.water_range_mm)
        if not (0.0 <= lo < hi):
            raise ValueError(f"Radiograph.water_range_mm must be 0 <= lo < hi, got {(lo, hi)}")
        object.__setattr__(self, "attenuation", np.ascontiguousarray(a))
        object.__setattr__(self, "water_range_mm", (lo, hi))


@dataclass(frozen=True, eq=False)
class RadiographBank:
    """Real radiographs to cut backgrounds from (module docstring)."""

    radiographs: tuple[Radiograph, ...]

    def __post_init__(self) -> None:
        if not self.radiographs:
            raise ValueError("RadiographBank needs at least one radiograph")

    @property
    def names(self) -> tuple[str, ...]:
        """The radiographs' names, in bank order."""
        return tuple(r.name for r in self.radiographs)

    def sample(
        self,
        carm: CArm,
        rng: np.random.Generator,
        index: int | None = None,
    ) -> Background:
        """A background for ``carm`` cut out of one radiograph.

        The radiograph (``index``, or one drawn uniformly) is resampled so that its
        anatomy keeps its size in mm at the isocentre (its nominal pixel size times a
        random scale in :data:`SCALE_RANGE`), rotated by a random angle, mirrored on half
        of the draws (texture, not a patient model: a side is not claimed), centred at a
        random point of its central part, and its water range scaled by ``1 ±``
        :data:`CONTRAST_CHANGE`. Outside the image the edge is mirrored.

        Args:
            carm: the target geometry (image size, intrinsics).
            rng: the random generator; the only source of randomness.
            index: which radiograph (None: drawn).

        Returns:
            A :class:`Background` of shape ``(carm.height, carm.width)``, ``bone_mm``
            zero, ``aorta_mm`` None.
        """
        if index is None:
            index = int(rng.integers(len(self.radiographs)))
        if not 0 <= index < len(self.radiographs):
            raise ValueError(
                f"RadiographBank.sample: index must be in [0, {len(self.radiographs)}), got {index}"
            )
        r = self.radiographs[index]
        h, w = r.attenuation.shape
        target_mm_per_px = 1.0 / _px_per_mm_at_isocenter(carm)  # (2,) mm per target px
        scale = float(rng.uniform(*SCALE_RANGE))
        # source px per target px, per axis
        step = target_mm_per_px * scale / r.mm_per_px
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        mirror = bool(rng.random() < 0.5)
        cx = float(rng.uniform(0.3, 0.7)) * (w - 1)
        cy = float(rng.uniform(0.3, 0.7)) * (h - 1)
        cu_t, cv_t = carm.principal_point_px
        c, s = math.cos(angle), math.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        A = rot @ np.diag([step[0] * (-1.0 if mirror else 1.0), step[1]])
        M = np.hstack([A, (np.array([cx, cy]) - A @ np.array([cu_t, cv_t]))[:, None]])
        src = r.attenuation
        shrink = float(np.max(step))
        if shrink > 1.25:  # low-pass first so the bilinear resampling does not alias
            sigma = 0.5 * math.sqrt(shrink**2 - 1.0)
            src = cv2.GaussianBlur(src, (0, 0), sigmaX=sigma)
        a = cv2.warpAffine(
            src,
            M,
            (carm.width, carm.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT_101,
        )
        lo, hi = r.water_range_mm
        span = (hi - lo) * float(1.0 + rng.uniform(-CONTRAST_CHANGE, CONTRAST_CHANGE))
        water = np.float32(lo) + np.float32(span) * np.clip(a, 0.0, 1.0)
        return Background(
            water_mm=water,
            bone_mm=np.zeros_like(water),
            aorta_mm=None,
            description=(
                f"radiograph {r.name}, scale {scale:.2f}, angle {math.degrees(angle):.0f} deg"
                + (", mirrored" if mirror else "")
            ),
        )

    def save(self, path: str | Path) -> None:
        """Write the bank (attenuation as uint16, metadata as JSON) to ``path``."""
        arrays: dict[str, np.ndarray] = {}
        meta = []
        for i, r in enumerate(self.radiographs):
            arrays[f"attenuation_{i}"] = np.round(
                np.clip(r.attenuation, 0.0, 1.0) * 65535.0
            ).astype(np.uint16)
            meta.append(
                {
                    "name": r.name,
                    "mm_per_px": r.mm_per_px,
                    "water_range_mm": list(r.water_range_mm),
                    "provenance": r.provenance,
                }
            )
        header = {"format_version": RADIOGRAPH_BANK_FORMAT_VERSION, "radiographs": meta}
        arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
        np.savez_compressed(path, **arrays)


def load_radiograph_bank(path: str | Path | None = None) -> RadiographBank:
    """Read a bank written by :meth:`RadiographBank.save` (default: the shipped one).

    Raises:
        FileNotFoundError: no file at ``path`` (the message gives the rebuild command).
        ValueError: not a bank of this format version.
    """
    path = Path(path) if path is not None else DEFAULT_RADIOGRAPH_BANK_PATH
    if not path.is_file():
        raise FileNotFoundError(
            f"radiograph bank {path} not found; rebuild it with {RADIOGRAPH_REBUILD_COMMAND}"
        )
    with np.load(path, allow_pickle=False) as z:
        try:
            header = json.loads(bytes(z["header"]).decode("utf-8"))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a radiograph bank ({exc})") from exc
        if header.get("format_version") != RADIOGRAPH_BANK_FORMAT_VERSION:
            raise ValueError(
                f"{path}: radiograph bank format_version {header.get('format_version')!r}, "
                f"this code reads {RADIOGRAPH_BANK_FORMAT_VERSION}"
            )
        radiographs = tuple(
            Radiograph(
                name=m["name"],
                attenuation=z[f"attenuation_{i}"].astype(np.float32) / np.float32(65535.0),
                mm_per_px=float(m["mm_per_px"]),
                water_range_mm=tuple(m["water_range_mm"]),
                provenance=m["provenance"],
            )
            for i, m in enumerate(header["radiographs"])
        )
    return RadiographBank(radiographs)
