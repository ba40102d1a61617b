"""Devices and implants of a FEVAR room as X-ray solids (Boxes, Tubes), one C-arm view.

Everything is in the X-ray source frame (mm) and placed with
:class:`~stent_instantiation.sim.clutter_geometry.ViewGeometry`: where the detector sees
it, clear of the keep-out pixels (the stent markers).

Families and the sizes they use (facts, not fits):

- guidewires (:func:`guidewires`): 0.014 in = 0.36 mm, 0.018 in = 0.46 mm and
  0.035 in = 0.89 mm (1 in = 25.4 mm); stainless steel (stiff wires) or a nitinol core
  (hydrophilic wires); smooth random curves, sometimes with a loop or a J tip.
- sheaths and delivery systems (:func:`sheaths`): French size = outer diameter in units of
  1/3 mm, so 12–24 Fr = 4–8 mm; polymer wall (polyethylene with BaSO4 filler,
  ``catheter_polymer``) 0.2–0.4 mm thick, optionally a stainless steel braid in the wall
  (flat wires of ~0.025 mm, two layers, ~60 % coverage: drawn as a hollow steel cylinder
  of the same mean thickness, 0.015–0.04 mm, which the 0.5 mm pixels cannot resolve
  anyway), an inner catheter and a Pt/Ir tip marker band.
- ECG electrodes (:func:`ecg_electrodes`): a ~10 mm disc electrode with a snap stud of
  ~4 mm diameter (sheet-metal stud: a hollow steel cylinder with a cap), a thin ring where
  the sensor disc is (silver is not a material here: steel wire of 0.2–0.4 mm), and a
  lead wire (copper conductor 0.3–0.6 mm in a polyethylene insulation of 2–3.2 mm) that
  runs off the image; they lie on the skin, 90–140 mm from the isocenter.
- surgical clips (:func:`surgical_clips`): ligating clips with legs 3–9 mm long, ~1 mm
  wide, 0.3–0.6 mm thick, closed or slightly open (V up to 25°), in groups of 1–6.
  Titanium (4.506 g/cm³) is not in :mod:`~stent_instantiation.sim.materials`: a titanium
  clip is drawn as ``steel_316l`` of :func:`titanium_in_steel` (about 0.33) times its
  thickness: the same attenuation within 5 % at the default spectrum's energies.
- sternal wires (:func:`sternal_wires`): stainless steel loops of 0.7–1.0 mm wire around
  the sternum (an axial-plane ellipse, 16–36 × 8–16 mm), 2–6 of them 15–30 mm apart along
  the patient's head-foot axis, each with a twisted tail (two strands in a helix).

May import: ``sim.clutter_geometry``, ``sim.materials``, ``sim.xray``, numpy.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from stent_instantiation.sim import xray
from stent_instantiation.sim.clutter_geometry import (
    TRIES,
    Arc,
    ViewGeometry,
    arc_length,
    entering_curve,
    random_curve,
    slab_depth,
    split_at,
)
from stent_instantiation.sim.materials import TABLES, Spectrum, mu_per_mm

#: First label of a clutter box in the label mask (markers < 1000 <= distractors < 2000).
CLUTTER_LABEL_BASE = 2000
#: Titanium density, g/cm³ (handbook value).
TITANIUM_DENSITY_G_CM3 = 4.506


@lru_cache(maxsize=1)
def titanium_in_steel() -> float:
    """Thickness of ``steel_316l`` that attenuates like 1 mm of titanium (default spectrum).

    The spectrum-weighted ratio of linear attenuation ``μ_Ti / μ_steel`` (NIST μ/ρ of Ti
    times 4.506 g/cm³ over the steel mixture); it varies by a few per cent over 39–68 keV.
    """
    spec = Spectrum.default()
    mu_ti = TABLES["Ti"].evaluate(spec.energies_kev) * TITANIUM_DENSITY_G_CM3 / 10.0
    mu_st = mu_per_mm("steel_316l", spec.energies_kev)
    return float(np.sum(spec.weights * mu_ti / mu_st) / np.sum(spec.weights))


# ---------------------------------------------------------------------- wires and tubes


def guidewires(
    rng: np.random.Generator,
    geo: ViewGeometry,
    count: int,
    diameter_mm: tuple[float, float],
    slab_mm: float,
) -> list[xray.Tubes]:
    """1..``count`` guidewires (steel or nitinol), some looping or with a J tip."""
    tubes: list[xray.Tubes] = []
    for _ in range(int(rng.integers(1, count + 1))):
        r = 0.5 * rng.uniform(*diameter_mm)
        material = "steel_316l" if rng.random() < 0.4 else "nitinol"
        for _ in range(TRIES):
            after = rng.uniform(20.0, 250.0)
            z0 = slab_depth(rng, geo, 0.6 * slab_mm)
            before = math.hypot(geo.width, geo.height) / float(geo.px_per_mm(z0))
            arcs: list[Arc] = []
            sign = 1.0 if rng.random() < 0.5 else -1.0
            if rng.random() < 0.3:  # a loop somewhere past the anchor
                radius = rng.uniform(4.0, 20.0)
                arcs.append(Arc(before + rng.uniform(0.0, after), radius, 2 * math.pi, sign))
            if rng.random() < 0.3:  # a J tip
                radius = rng.uniform(2.5, 6.0)
                arcs.append(Arc(before + after - math.pi * radius, radius, math.pi, sign))
            pts = entering_curve(
                rng,
                geo,
                z0,
                after,
                rng.uniform(0.005, 0.03),
                0.7,
                arcs=tuple(arcs),
                lift_mm=4.0 * r + 1.0,
            )
            runs = geo.visible_runs(pts)
            if runs and all(geo.clear(run, r) for run in runs):
                tubes += [xray.Tubes.from_polyline(run, r, material, closed=False) for run in runs]
                break
    return tubes


def _hollow(points: np.ndarray, r_in: float, r_out: float, material: str) -> xray.Tubes:
    return xray.Tubes.from_polyline(points, r_out, material, closed=False, inner_radius_mm=r_in)


def _sheath_tubes(
    rng: np.random.Generator, run: np.ndarray, r_out: float, tip: bool
) -> list[xray.Tubes]:
    """The tubes of one sheath run: polymer wall, optional braid, inner catheter, tip band."""
    wall = rng.uniform(0.2, 0.4)
    r_in = r_out - wall
    out: list[xray.Tubes] = []
    body = run
    if tip and rng.random() < 0.5 and arc_length(run)[-1] > 10.0:
        band = rng.uniform(1.0, 2.0)
        body, band_pts = split_at(run, arc_length(run)[-1] - band)
        out.append(_hollow(band_pts, r_out - rng.uniform(0.05, 0.1), r_out, "platinum_iridium"))
    if rng.random() < 0.5:
        t_b = rng.uniform(0.015, 0.04)
        b_out = r_in + 0.5 * (wall + t_b)
        out.append(_hollow(body, b_out - t_b, b_out, "steel_316l"))
        out.append(_hollow(body, b_out, r_out, "catheter_polymer"))
        out.append(_hollow(body, r_in, b_out - t_b, "catheter_polymer"))
    else:
        out.append(_hollow(body, r_in, r_out, "catheter_polymer"))
    if rng.random() < 0.4:  # delivery system: an inner catheter, concentric
        r_ic = rng.uniform(0.35, 0.6) * r_in
        out.append(_hollow(run, r_ic - rng.uniform(0.2, 0.3) * r_ic, r_ic, "catheter_polymer"))
    return out


def sheaths(
    rng: np.random.Generator,
    geo: ViewGeometry,
    count: int,
    diameter_mm: tuple[float, float],
    slab_mm: float,
) -> list[xray.Tubes]:
    """1..``count`` sheaths / delivery systems entering the image, tip on it or beyond."""
    tubes: list[xray.Tubes] = []
    for _ in range(int(rng.integers(1, count + 1))):
        r_out = 0.5 * rng.uniform(*diameter_mm)
        for _ in range(TRIES):
            z0 = slab_depth(rng, geo, 0.5 * slab_mm)
            pts = entering_curve(
                rng, geo, z0, rng.uniform(0.0, 150.0), rng.uniform(0.002, 0.01), 0.8
            )
            runs = geo.visible_runs(pts)
            if runs and all(geo.clear(run, r_out) for run in runs):
                tip_seen = bool(np.array_equal(runs[-1][-1], pts[-1]))
                for k, run in enumerate(runs):
                    tubes += _sheath_tubes(rng, run, r_out, tip_seen and k == len(runs) - 1)
                break
    return tubes


def _perpendicular_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit vector ``n`` to an orthonormal frame."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _circle(centre: np.ndarray, e1: np.ndarray, e2: np.ndarray, a: float, b: float) -> np.ndarray:
    th = np.linspace(0.0, 2 * math.pi, max(int(2 * math.pi * max(a, b) / 0.5), 12), False)
    return centre + a * np.cos(th)[:, None] * e1 + b * np.sin(th)[:, None] * e2


def _skin_depth(rng: np.random.Generator, geo: ViewGeometry) -> float:
    """Depth of a point on the skin: 90–140 mm from the isocenter, mostly anterior."""
    anterior = -geo.R_ci[2, 1]  # z component of the patient's anterior (-y) axis
    side = 1.0 if anterior >= 0 else -1.0
    if rng.random() < 0.2:
        side = -side
    return geo.sod_mm + side * rng.uniform(90.0, 140.0)


def ecg_electrodes(rng: np.random.Generator, geo: ViewGeometry, count: int) -> list[xray.Tubes]:
    """1..``count`` ECG electrodes on the skin: snap stud, sensor ring and a lead wire."""
    tubes: list[xray.Tubes] = []
    for _ in range(int(rng.integers(1, count + 1))):
        for _ in range(TRIES):
            c = geo.lift(geo.anchor(rng, 0.05), _skin_depth(rng, geo))[0]
            tilt = rng.uniform(0.0, math.radians(30.0))
            az = rng.uniform(0.0, 2 * math.pi)
            st = math.sin(tilt)
            n = np.array([st * math.cos(az), st * math.sin(az), math.cos(tilt)])
            e1, e2 = _perpendicular_frame(n)
            r_s, h, t = rng.uniform(1.5, 2.5), rng.uniform(2.0, 4.0), rng.uniform(0.2, 0.4)
            r_disc = rng.uniform(4.0, 6.0)
            ring = _circle(c - 0.5 * h * n, e1, e2, r_disc, r_disc)
            r_ring = rng.uniform(0.1, 0.2)
            r_cu, r_ins = rng.uniform(0.15, 0.3), rng.uniform(1.0, 1.6)
            top = c + (0.5 * h + t + r_ins + 0.3) * n
            heading = rng.normal(size=2)
            lead = random_curve(
                rng,
                top,
                heading / np.linalg.norm(heading),
                1.5 * math.hypot(geo.width, geo.height) / float(geo.px_per_mm(c[2])),
                rng.uniform(0.003, 0.02),
                depth_sd_mm=3.0,
            )
            runs = geo.visible_runs(lead)
            ok = geo.clear(c[None], r_s + 0.5 * h) and geo.clear(ring, r_ring, closed=True)
            if ok and all(geo.clear(run, r_ins) for run in runs):
                bottom, cap_top = c - 0.5 * h * n, c + 0.5 * h * n
                tubes.append(xray.Tubes(bottom[None], cap_top[None], r_s, "steel_316l", r_s - t))
                tubes.append(xray.Tubes(cap_top[None], (cap_top + t * n)[None], r_s, "steel_316l"))
                tubes.append(xray.Tubes.from_polyline(ring, r_ring, "steel_316l", closed=True))
                for run in runs:
                    tubes.append(xray.Tubes.from_polyline(run, r_cu, "copper", closed=False))
                    tubes.append(_hollow(run, r_cu, r_ins, "polyethylene"))
                break
    return tubes


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.diag(r))


def surgical_clips(
    rng: np.random.Generator,
    geo: ViewGeometry,
    groups: int,
    length_mm: tuple[float, float],
    slab_mm: float,
    first_label: int,
) -> list[xray.Boxes]:
    """1..``groups`` groups of 1–6 V-shaped ligating clips (two boxes each, one label)."""
    steel = {"centers": [], "axes": [], "half": [], "labels": []}
    titan = {"centers": [], "axes": [], "half": [], "labels": []}
    label = first_label
    ti = titanium_in_steel()
    for _ in range(int(rng.integers(1, groups + 1))):
        centre = geo.lift(geo.anchor(rng), slab_depth(rng, geo, slab_mm))[0]
        for _ in range(int(rng.integers(1, 7))):
            length = rng.uniform(*length_mm)
            for _ in range(TRIES):
                c = centre + rng.normal(0.0, 8.0, 3)
                if geo.clear(c[None], length):
                    break
            else:
                continue
            is_ti = rng.random() < 0.7
            thick = rng.uniform(0.3, 0.6) * (ti if is_ti else 1.0)
            width = rng.uniform(0.8, 1.2)
            Q = _random_rotation(rng)
            a = 0.5 * rng.uniform(0.0, math.radians(25.0))
            apex = c - 0.5 * length * Q[:, 0]
            sink = titan if is_ti else steel
            for side in (1.0, -1.0):
                d = math.cos(a) * Q[:, 0] + side * math.sin(a) * Q[:, 1]
                nrm = -side * math.sin(a) * Q[:, 0] + math.cos(a) * Q[:, 1]
                sink["centers"].append(apex + 0.5 * length * d + side * 0.5 * thick * nrm)
                sink["axes"].append(np.stack([d, nrm, Q[:, 2]]))
                sink["half"].append([0.5 * length, 0.5 * thick, 0.5 * width])
                sink["labels"].append(label)
            label += 1
    return [
        xray.Boxes(
            np.array(s["centers"]),
            np.array(s["axes"]),
            np.array(s["half"]),
            "steel_316l",
            np.array(s["labels"], dtype=np.int64),
        )
        for s in (titan, steel)
        if s["centers"]
    ]


def _twisted_tail(
    start: np.ndarray, axis: np.ndarray, r: float, length: float, pitch: float
) -> list[np.ndarray]:
    """Two strands of radius ``r`` twisted round each other from ``start`` along ``axis``."""
    e1, e2 = _perpendicular_frame(axis)
    s = np.linspace(0.0, length, max(int(length / 0.1), 8))
    out = []
    for phase in (0.0, math.pi):
        th = 2 * math.pi * s / pitch + phase
        rr = 1.02 * r
        out.append(
            start + s[:, None] * axis + rr * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
        )
    return out


def sternal_wires(
    rng: np.random.Generator, geo: ViewGeometry, diameter_mm: tuple[float, float]
) -> list[xray.Tubes]:
    """2–6 sternal wire loops stacked along the patient's head-foot axis, anterior."""
    x_p, y_p, z_p = geo.R_ci[:, 0], geo.R_ci[:, 1], geo.R_ci[:, 2]
    r = 0.5 * rng.uniform(*diameter_mm)
    spacing = rng.uniform(15.0, 30.0)
    count = int(rng.integers(2, 7))
    for _ in range(TRIES):
        base = geo.lift(geo.anchor(rng), geo.sod_mm)[0] - y_p * rng.uniform(60.0, 120.0)
        direction = 1.0 if rng.random() < 0.5 else -1.0
        loops, ok = [], True
        for k in range(count):
            c = base + direction * k * spacing * z_p + rng.normal(0.0, 2.0, 3)
            tilt = rng.normal(0.0, 0.25)
            e1 = x_p
            e2 = math.cos(tilt) * y_p + math.sin(tilt) * z_p
            a, b = rng.uniform(8.0, 18.0), rng.uniform(4.0, 8.0)
            ring = _circle(c, e1, e2, a, b)
            fold = rng.uniform(0.0, math.radians(80.0)) * (1 if rng.random() < 0.5 else -1)
            axis = -math.cos(fold) * e2 + math.sin(fold) * e1
            tail = _twisted_tail(
                c - (b + 3.2 * r) * e2, axis, r, rng.uniform(4.0, 10.0), rng.uniform(2.0, 3.0)
            )
            parts = [(ring, True), *((t, False) for t in tail)]
            if not all(geo.clear(p, r, closed=cl) for p, cl in parts):
                ok = False
                break
            if geo.inside(geo.project(ring)).any():
                loops += parts
        if ok and loops:
            return [xray.Tubes.from_polyline(p, r, "steel_316l", closed=cl) for p, cl in loops]
    return []
