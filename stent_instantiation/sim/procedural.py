"""Procedural patient backgrounds: synthetic anatomy that needs no data.

:func:`procedural_background` draws a smooth body thickness, a vertebral column,
optional ribs, pelvis rims, bowel gas and straight phantom holders (``"abdomen"``); the
paper's bench phantom (``"phantom"``); or a uniform water layer (``"flat"``). Shapes are
placed in the patient (isocenter, DICOM LPS) frame and projected with the C-arm's
geometry (:class:`_Projector`: the local parallel approximation per shape), so sizes in
mm, sides and view angles are right. The result is a
:class:`~stent_instantiation.sim.background.Background` (water- and bone-equivalent path
lengths, mm).

May import: ``geometry.carm``, ``sim.background``, numpy and OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.background import Background, _px_per_mm_at_isocenter

__all__ = ["PROCEDURAL_KINDS", "procedural_background"]

#: The kinds :func:`procedural_background` knows.
PROCEDURAL_KINDS = ("abdomen", "phantom", "flat")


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
        """Draw a projected 3D polyline, ``width_mm`` wide at its depth, on a coarse canvas.

        Args:
            canvas: ``(H / factor, W / factor)`` float32, drawn on (maximum with the line).
            points_iso_mm: ``(n, 3)`` polyline vertices, isocenter frame, mm.
            width_mm: line width at the polyline's depth, mm.
            value: the line's value (anti-aliased).
            factor: how many times coarser than the image the canvas is.
        """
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
        ribs: draw lower ribs; None: decide at random.
        pelvis: draw the iliac wings; None: decide at random.
        gas: draw bowel gas pockets; None: decide at random.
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


@dataclass(frozen=True)
class _Body:
    """The elliptic body of an ``"abdomen"``: patient frame, mm.

    Attributes:
        centre_mm: water-equivalent thickness at the body centre, mm.
        fat: water equivalence of the fat-rich soft tissue.
        A: lateral (patient x) semi-axis, mm.
        B: AP (patient y) semi-axis, mm.
        cx: lateral offset of the body axis from the aorta, mm.
        cy: AP offset of the body axis from the aorta, mm (LPS: + posterior).
    """

    centre_mm: float
    fat: float
    A: float
    B: float
    cx: float
    cy: float


def _draw_body(rng: np.random.Generator, lo: float, hi: float) -> _Body:
    """The body's random shape (thickness at the centre within ``[lo, hi]`` mm)."""
    centre_mm = rng.uniform(lo, hi)
    fat = rng.uniform(0.85, 0.95)  # water equivalence of fat-rich soft tissue
    B = 0.5 * centre_mm / fat  # AP semi-axis of the body, mm
    A = max(rng.uniform(150.0, 190.0), 1.1 * B)  # lateral semi-axis, mm
    cx = rng.uniform(-15.0, 15.0)
    # the back (LPS +y) lies 110-140 mm behind the aorta, the belly at least 50 mm in front
    cy = min(rng.uniform(110.0, 140.0) - B, B - 50.0)
    return _Body(centre_mm, fat, A, B, cx, cy)


def _soft_tissue(proj: _Projector, rng: np.random.Generator, body: _Body, gas: bool) -> np.ndarray:
    """``(H, W)`` float32 water: elliptic body x smooth variation (- gas), quarter resolution."""
    H, W = proj.H, proj.W
    small = (max(H // 4, 8), max(W // 4, 8))
    u_small = (np.arange(small[1]) + 0.5) * (W / small[1]) - 0.5
    v_small = (np.arange(small[0]) + 0.5) * (H / small[0]) - 0.5
    chord = _body_chord(proj, body.A, body.B, body.cx, body.cy, u_small, v_small)
    tissue = chord * np.float32(body.fat)
    field_ = 1.0 + 0.06 * _low_frequency_field(rng, small, 4)
    field_ += 0.04 * _low_frequency_field(rng, small, 9)
    if gas:
        field_ -= _gas_pockets(proj, rng, small) / np.float32(max(body.centre_mm, 1.0))
    return cv2.resize(tissue * field_, (W, H), interpolation=cv2.INTER_LINEAR)


def _gas_pockets(proj: _Projector, rng: np.random.Generator, small: tuple[int, int]) -> np.ndarray:
    """``small`` float32 map of bowel gas (mm of missing tissue), blurred."""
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
    return cv2.GaussianBlur(gas_small, (0, 0), 1.5)


@dataclass(frozen=True)
class _Column:
    """The vertebral column: patient frame, mm (the aorta is at the isocenter).

    Attributes:
        x0: lateral position (the spine is to the patient's right of the aorta: < 0).
        y0: AP position (posterior to the aorta: > 0, LPS).
        tilt: lateral tilt, radians.
        pitch: vertebral pitch (body and disc), mm.
        phase: z of vertebra 0, mm.
        a_b: lateral semi-axis of a vertebral body, mm.
        b_b: AP semi-axis of a vertebral body, mm.
        rho_t: trabecular bone-equivalent fraction.
    """

    x0: float
    y0: float
    tilt: float
    pitch: float
    phase: float
    a_b: float
    b_b: float
    rho_t: float


def _draw_column(rng: np.random.Generator) -> _Column:
    """The column's random placement and size (drawn whether it is drawn or not)."""
    x0 = -rng.uniform(5.0, 15.0)  # the spine is to the patient's right of the aorta
    y0 = rng.uniform(25.0, 40.0)  # and posterior to it (LPS: +y posterior)
    tilt = math.radians(rng.uniform(-4.0, 4.0))
    pitch = rng.uniform(30.0, 36.0)
    phase = rng.uniform(0.0, pitch)
    a_b, b_b = rng.uniform(20.0, 25.0), rng.uniform(15.0, 18.0)  # body semi-axes
    rho_t = rng.uniform(0.12, 0.22)  # trabecular bone-equivalent fraction
    return _Column(x0, y0, tilt, pitch, phase, a_b, b_b, rho_t)


def _vertebrae(proj: _Projector, rng: np.random.Generator, bone: np.ndarray, col: _Column) -> None:
    """Add the vertebrae in view to ``bone (H, W)``.

    Vertebral bodies with cortical shell and endplates, pedicles, transverse and spinous
    processes.
    """
    H, W = proj.H, proj.W
    a_b, b_b = col.a_b, col.b_b
    for k in range(-14, 15):
        z = col.phase + k * col.pitch
        x = col.x0 + z * math.tan(col.tilt)
        half_h = 0.5 * col.pitch - rng.uniform(3.0, 4.5)  # minus half a disc
        c = np.array([x, col.y0, z])
        uv, _ = proj.project(c)
        if not (-0.3 * W < uv[0, 0] < 1.3 * W and -0.3 * H < uv[0, 1] < 1.3 * H):
            continue
        proj.add_hollow(bone, c, (a_b, b_b, half_h), 1.3, 1.0, col.rho_t, None, half_h)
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


def _ribs(
    proj: _Projector,
    rng: np.random.Generator,
    canvas: np.ndarray,
    f: int,
    body: _Body,
    col: _Column,
) -> None:
    """Draw three pairs of lower ribs on ``canvas`` (``f`` times coarser than the image)."""
    x0, y0, a_b = col.x0, col.y0, col.a_b
    z_top = rng.uniform(20.0, 120.0)  # level of the lowest rib heads above isocenter
    # ribs sweep forward but stay inside the body (its front is at cy - B)
    sweep = min(120.0, 0.85 * (y0 + 15.0 - (body.cy - body.B)))
    reach = min(115.0, 0.85 * (body.A - abs(x0 - body.cx)) - a_b - 12.0)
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


def _pelvis(
    proj: _Projector, rng: np.random.Generator, canvas: np.ndarray, f: int, col: _Column
) -> None:
    """Draw both iliac wings and their crests on ``canvas`` (``f`` times coarser)."""
    x0, y0 = col.x0, col.y0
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
    """The ``"abdomen"`` kind of :func:`procedural_background` (same arguments)."""
    H, W = proj.H, proj.W
    # ---- random draws, always in the same order (determinism for a seed)
    body = _draw_body(rng, lo, hi)
    do_ribs = _coin(rng, ribs, 0.5)
    do_pelvis = _coin(rng, pelvis, 0.4)
    do_gas = _coin(rng, gas, 0.7)
    n_holders = int(rng.integers(0, 3)) if holders is None else int(holders)
    water = _soft_tissue(proj, rng, body, do_gas)

    bone = np.zeros((H, W), np.float32)
    col = _draw_column(rng)
    if spine:
        _vertebrae(proj, rng, bone, col)
    # ---- ribs and pelvis: drawn at half resolution, blurred, upsampled
    if do_ribs or do_pelvis:
        f = 2
        canvas = np.zeros((max(H // f, 4), max(W // f, 4)), np.float32)
        if do_ribs:
            _ribs(proj, rng, canvas, f, body, col)
        if do_pelvis:
            _pelvis(proj, rng, canvas, f, col)
        canvas = cv2.GaussianBlur(canvas, (0, 0), 1.0)
        bone += cv2.resize(canvas, (W, H), interpolation=cv2.INTER_LINEAR)

    _holders(proj, rng, n_holders, water, bone)
    np.maximum(water, 0.0, out=water)
    np.maximum(bone, 0.0, out=bone)
    parts = [f"body {body.centre_mm:.0f} mm"]
    for name, on in (("spine", spine), ("ribs", do_ribs), ("pelvis", do_pelvis), ("gas", do_gas)):
        if on:
            parts.append(name)
    parts.append(f"{n_holders} holder(s)")
    return Background(water, bone, None, "procedural abdomen: " + ", ".join(parts))


def _phantom(proj: _Projector, rng: np.random.Generator, holders: int | None) -> Background:
    """The ``"phantom"`` kind of :func:`procedural_background`: a resin aneurysm tube."""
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
