"""False marker detections for a simulated frame, with detection-like attributes.

A marker detector on a real fluoroscopy frame finds more than the graft's markers. The
false detections that matter for the classifier are the ones that look like markers and
lie where markers could be; this module draws three kinds, in the X-ray source frame's
pixels of one view:

- ``"rim"``: distractor-like blobs on the graft: near a fenestration or scallop rim
  (within ``RIM_JITTER_MM`` of a hole-edge vertex of the deployed graft mesh), or on the
  graft's silhouette (graft faces seen edge-on) where the design has no holes -- where
  commercial gold markers, folds of fabric and the overlapping wall show;
- ``"crossing"``: blobs where the projection of a stent ring crosses itself (the front
  and the back wire of a Z-stent overlap in the image), else at a random wire vertex;
- ``"noise"``: blobs anywhere: half uniform over the image, half uniform over the
  graft's image bounding box grown by ``NOISE_MARGIN_PX``.

Every detection, true or false, carries three attributes drawn from per-kind
distributions that **overlap** (:data:`ATTRIBUTES`): a detector ``score`` in (0, 1), a
blob ``area_px`` and a ``contrast`` relative to a typical marker. True markers score
higher on average (Beta(8, 2), mean 0.8) than rim blobs (Beta(6, 3), 0.67), crossings
(Beta(5, 3), 0.63) and noise (Beta(3, 3), 0.5), so a score is evidence, never a verdict:
about a third of the rim blobs score above the median true marker.

Reproducible from the generator passed in (nothing else is random).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stent_instantiation.geometry.carm import CArm, project_points

#: The kinds of false detection, in the order of :attr:`FalseDetections.kind` codes.
FALSE_KINDS: tuple[str, ...] = ("rim", "crossing", "noise")
#: Default share of each kind (same order).
DEFAULT_MIX: tuple[float, float, float] = (0.4, 0.3, 0.3)
#: A rim blob lies within this distance of a hole-edge vertex (mm, per coordinate).
RIM_JITTER_MM = 1.0
#: Faces whose normal is within this cosine of perpendicular to the ray are silhouette.
SILHOUETTE_COS = 0.15
#: The graft's image bounding box is grown by this much for the "noise" kind (px).
NOISE_MARGIN_PX = 40.0
#: Every k-th graft vertex bounds the graft's image box; every k-th wire vertex is used
#: for the ring crossings.
_BOX_STRIDE = 25
_WIRE_STRIDE = 3
#: Per kind (``"marker"`` for the true markers): ``(score Beta a, b)``, ``(area lognormal
#: median px, sigma)``, ``(contrast normal mean, sd)``.
ATTRIBUTES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "marker": ((8.0, 2.0), (12.0, 0.3), (1.0, 0.15)),
    "rim": ((6.0, 3.0), (10.0, 0.4), (0.9, 0.2)),
    "crossing": ((5.0, 3.0), (7.0, 0.4), (0.8, 0.2)),
    "noise": ((3.0, 3.0), (5.0, 0.6), (0.6, 0.25)),
}


@dataclass(frozen=True)
class DetectionAttributes:
    """Detection-like attributes of ``k`` detections.

    Attributes:
        score: ``(k,)`` detector score in (0, 1).
        area_px: ``(k,)`` blob area (pixels, > 0).
        contrast: ``(k,)`` blob contrast relative to a typical marker (>= 0).
    """

    score: np.ndarray
    area_px: np.ndarray
    contrast: np.ndarray


@dataclass(frozen=True)
class FalseDetections:
    """False detections of one view.

    Attributes:
        uv: ``(k, 2)`` centres (pixels, column/row).
        kind: ``(k,)`` int, index into :data:`FALSE_KINDS`.
        attributes: their score, area and contrast.
    """

    uv: np.ndarray
    kind: np.ndarray
    attributes: DetectionAttributes


def detection_attributes(kind: str, k: int, rng: np.random.Generator) -> DetectionAttributes:
    """Attributes of ``k`` detections of ``kind`` (``"marker"`` or a :data:`FALSE_KINDS`).

    Raises:
        ValueError: unknown ``kind`` or ``k < 0``.
    """
    if kind not in ATTRIBUTES:
        raise ValueError(f"kind must be one of {', '.join(ATTRIBUTES)}, got {kind!r}")
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    (a, b), (med, sig), (mu, sd) = ATTRIBUTES[kind]
    score = np.clip(rng.beta(a, b, k), 1e-3, 1.0 - 1e-3)
    area = med * np.exp(rng.normal(0.0, sig, k))
    contrast = np.maximum(rng.normal(mu, sd, k), 0.0)
    return DetectionAttributes(score, area, contrast)


def false_detections(
    scene: object,
    view: CArm,
    n: int,
    rng: np.random.Generator,
    mix: tuple[float, float, float] = DEFAULT_MIX,
) -> FalseDetections:
    """``n`` false detections of ``scene`` seen in ``view``.

    Args:
        scene: the :class:`~stent_instantiation.sim.scene.Scene` (its deployed mesh
            gives the holes, the silhouette and the stent rings; isocentre frame, mm).
        view: the C-arm view.
        n: how many (>= 0).
        rng: random generator (kinds, places, attributes).
        mix: share of ``"rim"``, ``"crossing"`` and ``"noise"`` (non-negative, sum > 0).

    Returns:
        :class:`FalseDetections`, inside the image, in random order.

    Raises:
        ValueError: ``n < 0`` or a bad ``mix``.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    p = np.asarray(mix, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all() or (p < 0).any() or p.sum() <= 0:
        raise ValueError(f"mix must be 3 non-negative shares with a positive sum, got {mix!r}")
    kinds = rng.choice(3, size=n, p=p / p.sum())
    R_ci, t_ci = view.camera_from_isocenter()
    mesh = scene.mesh  # type: ignore[attr-defined]
    graft_cam = mesh.graft.vertices @ R_ci.T + t_ci
    graft_uv = project_points(graft_cam[::_BOX_STRIDE], view)
    w, h = view.image_size_px
    uv = np.empty((n, 2))
    for j, name in enumerate(FALSE_KINDS):
        rows = np.flatnonzero(kinds == j)
        if rows.size == 0:
            continue
        if name == "rim":
            uv[rows] = _rim(mesh, graft_cam, view, rows.size, rng)
        elif name == "crossing":
            uv[rows] = _crossings(mesh, R_ci, t_ci, view, graft_uv, rows.size, rng)
        else:
            uv[rows] = _noise(graft_uv, (w, h), rows.size, rng)
    uv[:, 0] = np.clip(uv[:, 0], 0.0, w - 1.0)
    uv[:, 1] = np.clip(uv[:, 1], 0.0, h - 1.0)
    score, area, contrast = np.empty(n), np.empty(n), np.empty(n)
    for j, name in enumerate(FALSE_KINDS):
        rows = np.flatnonzero(kinds == j)
        att = detection_attributes(name, rows.size, rng)
        score[rows], area[rows], contrast[rows] = att.score, att.area_px, att.contrast
    return FalseDetections(uv, kinds.astype(np.int64), DetectionAttributes(score, area, contrast))


def _rim(
    mesh: object, graft_cam: np.ndarray, view: CArm, k: int, rng: np.random.Generator
) -> np.ndarray:
    """``(k, 2)`` pixels near hole rims (or, without holes, on the graft's silhouette)."""
    graft = mesh.graft  # type: ignore[attr-defined]
    edge = np.flatnonzero(np.asarray(graft.edge_hole) >= 0)
    if edge.size:
        pick = graft_cam[rng.choice(edge, size=k)]
    else:
        pick = _silhouette_points(graft_cam, np.asarray(graft.faces), k, rng)
    pick = pick + rng.uniform(-RIM_JITTER_MM, RIM_JITTER_MM, pick.shape)
    return project_points(pick, view)


def _silhouette_points(
    verts_cam: np.ndarray, faces: np.ndarray, k: int, rng: np.random.Generator
) -> np.ndarray:
    """``(k, 3)`` centres of graft faces seen nearly edge-on (camera frame, mm)."""
    sample = faces[rng.choice(len(faces), size=min(len(faces), 4000), replace=False)]
    a, b, c = (verts_cam[sample[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    centre = (a + b + c) / 3.0
    cos = np.abs((normal * centre).sum(1)) / (
        np.linalg.norm(normal, axis=1) * np.linalg.norm(centre, axis=1) + 1e-12
    )
    edge_on = np.flatnonzero(cos < SILHOUETTE_COS)
    pool = centre[edge_on] if edge_on.size else centre
    return pool[rng.integers(len(pool), size=k)]


def _crossings(
    mesh: object,
    R_ci: np.ndarray,
    t_ci: np.ndarray,
    view: CArm,
    graft_uv: np.ndarray,
    k: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """``(k, 2)`` pixels where a projected stent ring crosses itself (else on a wire)."""
    stents = mesh.stents  # type: ignore[attr-defined]
    if not stents:
        return _noise(graft_uv, tuple(view.image_size_px), k, rng)
    points, wires = [], []
    for s in stents:
        path_uv = project_points(np.asarray(s.path)[::_WIRE_STRIDE] @ R_ci.T + t_ci, view)
        wires.append(path_uv)
        points.append(_self_crossings(path_uv))
    found = np.vstack(points)
    if len(found) == 0:
        allv = np.vstack(wires)
        return allv[rng.integers(len(allv), size=k)]
    return found[rng.integers(len(found), size=k)] + rng.normal(0.0, 0.5, (k, 2))


def _self_crossings(path_uv: np.ndarray) -> np.ndarray:
    """``(c, 2)`` points where the closed polyline ``path_uv (p, 2)`` crosses itself."""
    a = path_uv
    b = np.roll(path_uv, -1, axis=0)
    d = b - a  # (p, 2)
    p = len(a)
    i, j = np.triu_indices(p, 2)
    keep = ~((i == 0) & (j == p - 1))  # the closing segment touches the first one
    i, j = i[keep], j[keep]
    den = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
    ok = np.abs(den) > 1e-12
    i, j, den = i[ok], j[ok], den[ok]
    e = a[j] - a[i]
    s = (e[:, 0] * d[j, 1] - e[:, 1] * d[j, 0]) / den
    u = (e[:, 0] * d[i, 1] - e[:, 1] * d[i, 0]) / den
    hit = (s > 0) & (s < 1) & (u > 0) & (u < 1)
    return a[i[hit]] + s[hit, None] * d[i[hit]]


def _noise(
    graft_uv: np.ndarray, size: tuple[int, int], k: int, rng: np.random.Generator
) -> np.ndarray:
    """``(k, 2)`` pixels: half uniform over the image, half over the graft's box."""
    w, h = size
    out = rng.uniform((0.0, 0.0), (w - 1.0, h - 1.0), (k, 2))
    near = rng.random(k) < 0.5
    lo = graft_uv.min(0) - NOISE_MARGIN_PX
    hi = graft_uv.max(0) + NOISE_MARGIN_PX
    out[near] = rng.uniform(lo, hi, (int(near.sum()), 2))
    return out
