"""X-ray attenuation of the materials in a fluoroscopy scene, and the X-ray spectrum.

Every mass attenuation coefficient here is a total μ/ρ *with* coherent scattering, in
cm²/g, from the NIST X-Ray Mass Attenuation Coefficients tables (J. H. Hubbell and
S. M. Seltzer, NISTIR 5632, NIST Standard Reference Database 126, version 1.4, 2004;
https://physics.nist.gov/PhysRefData/XrayMassCoef/): Table 3 for the elements, Table 4 for
water, ICRU-44 soft tissue, ICRU-44 cortical bone and polyethylene. Only the rows from
20 keV to 150 keV are kept (a diagnostic spectrum filtered by ~3 mm Al + 0.1–0.2 mm Cu
carries almost nothing below 20 keV), plus both rows of every absorption edge in that
range (I K 33.17 keV, Ba K 37.44 keV, Ir K 76.11 keV, Pt K 78.39 keV, Au K 80.72 keV; the
Mo K edge at 20.00 keV sits on the first row, whose above-edge value is kept).

Between tabulated energies μ/ρ is interpolated linearly in (log E, log μ/ρ), the
interpolation NIST recommends between its grid points; an absorption edge is a pair of
rows at the same energy, so interpolation never crosses it (an energy exactly on an edge
takes the value above the edge). Alloys and compounds use the mixture rule
μ/ρ = Σ_i w_i (μ/ρ)_i over the mass fractions w_i (Bragg additivity, as NIST computes its
compounds), evaluated at the query energy so each element keeps its own edges.

Units: energies in keV, μ/ρ in cm²/g, densities in g/cm³, linear attenuation from
:func:`mu_per_mm` in 1/mm (μ = ρ · μ/ρ / 10).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stent_instantiation.errors import StentInstantiationError

__all__ = [
    "MATERIALS",
    "TABLES",
    "AttenuationTable",
    "Material",
    "Spectrum",
    "get_material",
    "mu_per_mm",
]

_NIST = "NIST XCOM / X-Ray Mass Attenuation Coefficients (Hubbell & Seltzer, NISTIR 5632)"


@dataclass(frozen=True)
class AttenuationTable:
    """One tabulated mass attenuation curve μ/ρ(E) of an element or a NIST compound.

    Attributes:
        name: table key (element symbol, or a NIST compound name).
        energies_kev: ``(n,)`` non-decreasing energies, keV; an absorption edge is two
            consecutive equal energies (below-edge value first).
        mass_attenuation_cm2_g: ``(n,)`` μ/ρ with coherent scattering, cm²/g.
        source: where the numbers come from.
    """

    name: str
    energies_kev: tuple[float, ...]
    mass_attenuation_cm2_g: tuple[float, ...]
    source: str

    def __post_init__(self) -> None:
        e = np.asarray(self.energies_kev, dtype=float)
        m = np.asarray(self.mass_attenuation_cm2_g, dtype=float)
        if e.shape != m.shape or e.ndim != 1 or e.size < 2:
            raise StentInstantiationError(
                f"attenuation table {self.name!r}: energies and values must be 1-D of the "
                f"same length >= 2, got {e.shape} and {m.shape}"
            )
        de = np.diff(e)
        repeated = de == 0
        if (
            np.any(de < 0)
            or np.any(e <= 0)
            or np.any(m <= 0)
            or repeated[0]
            or repeated[-1]
            or np.any(repeated[1:] & repeated[:-1])
        ):
            raise StentInstantiationError(
                f"attenuation table {self.name!r}: energies must be positive and "
                "non-decreasing (an edge is exactly two equal energies, not first or last), "
                "values positive"
            )

    @property
    def energy_range_kev(self) -> tuple[float, float]:
        """``(lowest, highest)`` tabulated energy, keV."""
        return self.energies_kev[0], self.energies_kev[-1]

    def evaluate(self, energies_kev: np.ndarray | Sequence[float] | float) -> np.ndarray:
        """μ/ρ (cm²/g) at ``energies_kev`` (any shape, keV), log-log interpolated.

        Raises:
            StentInstantiationError: an energy outside the tabulated range.
        """
        q = np.asarray(energies_kev, dtype=float)
        e = np.asarray(self.energies_kev)
        m = np.asarray(self.mass_attenuation_cm2_g)
        lo, hi = e[0], e[-1]
        if np.any(~np.isfinite(q)) or np.any(q < lo) or np.any(q > hi):
            raise StentInstantiationError(
                f"attenuation table {self.name!r}: energies must lie within "
                f"[{lo:g}, {hi:g}] keV, got {np.atleast_1d(q).tolist()}"
            )
        # Last row with energy <= q; at an edge energy that is the above-edge row.
        i = np.searchsorted(e, q, side="right") - 1
        i = np.clip(i, 0, e.size - 2)
        e0, e1 = e[i], e[i + 1]
        m0, m1 = m[i], m[i + 1]
        frac = (np.log(q) - np.log(e0)) / (np.log(e1) - np.log(e0))
        return np.exp(np.log(m0) + frac * (np.log(m1) - np.log(m0)))


def _table(name: str, rows: Sequence[tuple[float, float]], source: str = _NIST) -> AttenuationTable:
    return AttenuationTable(
        name=name,
        energies_kev=tuple(float(r[0]) for r in rows),
        mass_attenuation_cm2_g=tuple(float(r[1]) for r in rows),
        source=source,
    )


# --------------------------------------------------------------------------- NIST rows
# (energy keV, μ/ρ cm²/g), from the NIST X-Ray Mass Attenuation Coefficients tables
# (Hubbell & Seltzer, NISTIR 5632): Table 3 (elements, ElemTab/zNN) and Table 4
# (compounds, ComTab). Repeated energies are absorption edges (below, above).
_G = (20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 150.0)


def _grid(*values: float) -> list[tuple[float, float]]:
    return list(zip(_G, values, strict=True))


TABLES: Mapping[str, AttenuationTable] = {
    t.name: t
    for t in (
        # Elements (NIST Table 3).
        _table("Al", _grid(3.441, 1.128, 0.5685, 0.3681, 0.2778, 0.2018, 0.1704, 0.1378)),
        _table("O", _grid(0.8651, 0.3779, 0.2585, 0.2132, 0.1907, 0.1678, 0.1551, 0.1361)),
        _table("S", _grid(6.708, 2.113, 0.9872, 0.5849, 0.4053, 0.2585, 0.2020, 0.1506)),
        _table("Ti", _grid(15.85, 4.972, 2.214, 1.213, 0.7661, 0.4052, 0.2721, 0.1649)),
        _table("Cr", _grid(20.38, 6.434, 2.856, 1.550, 0.9639, 0.4905, 0.3166, 0.1788)),
        _table("Mn", _grid(22.53, 7.141, 3.169, 1.714, 1.060, 0.5306, 0.3367, 0.1838)),
        _table("Fe", _grid(25.68, 8.176, 3.629, 1.958, 1.205, 0.5952, 0.3717, 0.1964)),
        _table("Ni", _grid(32.20, 10.34, 4.600, 2.474, 1.512, 0.7306, 0.4440, 0.2208)),
        _table("Cu", _grid(33.79, 10.92, 4.862, 2.613, 1.593, 0.7630, 0.4584, 0.2217)),
        # Mo: K edge at 19.9995 keV; the 20 keV row is above the edge.
        _table("Mo", _grid(80.54, 28.10, 12.94, 7.037, 4.274, 1.962, 1.096, 0.4208)),
        _table(
            "I",
            [
                (20.0, 25.43),
                (30.0, 8.561),
                (33.1694, 6.553),
                (33.1694, 35.82),
                (40.0, 22.10),
                (50.0, 12.32),
                (60.0, 7.579),
                (80.0, 3.510),
                (100.0, 1.942),
                (150.0, 0.6978),
            ],
        ),
        _table(
            "Ba",
            [
                (20.0, 29.38),
                (30.0, 9.904),
                (37.4406, 5.498),
                (37.4406, 29.19),
                (40.0, 24.57),
                (50.0, 13.79),
                (60.0, 8.511),
                (80.0, 3.963),
                (100.0, 2.196),
                (150.0, 0.7828),
            ],
        ),
        _table(
            "Ir",
            [
                (20.0, 73.17),
                (30.0, 25.46),
                (40.0, 11.99),
                (50.0, 6.693),
                (60.0, 4.176),
                (76.1111, 2.284),
                (76.1111, 9.728),
                (80.0, 8.585),
                (100.0, 4.855),
                (150.0, 1.740),
            ],
        ),
        _table(
            "Pt",
            [
                (20.0, 75.74),
                (30.0, 26.41),
                (40.0, 12.45),
                (50.0, 6.954),
                (60.0, 4.339),
                (78.3948, 2.203),
                (78.3948, 9.301),
                (80.0, 8.731),
                (100.0, 4.993),
                (150.0, 1.795),
            ],
        ),
        _table(
            "Au",
            [
                (20.0, 78.83),
                (30.0, 27.52),
                (40.0, 12.98),
                (50.0, 7.256),
                (60.0, 4.528),
                (80.0, 2.185),
                (80.7249, 2.137),
                (80.7249, 8.904),
                (100.0, 5.158),
                (150.0, 1.860),
            ],
        ),
        # Compounds and mixtures (NIST Table 4).
        _table(
            "water_liquid",
            _grid(0.8096, 0.3756, 0.2683, 0.2269, 0.2059, 0.1837, 0.1707, 0.1505),
        ),
        _table(
            "tissue_soft_icru44",
            _grid(0.8230, 0.3790, 0.2688, 0.2264, 0.2048, 0.1823, 0.1693, 0.1492),
        ),
        _table(
            "bone_cortical_icru44",
            _grid(4.001, 1.331, 0.6655, 0.4242, 0.3148, 0.2229, 0.1855, 0.1480),
        ),
        _table(
            "polyethylene",
            _grid(0.4315, 0.2706, 0.2275, 0.2084, 0.1970, 0.1823, 0.1719, 0.1534),
        ),
    )
}


@dataclass(frozen=True)
class Material:
    """A material: density and composition by mass over :data:`TABLES` entries.

    Attributes:
        name: key in :data:`MATERIALS`.
        density_g_cm3: mass density, g/cm³.
        composition: ``((table name, mass fraction), ...)``; fractions sum to 1.
        description: what it is and where the density and fractions come from.
    """

    name: str
    density_g_cm3: float
    composition: tuple[tuple[str, float], ...]
    description: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.density_g_cm3) and self.density_g_cm3 > 0):
            raise StentInstantiationError(
                f"material {self.name!r}: density_g_cm3 must be > 0, got {self.density_g_cm3!r}"
            )
        if not self.composition:
            raise StentInstantiationError(f"material {self.name!r}: empty composition")
        total = 0.0
        for table, w in self.composition:
            if table not in TABLES:
                raise StentInstantiationError(
                    f"material {self.name!r}: unknown attenuation table {table!r}; "
                    f"known: {', '.join(sorted(TABLES))}"
                )
            if not (w > 0):
                raise StentInstantiationError(
                    f"material {self.name!r}: mass fraction of {table} must be > 0, got {w!r}"
                )
            total += w
        if abs(total - 1.0) > 1e-6:
            raise StentInstantiationError(
                f"material {self.name!r}: mass fractions must sum to 1, got {total:.6f}"
            )

    @property
    def energy_range_kev(self) -> tuple[float, float]:
        """``(lowest, highest)`` energy, keV, at which every constituent is tabulated."""
        lo = max(TABLES[t].energy_range_kev[0] for t, _ in self.composition)
        hi = min(TABLES[t].energy_range_kev[1] for t, _ in self.composition)
        return lo, hi

    def mass_attenuation_cm2_g(self, energies_kev: np.ndarray | Sequence[float]) -> np.ndarray:
        """μ/ρ (cm²/g) at ``energies_kev`` (shape kept), by the mixture rule."""
        q = np.asarray(energies_kev, dtype=float)
        out = np.zeros(q.shape)
        for table, w in self.composition:
            out = out + w * TABLES[table].evaluate(q)
        return out


def _mixture_density(parts: Sequence[tuple[float, float]]) -> float:
    """Density of a void-free mixture from ``(mass fraction, density g/cm³)`` pairs."""
    return 1.0 / sum(w / rho for w, rho in parts)


# BaSO4 by mass from standard atomic weights (Ba 137.327, S 32.06, O 15.999).
_M_BASO4 = 137.327 + 32.06 + 4 * 15.999
_BASO4 = (("Ba", 137.327 / _M_BASO4), ("S", 32.06 / _M_BASO4), ("O", 4 * 15.999 / _M_BASO4))
#: Catheter polymer: polyethylene (0.94 g/cm³, NIST) loaded with 20 % BaSO4 by mass
#: (4.50 g/cm³); radiopaque catheter compounds are typically 20–40 wt % BaSO4.
_CATHETER_BASO4_FRACTION = 0.20


def _materials() -> dict[str, Material]:
    baso4_scaled = tuple((t, _CATHETER_BASO4_FRACTION * w) for t, w in _BASO4)
    mats = (
        Material(
            "gold",
            19.32,
            (("Au", 1.0),),
            "pure gold (marker bands/solids); density 19.32 g/cm³ (NIST Table 1)",
        ),
        Material(
            "steel_316l",
            8.00,
            (("Fe", 0.665), ("Cr", 0.17), ("Ni", 0.12), ("Mo", 0.025), ("Mn", 0.02)),
            "stainless steel 316L: Cr 17, Ni 12, Mo 2.5, Mn 2 wt %, Fe balance (the ~1.5 wt % "
            "of Si, C, P, S counted as Fe); density 8.00 g/cm³ (typical 316L data sheet)",
        ),
        Material(
            "nitinol",
            6.45,
            (("Ni", 0.55), ("Ti", 0.45)),
            "nickel-titanium shape-memory alloy, Ni 55 / Ti 45 wt %; density 6.45 g/cm³ "
            "(typical NiTi data sheet)",
        ),
        Material(
            "platinum_iridium",
            _mixture_density(((0.9, 21.45), (0.1, 22.56))),
            (("Pt", 0.9), ("Ir", 0.1)),
            "Pt90/Ir10 (radiopaque catheter tips and marker bands); density from the "
            "mixture of Pt 21.45 and Ir 22.56 g/cm³",
        ),
        Material(
            "water",
            1.00,
            (("water_liquid", 1.0),),
            "liquid water, 1.00 g/cm³ (NIST Table 4)",
        ),
        Material(
            "soft_tissue",
            1.06,
            (("tissue_soft_icru44", 1.0),),
            "soft tissue (ICRU-44), 1.06 g/cm³ (NIST Table 4)",
        ),
        Material(
            "bone_cortical",
            1.92,
            (("bone_cortical_icru44", 1.0),),
            "cortical bone (ICRU-44), 1.92 g/cm³ (NIST Table 4)",
        ),
        Material(
            "iodine",
            4.93,
            (("I", 1.0),),
            "elemental iodine, 4.93 g/cm³ (NIST Table 1); contrast uses μ/ρ times the "
            "iodine concentration instead of this density",
        ),
        Material(
            "polyethylene",
            0.94,
            (("polyethylene", 1.0),),
            "polyethylene (CH2)n, 0.94 g/cm³ (NIST Table 4)",
        ),
        Material(
            "barium_sulfate",
            4.50,
            _BASO4,
            "BaSO4 by mass from atomic weights; density 4.50 g/cm³ (handbook value)",
        ),
        Material(
            "catheter_polymer",
            _mixture_density(
                ((1 - _CATHETER_BASO4_FRACTION, 0.94), (_CATHETER_BASO4_FRACTION, 4.50))
            ),
            (("polyethylene", 1 - _CATHETER_BASO4_FRACTION), *baso4_scaled),
            "catheter shaft polymer: polyethylene with 20 wt % BaSO4 filler (an assumed "
            "typical loading; real shafts use 20–40 wt %); density by the mixture rule",
        ),
        Material(
            "aluminium",
            2.699,
            (("Al", 1.0),),
            "aluminium (beam filtration), 2.699 g/cm³ (NIST Table 1)",
        ),
        Material(
            "copper",
            8.96,
            (("Cu", 1.0),),
            "copper (beam filtration), 8.96 g/cm³ (NIST Table 1)",
        ),
    )
    return {m.name: m for m in mats}


#: Every material known by name (what ``Boxes.material`` / ``Tubes.material`` may say).
MATERIALS: Mapping[str, Material] = _materials()


def get_material(material: str | Material) -> Material:
    """The :class:`Material` for a name in :data:`MATERIALS` (or the object itself).

    Raises:
        StentInstantiationError: unknown name (the message lists the known ones).
    """
    if isinstance(material, Material):
        return material
    try:
        return MATERIALS[material]
    except KeyError:
        raise StentInstantiationError(
            f"unknown material {material!r}; known: {', '.join(sorted(MATERIALS))}"
        ) from None


@lru_cache(maxsize=256)
def _mu_per_mm_cached(name: str, energies: tuple[float, ...]) -> np.ndarray:
    m = MATERIALS[name]
    out = m.density_g_cm3 * m.mass_attenuation_cm2_g(np.array(energies)) / 10.0
    out.setflags(write=False)
    return out


def mu_per_mm(
    material: str | Material, energies_kev: np.ndarray | Sequence[float] | float
) -> np.ndarray:
    """Linear attenuation coefficient μ (1/mm) of ``material`` at ``energies_kev`` (keV).

    Args:
        material: a name in :data:`MATERIALS` or a :class:`Material`.
        energies_kev: ``(E,)`` energies (a scalar gives shape ``(1,)``), keV.

    Returns:
        ``(E,)`` μ = ρ · μ/ρ / 10 in 1/mm (read-only for named materials; cached).
    """
    e = tuple(float(x) for x in np.atleast_1d(np.asarray(energies_kev, dtype=float)).ravel())
    if isinstance(material, Material) and MATERIALS.get(material.name) is not material:
        return material.density_g_cm3 * material.mass_attenuation_cm2_g(np.array(e)) / 10.0
    return _mu_per_mm_cached(get_material(material).name, e)


# --------------------------------------------------------------------------- spectrum


@dataclass(frozen=True, eq=False)
class Spectrum:
    """A discrete X-ray spectrum: the fraction of detected quanta in each energy bin.

    Attributes:
        energies_kev: ``(E,)`` representative energy of each bin, keV (20–150 keV).
        weights: ``(E,)`` fraction of the unattenuated beam's detected quanta in each
            bin; positive, summing to 1.
    """

    energies_kev: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        e = np.array(self.energies_kev, dtype=float).reshape(-1)
        w = np.array(self.weights, dtype=float).reshape(-1)
        if e.size == 0 or e.shape != w.shape:
            raise StentInstantiationError(
                f"Spectrum: energies_kev and weights must be non-empty and of equal length, "
                f"got {e.size} and {w.size}"
            )
        if not (np.all(np.isfinite(e)) and np.all(e >= 20.0) and np.all(e <= 150.0)):
            raise StentInstantiationError(
                f"Spectrum: energies_kev must lie within [20, 150] keV (the tabulated "
                f"range), got {e.tolist()}"
            )
        if not (np.all(np.isfinite(w)) and np.all(w > 0)):
            raise StentInstantiationError(f"Spectrum: weights must be > 0, got {w.tolist()}")
        if abs(w.sum() - 1.0) > 1e-6:
            raise StentInstantiationError(
                f"Spectrum: weights must sum to 1, got {w.sum():.6f} ({w.tolist()})"
            )
        e.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "energies_kev", e)
        object.__setattr__(self, "weights", w)

    def __repr__(self) -> str:
        pairs = ", ".join(
            f"{e:g} keV: {w:.3f}" for e, w in zip(self.energies_kev, self.weights, strict=True)
        )
        return f"Spectrum({pairs})"

    @property
    def mean_energy_kev(self) -> float:
        """Quanta-weighted mean energy, keV."""
        return float(np.dot(self.energies_kev, self.weights))

    @classmethod
    def default(cls) -> Spectrum:
        """Three bins for an 80 kVp fluoroscopy beam filtered by 3 mm Al + 0.2 mm Cu.

        ``39, 54.5, 68 keV`` with weights ``0.46, 0.38, 0.16`` (mean 49.5 keV): the
        rounded result of :meth:`kramers` with ``kvp=80, al_mm=3, cu_mm=0.2`` and bin
        edges ``20, 47.5, 62.5, 80`` keV (each bin's quanta-weighted mean energy and share
        of the quanta). See docs/xray-physics.md for the derivation and its limits.
        """
        return cls(np.array([39.0, 54.5, 68.0]), np.array([0.46, 0.38, 0.16]))

    @classmethod
    def effective(cls, kev: float) -> Spectrum:
        """A single effective energy ``kev`` (monochromatic model), keV."""
        return cls(np.array([float(kev)]), np.array([1.0]))

    @classmethod
    def kramers(
        cls,
        kvp: float = 80.0,
        al_mm: float = 3.0,
        cu_mm: float = 0.2,
        bin_edges_kev: Sequence[float] = (20.0, 47.5, 62.5, 80.0),
        step_kev: float = 0.25,
    ) -> Spectrum:
        """Bin a filtered Kramers bremsstrahlung spectrum into a :class:`Spectrum`.

        Photon number per keV of a thick tungsten target, Kramers' law
        ``Φ(E) ∝ (kVp − E) / E``, times the filter transmission
        ``exp(−μ_Al(E) t_Al − μ_Cu(E) t_Cu)`` (NIST μ/ρ, this module). Tungsten K
        characteristic lines (59 and 67 keV, ~5–10 % of the quanta at 75–80 kVp) and the
        energy dependence of the detector's absorption are ignored. Each bin's energy is
        its quanta-weighted mean, its weight its share of the quanta.

        Args:
            kvp: tube voltage, kV (the spectrum's end point, keV); 20 < kvp <= 150.
            al_mm: total aluminium filtration, mm.
            cu_mm: total copper filtration, mm.
            bin_edges_kev: increasing edges from >= 20 keV to <= kvp.
            step_kev: integration step, keV.
        """
        edges = np.asarray(bin_edges_kev, dtype=float)
        if not (20.0 < kvp <= 150.0):
            raise StentInstantiationError(
                f"Spectrum.kramers: kvp must be in (20, 150], got {kvp!r}"
            )
        if edges.size < 2 or np.any(np.diff(edges) <= 0) or edges[0] < 20.0 or edges[-1] > kvp:
            raise StentInstantiationError(
                f"Spectrum.kramers: bin_edges_kev must increase from >= 20 to <= kvp, "
                f"got {edges.tolist()}"
            )
        n = max(math.ceil((edges[-1] - edges[0]) / step_kev), 1)
        e = edges[0] + (np.arange(n) + 0.5) * (edges[-1] - edges[0]) / n
        phi = (kvp - e) / e
        phi *= np.exp(-mu_per_mm("aluminium", e) * al_mm - mu_per_mm("copper", e) * cu_mm)
        which = np.clip(np.searchsorted(edges, e, side="right") - 1, 0, edges.size - 2)
        counts = np.bincount(which, weights=phi, minlength=edges.size - 1)
        means = np.bincount(which, weights=phi * e, minlength=edges.size - 1)
        keep = counts > 0
        return cls(means[keep] / counts[keep], counts[keep] / counts[keep].sum())
