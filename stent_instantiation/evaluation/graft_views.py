"""Pictures of an instantiated graft: its mesh coloured by the distance to the ground truth.

As the reference paper's Fig. 5a: the instantiated graft surface, each face coloured by
its distance (mm) to the ground-truth graft, with a colour bar in mm, and the robot's
paths drawn over it (the centreline, and one path per fenestration or scallop ending at
the hole centre), from several viewpoints side by side in one PNG.

Rendering is headless and cheap: an orthographic projection per view and a painter's
algorithm (faces drawn far to near as one matplotlib ``PolyCollection``), no OpenGL and
no ``mplot3d``; a graft mesh of a few thousand faces draws in well under a second. The
paths are drawn over the mesh, so they stay visible where the graft hides them (as on
a fluoroscopy image).

Colours: a face gets the colour of the mean of its three vertices' distances on the
colour bar (:class:`DistanceScale`, one map for the faces and the bar); distances above
the scale's top are drawn in the top colour and the bar says so (an arrow).

Views are given as rotations into screen axes (right, up, toward the viewer);
:data:`AP_VIEW` and :data:`LATERAL_VIEW` are the clinical ones in the patient (LPS,
``carm_isocenter``) frame: map points from the X-ray source frame with
``CArm.isocenter_from_camera`` first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.errors import StentInstantiationError

#: Colour map of the distances (perceptually uniform, dark = close).
DISTANCE_CMAP = "viridis"
#: Colours of the target paths (none of them on the distance map), cycled.
TARGET_COLORS = ("#d62728", "#ff7f0e", "#e377c2", "#8c564b", "#bcbd22", "#7f7f7f")
#: Colour of the centreline.
CENTERLINE_COLOR = "#000000"


class GraftViewError(StentInstantiationError):
    """The arrays handed to :func:`render_graft_views` are inconsistent or not finite."""


@dataclass(frozen=True)
class View:
    """An orthographic viewpoint.

    Attributes:
        name: shown above the view.
        rotation: ``(3, 3)`` rows are the screen's right, up and toward-the-viewer axes,
            expressed in the frame of the points (orthonormal, right-handed).
        subtitle: how the view is oriented (under the name), or empty.
    """

    name: str
    rotation: np.ndarray
    subtitle: str = ""


#: Anterior-posterior view as displayed (facing the patient: patient's right on the left,
#: head up), in the patient LPS frame (x left, y posterior, z superior).
AP_VIEW = View(
    "AP",
    np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "patient's right on the left, head up",
)
#: Left lateral view (seen from the patient's left: anterior on the left, head up), LPS.
LATERAL_VIEW = View(
    "left lateral",
    np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
    "anterior on the left, head up",
)
#: The two views of the demo's report.
PATIENT_VIEWS = (AP_VIEW, LATERAL_VIEW)


@dataclass(frozen=True)
class DistanceScale:
    """The colour of a distance (mm): the one map used by the faces and the colour bar.

    Attributes:
        vmax_mm: the distance at the top of the bar (> 0); the bottom is 0.
        cmap: a matplotlib colour map name.
    """

    vmax_mm: float
    cmap: str = DISTANCE_CMAP

    def __post_init__(self) -> None:
        if not (np.isfinite(self.vmax_mm) and self.vmax_mm > 0):
            raise GraftViewError(f"DistanceScale: vmax_mm: {self.vmax_mm!r} is not > 0")

    def fraction(self, distance_mm: Any) -> np.ndarray:
        """Position on the bar in [0, 1] of each distance (clipped at both ends)."""
        return np.clip(np.asarray(distance_mm, dtype=float) / self.vmax_mm, 0.0, 1.0)

    def rgba(self, distance_mm: Any) -> np.ndarray:
        """``(..., 4)`` RGBA in [0, 1] of each distance, as the colour bar shows it."""
        from matplotlib import colormaps

        return np.asarray(colormaps[self.cmap](self.fraction(distance_mm)), dtype=float)

    def mappable(self) -> Any:
        """A matplotlib ``ScalarMappable`` with this map and range (for ``colorbar``)."""
        from matplotlib import colormaps
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        return ScalarMappable(Normalize(0.0, self.vmax_mm), colormaps[self.cmap])


def nice_vmax(distance_mm: np.ndarray, percentile: float = 98.0, step_mm: float = 0.5) -> float:
    """The top of the colour bar: a high percentile of the distances, rounded up.

    The ``percentile`` of ``distance_mm`` rounded up to a multiple of ``step_mm`` (at
    least one step), so a few far vertices (a frayed end) do not wash out the rest;
    those are drawn in the top colour, and the bar ends in an arrow.
    """
    d = np.asarray(distance_mm, dtype=float)
    top = float(np.percentile(d, percentile)) if d.size else 0.0
    return max(step_mm, step_mm * float(np.ceil(top / step_mm - 1e-9)))


@dataclass(frozen=True)
class TargetPath:
    """One robot path to a fenestration or scallop.

    Attributes:
        name: the hole's name (the label at its centre).
        path_mm: ``(K, 3)`` from the centreline's end to the hole centre (its last point).
    """

    name: str
    path_mm: np.ndarray = field(repr=False)


def face_distances(faces: np.ndarray, distance_mm: np.ndarray) -> np.ndarray:
    """``(F,)`` each face's distance: the mean of its three vertices' distances (mm)."""
    return np.asarray(distance_mm, dtype=float)[np.asarray(faces)].mean(axis=1)


def project(points: np.ndarray, view: View) -> np.ndarray:
    """``(n, 3)`` screen coordinates ``(right, up, toward the viewer)`` of ``points (n, 3)``."""
    return np.asarray(points, dtype=float) @ np.asarray(view.rotation, dtype=float).T


def painter_order(vertices_mm: np.ndarray, faces: np.ndarray, view: View) -> np.ndarray:
    """Face indices far to near in ``view`` (the order they are drawn in)."""
    depth = project(vertices_mm, view)[:, 2][faces].mean(axis=1)
    return np.argsort(depth, kind="stable")


def render_graft_views(
    path: str | Path,
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    distance_mm: np.ndarray,
    *,
    targets: Sequence[TargetPath] = (),
    centerline_mm: np.ndarray | None = None,
    views: Sequence[View] = PATIENT_VIEWS,
    vmax_mm: float | None = None,
    title: str = "",
    size_px: tuple[int, int] = (1100, 760),
    dpi: int = 100,
) -> Path:
    """Write the graft seen from ``views``, coloured by distance, as one PNG.

    Args:
        path: the PNG to write (folders are created).
        vertices_mm: ``(V, 3)`` the instantiated graft's vertices (mm, the frame of the
            views).
        faces: ``(F, 3)`` vertex indices of its triangles.
        distance_mm: ``(V,)`` each vertex's distance to the ground-truth graft (mm, >= 0).
        targets: the target paths (same frame, mm), drawn over the mesh.
        centerline_mm: ``(K, 3)`` the centreline path, or None.
        views: the viewpoints, left to right.
        vmax_mm: the colour bar's top (None: :func:`nice_vmax` of the distances); larger
            distances get the top colour and the bar an arrow.
        title: the figure's title.
        size_px: ``(width, height)`` of the PNG in pixels.
        dpi: its resolution (the size in pixels does not depend on it).

    Returns:
        The path written.

    Raises:
        GraftViewError: mismatched shapes, indices out of range, non-finite or negative
            values (the message names the argument and its value).
    """
    vertices_mm, faces, distance_mm = _checked_mesh(vertices_mm, faces, distance_mm)
    paths = [(t.name, _checked_points(t.path_mm, f"targets[{t.name!r}].path_mm")) for t in targets]
    line = None if centerline_mm is None else _checked_points(centerline_mm, "centerline_mm")
    views = _checked_views(views)
    scale = DistanceScale(nice_vmax(distance_mm) if vmax_mm is None else float(vmax_mm))
    if size_px[0] < 200 or size_px[1] < 150:
        raise GraftViewError(f"render_graft_views: size_px: {size_px!r} is below (200, 150)")

    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    colors = scale.rgba(face_distances(faces, distance_mm))
    data_half = _half_spans(vertices_mm, [p for _, p in paths], views)
    width = 0.80 / len(views)
    box = np.array([(width - 0.01) * size_px[0], 0.84 * size_px[1]])
    half = box * float((data_half / box).max())  # fills the box, one mm scale for all
    bar_mm = _scale_bar_mm(float(data_half.max()))
    for k, view in enumerate(views):
        ax = fig.add_axes((0.01 + k * width, 0.03, width - 0.01, 0.84))
        _draw_view(ax, view, vertices_mm, faces, colors, paths, line, half)
        _draw_scale_bar(ax, bar_mm)
    cax = fig.add_axes((0.84, 0.42, 0.018, 0.44))
    clipped = bool(face_distances(faces, distance_mm).max() > scale.vmax_mm)
    bar = fig.colorbar(scale.mappable(), cax=cax, extend="max" if clipped else "neither")
    bar.set_label("distance to the ground truth (mm)")
    handles = _legend_handles(paths, line is not None)
    if handles:
        fig.legend(handles=handles, loc="lower right", fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out


# --------------------------------------------------------------------------- drawing
def _half_spans(vertices: np.ndarray, paths: list[np.ndarray], views: Sequence[View]) -> np.ndarray:
    """``(2,)`` half the largest screen width and height over the views (one scale)."""
    pts = np.vstack([vertices, *paths]) if paths else vertices
    spans = [np.ptp(project(pts, view)[:, :2], axis=0) for view in views]
    return 0.5 * np.maximum(np.max(spans, axis=0), 1.0) * 1.08


def _draw_view(
    ax: Any,
    view: View,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    paths: list[tuple[str, np.ndarray]],
    centerline: np.ndarray | None,
    half: np.ndarray,
) -> None:
    from matplotlib import patheffects
    from matplotlib.collections import PolyCollection

    screen = project(vertices, view)
    order = painter_order(vertices, faces, view)
    polys = screen[:, :2][faces[order]]
    ax.add_collection(
        PolyCollection(
            polys,
            facecolors=colors[order],
            edgecolors=(0.0, 0.0, 0.0, 0.18),
            linewidths=0.3,
            antialiaseds=True,
        )
    )
    halo = [patheffects.Stroke(linewidth=3.5, foreground="white"), patheffects.Normal()]
    if centerline is not None:
        c = project(centerline, view)
        ax.plot(c[:, 0], c[:, 1], color=CENTERLINE_COLOR, lw=1.6, ls="--", path_effects=halo)
    for k, (name, p) in enumerate(paths):
        color = TARGET_COLORS[k % len(TARGET_COLORS)]
        s = project(p, view)
        ax.plot(s[:, 0], s[:, 1], color=color, lw=2.0, path_effects=halo)
        ax.plot(s[-1, 0], s[-1, 1], "o", ms=7, color=color, mec="white", mew=1.2)
        _label(ax, name, s[-1, :2], s[-1, :2] - s[0, :2])
    mid = 0.5 * (screen[:, :2].min(axis=0) + screen[:, :2].max(axis=0))
    ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
    ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(f"{view.name}\n{view.subtitle}" if view.subtitle else view.name, fontsize=10)


def _label(ax: Any, name: str, at: np.ndarray, outward: np.ndarray) -> None:
    """``name`` beside the point ``at``, on the side ``outward`` points to (screen)."""
    from matplotlib import patheffects

    n = float(np.hypot(*outward))
    dx, dy = (outward / n) if n > 1e-9 else (1.0, 0.0)
    label = ax.annotate(
        name,
        tuple(at),
        xytext=(9 * dx, 9 * dy),
        textcoords="offset points",
        ha="left" if dx >= 0 else "right",
        va="bottom" if dy >= 0 else "top",
        fontsize=8,
    )
    label.set_path_effects([patheffects.withStroke(linewidth=2.5, foreground="white")])


def _scale_bar_mm(half_mm: float) -> float:
    """The longest of 1, 2, 5, 10, 20, 50, 100 mm within a quarter of the object's extent."""
    fits = [x for x in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0) if x <= 0.5 * half_mm]
    return fits[-1] if fits else 1.0


def _draw_scale_bar(ax: Any, length: float) -> None:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    ax.add_artist(
        AnchoredSizeBar(
            ax.transData, length, f"{length:.0f} mm", "lower left", frameon=False, size_vertical=0
        )
    )


def _legend_handles(paths: list[tuple[str, np.ndarray]], centerline: bool) -> list[Any]:
    from matplotlib.lines import Line2D

    handles = []
    if centerline:
        handles.append(Line2D([], [], color=CENTERLINE_COLOR, ls="--", lw=1.6, label="centreline"))
    for k, (name, _) in enumerate(paths):
        color = TARGET_COLORS[k % len(TARGET_COLORS)]
        handles.append(Line2D([], [], color=color, lw=2.0, marker="o", label=f"path to {name}"))
    return handles


# --------------------------------------------------------------------------- checks
def _checked_points(a: Any, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise GraftViewError(f"render_graft_views: {name}: shape {p.shape} is not (n >= 1, 3)")
    if not np.all(np.isfinite(p)):
        raise GraftViewError(f"render_graft_views: {name}: holds non-finite values")
    return p


def _checked_mesh(
    vertices: Any, faces: Any, distance: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = _checked_points(vertices, "vertices_mm")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise GraftViewError(f"render_graft_views: faces: shape {f.shape} is not (F >= 1, 3)")
    if not np.issubdtype(f.dtype, np.integer):
        raise GraftViewError(f"render_graft_views: faces: dtype {f.dtype} is not an integer type")
    outside = f[(f < 0) | (f >= len(v))]
    if len(outside):
        raise GraftViewError(
            f"render_graft_views: faces: index {int(outside[0])} is outside the {len(v)} vertices"
        )
    d = np.asarray(distance, dtype=float)
    if d.shape != (len(v),):
        raise GraftViewError(
            f"render_graft_views: distance_mm: shape {d.shape} does not match vertices_mm "
            f"{v.shape} (one distance per vertex)"
        )
    if not np.all(np.isfinite(d)) or d.min() < 0:
        raise GraftViewError("render_graft_views: distance_mm: holds negative or non-finite values")
    return v, f.astype(np.int64), d


def _checked_views(views: Sequence[View]) -> list[View]:
    out = list(views)
    if not out:
        raise GraftViewError("render_graft_views: views: is empty")
    for view in out:
        R = np.asarray(view.rotation, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise GraftViewError(
                f"render_graft_views: views[{view.name!r}].rotation: is not a (3, 3) rotation"
            )
    return out
