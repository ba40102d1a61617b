"""The main job (``make demo``): a simulated FEVAR fluoroscopy stream through the graph.

1. Record a simulated stream (``record-sim``: fenestrated graft, breathing and cardiac
   motion, real-anatomy background, ground truth) into ``OUT/stream.mcap`` — or take the
   bag given with ``--bag``.
2. Bring up the four nodes in this process (DDS on loopback, the domain of
   ``ROS_DOMAIN_ID``), publish the bag's frames as fast as the graph takes them, and
   collect every output. ``segment_pose`` tracks the stream (docs/tracking.md): once a
   frame locks on, re-verified segments are ``ok``. The demo sets ``publish_ambiguous:
   true`` (:data:`DEMO_PARAMETERS`) so that the frames before the lock, and segments the
   tracker cannot verify, still get a pose and a path; the report says so, and gives the
   share of ``ok`` statuses after the first 0.5 s and how many of them are wrong (against
   the bag's ground truth). The stream's design is the plain fenestrated graft
   (:data:`DEMO_DESIGN`; why not the shape-coded one yet: there).
3. Write, under ``OUT``:

   - ``overlays/frame_NNN.png``: the frame with the detected markers (circles), the
     classified ones coloured by segment, the reprojected model markers (crosses), the
     centreline and the target paths and centres;
   - ``meshes/frame_NNN.ply``: the published graft mesh per frame, and
     ``meshes/final_full.ply``: the last frame's whole deployed graft (graft, stents,
     markers) at full resolution;
   - ``targets.json`` and ``targets.csv``: the centreline and every target path, per frame
     (mm, the output frame);
   - ``report.md`` / ``report.json``: accuracy against the ground truth
     (:mod:`stent_instantiation.nodes.tools.graph_accuracy`), segment statuses, latency
     percentiles and per-stage times, and two pictures embedded in ``report.md``:
   - ``graft_views.png``: the last frame's published graft mesh, AP and left lateral
     (patient frame), each face coloured by its distance to the true graft (centres
     aligned, as the accuracy table), with the centreline and target paths
     (:mod:`stent_instantiation.evaluation.graft_views`);
   - ``status_strip.png``: every segment's status in every frame
     (:mod:`stent_instantiation.evaluation.status_strip`);
   - ``designs/``: every shipped design's reference mesh and summary.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np

from msg_adapters import (
    cloud_to_markers,
    marker_to_triangles,
    msg_to_image,
    msg_to_poses,
    msg_to_segment_statuses,
    path_to_polyline,
)
from stent_instantiation.evaluation.graft_views import TargetPath, render_graft_views
from stent_instantiation.evaluation.status_strip import render_status_strip
from stent_instantiation.geometry.carm import CArm, project_points
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.mesh import build_mesh, export_mesh
from stent_instantiation.geometry.mesh_distance import MeshDistance
from stent_instantiation.io.design_meshes import run_demo as write_design_meshes
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.tools.graph_accuracy import FrameAccuracy, frame_accuracy
from stent_instantiation.nodes.tools.graph_run import (
    BagFrame,
    FrameOutputs,
    GraphHarness,
    read_bag_frames,
    stamp_key,
)
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder

#: Segment colours of the overlays (BGR).
_COLORS = [(60, 180, 255), (90, 230, 90), (255, 160, 60), (230, 90, 230), (80, 220, 220)]


def run_demo_job(
    out_dir: str | Path,
    frames: int = 30,
    bag: str | Path | None = None,
    seed: int = 0,
    log: TextIO = sys.stderr,
    design: str | None = None,
) -> dict[str, Any]:
    """Run the job (module docstring); returns the report document.

    ``design``: the simulated stream's design (default :func:`demo_design`, the plain
    fenestrated graft; ``"fenestrated_coded"`` for shape-coded markers, with the shape
    classifier). Not used with ``bag``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print("[1/4] reference meshes of the shipped designs", file=log)
    write_design_meshes(out / "designs", log=log)
    if bag is None:
        from stent_instantiation.nodes.tools.bag_record import record_sim

        bag = out / "stream.mcap"
        design = design or demo_design()
        print(f"[2/4] recording {frames} simulated frames of {design} into {bag}", file=log)
        record_sim(bag, design, n_frames=frames, seed=seed, overwrite=True, progress=log)
    else:
        print(f"[2/4] using the bag {bag}", file=log)
    bag_frames = read_bag_frames(str(bag))
    if not bag_frames:
        raise ValueError(f"bag {bag} holds no /fluoro/image_raw frames")
    design_name = _design_of(bag_frames)
    design = load_design(resolve_design(design_name))
    carm = carm_from_json(bag_frames[0].carm_json)

    print(f"[3/4] running the graph on {len(bag_frames)} frames", file=log)
    domain = int(os.environ.get("ROS_DOMAIN_ID", "57"))
    params = ("-p", f"design_file:={design_name}", *DEMO_PARAMETERS, *_shapes_model(design))
    holes = [h.name for h in design.holes]
    with GraphHarness(domain, target_names=holes, ros_arguments=params) as g:
        g.nodes[3].set_parameters([_param("mesh_period_s", 0.0)])
        if not g.wait_for_graph():
            raise RuntimeError("the graph did not come up")
        g.publish_carm(bag_frames[0].carm_json)
        g.prime(bag_frames[0].image)
        t0 = time.perf_counter()
        g.feed([f.image for f in bag_frames])
        g.settle(0.5)
        wall_s = time.perf_counter() - t0
        outputs = [g.frames.get(stamp_key(f.image.header), FrameOutputs()) for f in bag_frames]
        stages = {n.get_name(): n.stats.percentiles() for n in g.nodes}
        counts = {
            n.get_name(): {
                "in": n.stats.frames_in,
                "out": n.stats.frames_out,
                "rejected": n.stats.rejected,
                "dropped": n.stats.dropped,
            }
            for n in g.nodes
        }

    print("[4/4] writing overlays, meshes, paths and the report", file=log)
    builder = ShapeBuilder(design, build_mesh(design, 4.0, 6.0, 4))
    accuracy: list[FrameAccuracy | None] = []
    for k, (bf, fo) in enumerate(zip(bag_frames, outputs, strict=True)):
        accuracy.append(
            frame_accuracy(fo, bf, builder) if fo.poses is not None and fo.mesh else None
        )
        _write_overlay(out / "overlays" / f"frame_{k:03d}.png", bf, fo, design, carm)
        if fo.mesh is not None:
            _write_marker_mesh(out / "meshes" / f"frame_{k:03d}.ply", fo)
    _write_full_mesh(out / "meshes" / "final_full.ply", outputs, design)
    _write_targets(out, bag_frames, outputs)
    report = _report(bag, design, bag_frames, outputs, accuracy, stages, counts, wall_s)
    report["stream_statuses"] = stream_status_summary(bag_frames, outputs, design)
    report["pictures"] = _write_pictures(out, bag_frames, outputs, builder, carm, log)
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    (out / "report.md").write_text(_markdown(report), encoding="utf-8")
    print(f"report: {out / 'report.md'}", file=log)
    return report


#: Parameters of the demo's graph besides the design (module docstring, step 2): every
#: frame delivered (reliable images), and ambiguous segments' poses published (#15).
DEMO_PARAMETERS = ("-p", "image_qos:=reliable", "-p", "publish_ambiguous:=true")
#: What report.md says about ``publish_ambiguous`` (the demo overrides the safe default).
AMBIGUOUS_NOTE = (
    "This demo runs `segment_pose` with `publish_ambiguous: true`, so that the frames "
    "before the stream locks on, and the segments the tracker cannot verify in a frame, "
    "still get a pose and a target path; their status stays `ambiguous`. A deployment "
    "keeps the node's safe default (`false`): only `ok` segments -- re-verified in every "
    "frame by the stream tracker (docs/tracking.md, issue #15) -- reach the planner."
)
#: The demo stream's design. The plain fenestrated graft: with the shipped shape
#: classifier (shape accuracy 93.7 %, docs/detection.md "Shape-coded markers") the
#: shape-coded stream gives as many `ok` statuses as the plain one (88 of 110 after 0.5 s,
#: none wrong, seed 0: one segment whose ring and cross overlap in this view stays
#: `ambiguous` in both) with a larger mesh distance (1.86 against 1.59 mm), so shape
#: coding stays opt-in: ``stent-instantiation demo --design fenestrated_coded``.
DEMO_DESIGN = "fenestrated"
#: The shape-coded variant of the demo's graft.
CODED_DEMO_DESIGN = "fenestrated_coded"
#: Statuses of the frames before this time (s from the first frame) are not counted in
#: the report's "after the first 0.5 s" figure (the stream locks on in that time).
SETTLE_S = 0.5
#: A detection is the marker it is labelled as when within this distance of the true
#: marker's centre (px at the image; about 1 mm at the isocentre of the shipped C-arm).
MATCH_GATE_PX = 2.0


def demo_design() -> str:
    """The default design of the demo stream (:data:`DEMO_DESIGN`)."""
    return DEMO_DESIGN


def _shapes_model(design: Design) -> tuple[str, ...]:
    """The segmentation node's parameters that give a shape-coded design's detections shapes.

    ``shape_classifier:=default`` (the plain network and the shipped patch classifier)
    where that file ships, else ``model_path:=`` the shapes network; nothing for a plain
    design.
    """
    if not getattr(design, "shape_coded", False):
        return ()
    try:
        from stent_instantiation.detect.onnx_backend import SHAPES_MODEL_PATH
        from stent_instantiation.detect.shape_classifier import SHAPE_CLASSIFIER_PATH
    except ImportError:
        return ()
    if SHAPE_CLASSIFIER_PATH.is_file():
        return ("-p", "shape_classifier:=default")
    return ("-p", f"model_path:={SHAPES_MODEL_PATH}") if SHAPES_MODEL_PATH.is_file() else ()


def _stamp_s(bf: BagFrame) -> float:
    st = bf.image.header.stamp
    return st.sec + 1e-9 * st.nanosec


def stream_status_summary(
    frames: list[BagFrame], outputs: list[FrameOutputs], design: Design
) -> dict[str, Any]:
    """The statuses after the first :data:`SETTLE_S` s, and how many ``ok`` ones are wrong.

    A frame's segment is *right* when the detections ``segment_pose`` labelled with it
    (``stent/markers_2d_labeled``) are exactly the true markers' (each within
    :data:`MATCH_GATE_PX` of the true centre in the bag's ground truth,
    :func:`~stent_instantiation.sim.detections.segments_correct`); a frame without
    ground truth or labels counts its ``ok`` statuses as not judged.
    """
    from stent_instantiation.sim.detections import match_detections, segments_correct

    n, m = len(design.segments), len(design.markers)
    out = {
        "settle_s": SETTLE_S,
        "statuses": 0,
        "ok": 0,
        "wrong_and_ok": 0,
        "unjudged_ok": 0,
        "ok_fraction": float("nan"),
        "wrong_given_ok": float("nan"),
    }
    if not frames:
        return out
    t0 = _stamp_s(frames[0])
    for bf, fo in zip(frames, outputs, strict=True):
        if _stamp_s(bf) - t0 < SETTLE_S - 1e-6:
            continue
        row = _status_row(fo, n)
        out["statuses"] += n
        ok = np.array([r == SegmentStatus.OK for r in row])
        out["ok"] += int(ok.sum())
        right = _right_segments(bf, fo, n, m, match_detections, segments_correct)
        if right is None:
            out["unjudged_ok"] += int(ok.sum())
            continue
        out["wrong_and_ok"] += int((ok & ~right).sum())
    if out["statuses"]:
        out["ok_fraction"] = out["ok"] / out["statuses"]
    judged = out["ok"] - out["unjudged_ok"]
    if judged:
        out["wrong_given_ok"] = out["wrong_and_ok"] / judged
    return out


def _right_segments(bf, fo, n, m, match_detections, segments_correct) -> np.ndarray | None:
    """``(n,)`` bool per segment, or None without ground truth or labels."""
    if fo.labeled is None or not bf.gt_frame_json:
        return None
    try:
        gt = json.loads(bf.gt_frame_json)
        truth_uv = np.full((n, m, 2), np.nan)
        for mk in gt["markers"]:
            truth_uv[int(mk["segment"]), int(mk["type"])] = (float(mk["u"]), float(mk["v"]))
    except (KeyError, TypeError, ValueError, IndexError):
        return None
    labeled = cloud_to_markers(fo.labeled, required=("u", "v"))
    truth = match_detections(labeled.uv, np.nan_to_num(truth_uv, nan=-1e6), MATCH_GATE_PX)
    chosen = []
    for i in range(n):
        det = np.full(m, -1, dtype=np.int64)
        for d in np.flatnonzero(labeled.segment == i):
            k = int(labeled.type[d])
            if 0 <= k < m:
                det[k] = d
        chosen.append(det)
    return segments_correct(chosen, [not (c >= 0).any() for c in chosen], truth)


def _param(name: str, value: Any) -> Any:
    from rclpy.parameter import Parameter

    return Parameter(name, value=value)


def _design_of(frames: list[BagFrame]) -> str:
    """The design name of a bag (its ground-truth frame JSON), default fenestrated."""
    try:
        return json.loads(frames[0].gt_frame_json).get("design") or "fenestrated"
    except (json.JSONDecodeError, AttributeError):
        return "fenestrated"


def _to_8bit(image: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(image[::4, ::4], [0.5, 99.5])
    x = np.clip((image.astype(np.float32) - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.cvtColor((255 * x).astype(np.uint8), cv2.COLOR_GRAY2BGR)  # attenuation white


def _pt(uv: np.ndarray) -> tuple[int, int]:
    return round(float(uv[0])), round(float(uv[1]))


def _write_overlay(path: Path, bf: BagFrame, fo: FrameOutputs, design: Design, carm: CArm) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = _to_8bit(msg_to_image(bf.image))
    if fo.markers_2d is not None:
        for uv in cloud_to_markers(fo.markers_2d, required=("u", "v")).uv:
            cv2.circle(img, _pt(uv), 6, (200, 200, 200), 1, cv2.LINE_AA)
    if fo.labeled is not None:
        m = cloud_to_markers(fo.labeled, required=("u", "v"))
        for uv, seg in zip(m.uv, m.segment, strict=True):
            if seg >= 0:
                cv2.circle(img, _pt(uv), 6, _COLORS[seg % len(_COLORS)], 2, cv2.LINE_AA)
    if fo.poses is not None:
        poses = fo.segment_poses()
        for i in np.flatnonzero(poses.valid):
            local = design.segment_markers_local(int(i))
            cam = local @ poses.R[i].T + poses.t_mm[i]
            for uv in project_points(cam, carm):
                c = _pt(uv)
                color = _COLORS[i % len(_COLORS)]
                cv2.drawMarker(img, c, color, cv2.MARKER_CROSS, 8, 1, cv2.LINE_AA)
    if fo.centerline is not None and len(fo.centerline.poses) > 1:
        uv = project_points(path_to_polyline(fo.centerline), carm)
        cv2.polylines(img, [np.round(uv).astype(np.int32)], False, (255, 200, 0), 1, cv2.LINE_AA)
    for name, p in fo.targets.items():
        pts = path_to_polyline(p)
        if len(pts) < 2:
            continue
        uv = project_points(pts, carm)
        cv2.polylines(img, [np.round(uv).astype(np.int32)], False, (0, 140, 255), 1, cv2.LINE_AA)
        cv2.circle(img, _pt(uv[-1]), 4, (0, 0, 255), -1, cv2.LINE_AA)
        cv2.putText(img, name, _pt(uv[-1] + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 255), 1)
    cv2.putText(
        img,
        f"t = {bf.image.header.stamp.sec % 100}.{bf.image.header.stamp.nanosec // 1_000_000:03d} s",
        (12, 16),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
    )
    cv2.imwrite(str(path), img)


def _write_marker_mesh(path: Path, fo: FrameOutputs) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    verts, faces = marker_to_triangles(fo.mesh)
    mesh = trimesh.Trimesh(verts, faces, process=True)  # welds the unwelded triangles
    mesh.export(path)


def _write_full_mesh(path: Path, outputs: list[FrameOutputs], design: Design) -> None:
    """The last frame with poses, rebuilt at the design's full resolution."""
    last = next((o for o in reversed(outputs) if o.poses is not None), None)
    if last is None:
        return
    poses = last.segment_poses()
    status = [SegmentStatus.OK if v else SegmentStatus.FAILED for v in poses.valid]
    shape = ShapeBuilder(design).build(np.nan_to_num(poses.R), np.nan_to_num(poses.t_mm), status)
    export_mesh(shape.mesh, path)


def _write_targets(out: Path, frames: list[BagFrame], outputs: list[FrameOutputs]) -> None:
    doc = []
    with (out / "targets.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["frame", "stamp_s", "path", "index", "x_mm", "y_mm", "z_mm"])
        for k, (bf, fo) in enumerate(zip(frames, outputs, strict=True)):
            stamp = bf.image.header.stamp.sec + 1e-9 * bf.image.header.stamp.nanosec
            entry: dict[str, Any] = {"frame": k, "stamp_s": stamp, "targets": {}}
            paths = dict(fo.targets)
            if fo.centerline is not None:
                paths = {"centerline": fo.centerline, **paths}
            for name, p in paths.items():
                pts = path_to_polyline(p)
                if name == "centerline":
                    entry["centerline_mm"] = pts.round(3).tolist()
                else:
                    entry["targets"][name] = pts.round(3).tolist()
                for i, (x, y, z) in enumerate(pts):
                    w.writerow([k, f"{stamp:.6f}", name, i, f"{x:.3f}", f"{y:.3f}", f"{z:.3f}"])
            entry["frame_id"] = fo.centerline.header.frame_id if fo.centerline else ""
            doc.append(entry)
    (out / "targets.json").write_text(json.dumps({"frames": doc}) + "\n", encoding="utf-8")


#: The report's pictures (under OUT, embedded in report.md).
GRAFT_VIEWS_PNG = "graft_views.png"
STATUS_STRIP_PNG = "status_strip.png"


@dataclass(frozen=True)
class _GraftPicture:
    """One frame's published graft, ready for :func:`render_graft_views` (patient frame)."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    distance_mm: np.ndarray
    targets: list[TargetPath]
    centerline_mm: np.ndarray | None


def _write_pictures(
    out: Path,
    frames: list[BagFrame],
    outputs: list[FrameOutputs],
    builder: ShapeBuilder,
    carm: CArm,
    log: TextIO,
) -> dict[str, Any]:
    """The graft views of the last frame with a mesh, and the status strip of all frames."""
    t0 = time.perf_counter()
    doc: dict[str, Any] = {}
    last = next(
        (
            k
            for k in reversed(range(len(frames)))
            if outputs[k].mesh is not None and frames[k].gt_poses is not None
        ),
        None,
    )
    if last is not None:
        pic = _graft_picture(frames[last], outputs[last], builder, carm)
        mean_mm = float(pic.distance_mm.mean())
        render_graft_views(
            out / GRAFT_VIEWS_PNG,
            pic.vertices_mm,
            pic.faces,
            pic.distance_mm,
            targets=pic.targets,
            centerline_mm=pic.centerline_mm,
            title=f"frame {last}: published graft, coloured by its distance to the ground "
            f"truth (centres aligned; mean {mean_mm:.2f} mm)",
        )
        doc["graft_views"] = {"file": GRAFT_VIEWS_PNG, "frame": last, "mean_distance_mm": mean_mm}
    n_segments = len(builder.design.segments)
    rows = [_status_row(fo, n_segments) for fo in outputs]
    render_status_strip(
        out / STATUS_STRIP_PNG, rows, title="segment status per frame (graph outputs)"
    )
    doc["status_strip"] = {"file": STATUS_STRIP_PNG, "frames": len(rows)}
    doc["seconds"] = time.perf_counter() - t0
    print(f"pictures: {GRAFT_VIEWS_PNG}, {STATUS_STRIP_PNG} ({doc['seconds']:.1f} s)", file=log)
    return doc


def _graft_picture(
    bf: BagFrame, fo: FrameOutputs, builder: ShapeBuilder, carm: CArm
) -> _GraftPicture:
    """The published mesh and paths with each vertex's distance to the true graft.

    The distance is :func:`frame_accuracy`'s (centres aligned, X-ray source frame); the
    points are then mapped to the patient frame for the AP and lateral views.
    """
    verts, faces = marker_to_triangles(fo.mesh)
    gt = msg_to_poses(bf.gt_poses)
    truth = builder.build(gt.R, gt.t_mm, [SegmentStatus.OK] * len(gt.valid)).mesh.graft
    shift = truth.vertices.mean(axis=0) - verts.mean(axis=0)
    distance = MeshDistance(truth.vertices, truth.faces)(verts + shift)
    R, t = carm.isocenter_from_camera()

    def to_patient(p: np.ndarray) -> np.ndarray:
        return p @ R.T + t

    targets = [
        TargetPath(name, to_patient(path_to_polyline(p)))
        for name, p in fo.targets.items()
        if len(p.poses)
    ]
    line = fo.centerline
    centerline = to_patient(path_to_polyline(line)) if line is not None and line.poses else None
    return _GraftPicture(to_patient(verts), faces, distance, targets, centerline)


def _status_row(fo: FrameOutputs, n_segments: int) -> list[SegmentStatus | None]:
    """Each segment's status in one frame (None: not reported).

    ``segment_pose``'s status (``stent/segment_status``); a ``failed`` segment of a frame
    whose shape was built (target paths published) is ``interpolated``: ``graft_mesh``
    interpolated it from its neighbours.
    """
    row: list[SegmentStatus | None] = [None] * n_segments
    if fo.status is None:
        return row
    for r in msg_to_segment_statuses(fo.status):
        if 0 <= r.segment < n_segments:
            failed = r.status == SegmentStatus.FAILED
            interpolated = failed and fo.target_paths is not None
            row[r.segment] = SegmentStatus.INTERPOLATED if interpolated else r.status
    return row


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if not len(a):
        return {"n": 0}
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"n": len(a), "mean": float(a.mean()), "p50": p50, "p95": p95, "p99": p99}


def _report(bag, design, frames, outputs, accuracy, stages, counts, wall_s) -> dict[str, Any]:
    statuses: dict[str, int] = {}
    for fo in outputs:
        if fo.status is not None:
            for r in msg_to_segment_statuses(fo.status):
                statuses[str(r.status)] = statuses.get(str(r.status), 0) + 1
    acc = [a for a in accuracy if a is not None]
    return {
        "bag": str(bag),
        "design": design.name,
        "frames": len(frames),
        "frames_with_paths": sum(o.target_paths is not None for o in outputs),
        "wall_s": wall_s,
        "latency_ms": _stats([o.latency_ms for o in outputs]),
        "rotation_error_deg": _stats([float(x) for a in acc for x in a.rotation_deg]),
        "mesh_distance_mm": _stats([a.mesh_distance_mm for a in acc]),
        "target_error_mm": _stats([float(x) for a in acc for x in a.target_error_mm]),
        "raw_displacement_mm": _stats([float(np.linalg.norm(a.shift_mm)) for a in acc]),
        "segment_statuses": statuses,
        "nodes": counts,
        "stages_ms": stages,
    }


def _markdown(r: dict[str, Any]) -> str:
    def row(label: str, s: dict[str, float], unit: str) -> str:
        if not s.get("n"):
            return f"| {label} | - | - | - | - |"
        return (
            f"| {label} ({unit}) | {s['mean']:.2f} | {s['p50']:.2f} | {s['p95']:.2f} | "
            f"{s['p99']:.2f} |"
        )

    lines = [
        "# Demo: simulated FEVAR stream through the ROS 2 graph",
        "",
        f"Bag `{r['bag']}`, design `{r['design']}`: {r['frames']} frames, "
        f"{r['frames_with_paths']} with target paths, in {r['wall_s']:.1f} s (frames published "
        "as fast as the graph takes them, one at a time, in one process).",
        "",
        "## Accuracy against the simulator's ground truth",
        "",
        "| | mean | p50 | p95 | p99 |",
        "|---|---|---|---|---|",
        row("segment rotation error", r["rotation_error_deg"], "deg"),
        row("mesh distance, centres aligned", r["mesh_distance_mm"], "mm"),
        row("target centre error, centres aligned", r["target_error_mm"], "mm"),
        row("raw displacement (depth, mostly)", r["raw_displacement_mm"], "mm"),
        "",
        "Segment statuses over all frames: "
        + ", ".join(f"{v} {k}" for k, v in sorted(r["segment_statuses"].items())),
        "",
        *_stream_markdown(r.get("stream_statuses")),
        AMBIGUOUS_NOTE,
        "",
        "## Latency, image published -> target paths received (one frame in flight)",
        "",
        "| | mean | p50 | p95 | p99 |",
        "|---|---|---|---|---|",
        row("latency", r["latency_ms"], "ms"),
        "",
        "The 15 fps streaming figure is `bench/pipeline_latency.py` (docs/ros.md).",
        "",
        "## Nodes",
        "",
        "| node | frames in | out | rejected | dropped | callback p50 (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in r["nodes"].items():
        cb = r["stages_ms"].get(name, {}).get("callback_p50_ms", float("nan"))
        lines.append(
            f"| {name} | {c['in']} | {c['out']} | {c['rejected']} | {c['dropped']} | {cb:.1f} |"
        )
    lines += _pictures_markdown(r.get("pictures", {}))
    lines += [
        "",
        "Outputs: `overlays/` (detected markers: grey circles; classified: coloured by "
        "segment; reprojected model markers: crosses; centreline: cyan; target paths: orange "
        "with red centres), `meshes/`, `targets.json`, `targets.csv`, `designs/`.",
    ]
    return "\n".join(lines) + "\n"


def _stream_markdown(st: dict[str, Any] | None) -> list[str]:
    """The report's lines on the statuses after the stream locked on (none without)."""
    if not st or not st.get("statuses"):
        return []
    wrong = st["wrong_given_ok"]
    judged = st["ok"] - st["unjudged_ok"]
    return [
        f"After the first {st['settle_s']:g} s (the stream locks on, docs/tracking.md): "
        f"**{st['ok']} of {st['statuses']} segment statuses `ok` "
        f"({100 * st['ok_fraction']:.1f} %)**; wrong and `ok`: {st['wrong_and_ok']} of "
        f"{judged} judged `ok` statuses"
        + (f" ({100 * wrong:.2f} %)" if judged else "")
        + " (labels checked against the bag's ground truth).",
        "",
    ]


def _pictures_markdown(p: dict[str, Any]) -> list[str]:
    """The report's section embedding the pictures (nothing when none was written)."""
    lines = []
    if "graft_views" in p:
        g = p["graft_views"]
        lines += [
            "",
            "## The instantiated graft",
            "",
            f"![Frame {g['frame']}: the published graft, AP and left lateral]({g['file']})",
            "",
            f"Frame {g['frame']} as the graph published it (graft mesh, centreline dashed, "
            "one path per fenestration or scallop ending at its centre), in the patient "
            "frame: AP (facing the patient) and left lateral. Each face is coloured by its "
            "distance to the ground-truth graft after aligning the two centres (the paper's "
            f"Fig. 5a; the table's mesh distance, here {g['mean_distance_mm']:.2f} mm).",
        ]
    if "status_strip" in p:
        lines += [
            "",
            "## Segment statuses over time",
            "",
            f"![Segment status per frame]({p['status_strip']['file']})",
            "",
            "One column per frame, one row per segment (0, distal, at the bottom): the "
            "status `segment_pose` published (`interpolated`: `failed` there, interpolated "
            "from its neighbours by `graft_mesh`; grey: no status for that frame).",
        ]
    return lines
