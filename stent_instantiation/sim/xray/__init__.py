"""X-ray image formation for the fluoroscopy simulator: Beer–Lambert with analytic chords.

One frame is formed as (docs/xray-physics.md has the physics, constants and sources)::

    expected primary quanta  P(u, v) = N0 · Σ_E w_E · B_E(u, v) · <exp(−Σ_m μ_m(E) L_m)>
    expected scatter quanta  S       = SPR · G_σs * P          (only with a patient background)
    detected quanta          counts  ~ Poisson(P + S)          (rng=None: the expectation)
    detector signal          I       = G_σd * counts + electronic noise
    attenuation              A       = −ln(max(I, min_quanta) / N0)
    stored image             value   = round(clip(A · log_scale, 0, 2^bits − 1))   (uint16)

``B_E`` is the patient background's transmission (water- and bone-equivalent path lengths
and an optional iodine map, evaluated at pixel centres: they are smooth), ``<·>`` is the
mean over the pixel's supersample rays (and over the sub-exposure shifts under motion),
``L_m`` the analytic chord length of each ray through the solids of material ``m``
(marker boxes and balls, wire and catheter tubes), ``μ_m(E)`` from :mod:`.materials`.

Geometry is in the X-ray source (camera) frame of :mod:`stent_instantiation.geometry.carm`, mm:
origin at the focal spot, z toward the detector, pixel ``(u, v)`` = (column, row) with
``(0, 0)`` the centre of the top-left pixel. A ray through image point ``(u, v)`` has the
direction ``((u − cu) / fx, (v − cv) / fy, 1)``.

Speed: every primitive (a box, a ball, or one straight piece of a tube) is evaluated only
in a small pixel window around its projection. Windows of the same padded size form a
batch; within a batch every quantity the chord needs (slab numerators and denominators,
the sphere and cylinder quadratics' coefficients, ``|d|²``) is a polynomial of degree
<= 2 in the sample's pixel offset, so one float32 product (``np.einsum``) of
per-primitive coefficients with a fixed monomial table evaluates them all, and the
chords follow in a few dozen vector operations. Pixels a marker (box, ball, labelled tube
piece) can reach get ``marker_supersample²`` rays, other object pixels ``supersample²``.
Chord lengths of all primitives are summed per supersample ray (so overlaps are exact)
before the exponential.

Modules, in the order a frame passes through them:

- :mod:`.primitives`: the solids (:class:`Boxes`, :class:`Balls`, :class:`Tubes`) and
  their exact float64 chords (:func:`box_chords`, :func:`ball_chords`,
  :func:`tube_chords`, :func:`pixel_rays`);
- :mod:`.params`: the acquisition and detector parameters (:class:`XrayParams`);
- :mod:`.sampling`: supersample patterns and motion sub-exposures
  (:func:`supersample_offsets`, :func:`motion_shifts_from_velocity`);
- :mod:`.windows` and :mod:`.chord_kernels`: the batched float32 chords of the
  primitives in their pixel windows;
- :mod:`.objects`: the object stage (transmission and label mask of the object pixels);
- :mod:`.detector`: dose, scatter, noise, blur, log and quantisation;
- :mod:`.renderer`: :func:`render`, the whole frame, and its :class:`RenderResult`.

May import: ``geometry.carm``, ``sim.materials``, ``errors``, ``stopwatch``, numpy and
OpenCV.
"""

from __future__ import annotations

from stent_instantiation.sim.xray.params import XrayParams
from stent_instantiation.sim.xray.primitives import (
    BackgroundLike,
    Balls,
    Boxes,
    Tubes,
    ball_chords,
    box_chords,
    pixel_rays,
    tube_chords,
)
from stent_instantiation.sim.xray.renderer import RenderResult, render
from stent_instantiation.sim.xray.sampling import (
    motion_shifts_from_velocity,
    supersample_offsets,
)

__all__ = [
    "BackgroundLike",
    "Balls",
    "Boxes",
    "RenderResult",
    "Tubes",
    "XrayParams",
    "ball_chords",
    "box_chords",
    "motion_shifts_from_velocity",
    "pixel_rays",
    "render",
    "supersample_offsets",
    "tube_chords",
]
