"""Evaluate streams: simulated fluoroscopy streams solved frame by frame through the tracker.

Per shipped design, ``streams`` simulated streams
(:class:`~stent_instantiation.sim.stream.FluoroStream`: breathing and heartbeat, the
paper's deployment preset, seeds ``seed + j``, disjoint from the demo's seed 0) are
solved frame by frame by a :class:`~stent_instantiation.pipeline.StreamInstantiator`
(lock-on tracking, docs/tracking.md). The centres are synthetic: the true markers
projected, Gaussian noise of ``noise_px`` (0.5 px), markers closer than ``merge_px``
merged, the commercial distractor markers added on the designs that have them
(fenestrated), shuffled (:func:`~stent_instantiation.sim.detections.synthetic_detections`);
no image is rendered. On a shape-coded design (``*_coded``) every detection also gets
the shape-coded detector's per-detection shape probabilities, drawn with its
measured confusion (:func:`~stent_instantiation.sim.shape_evidence.synthetic_shape_probs`),
and the tracker uses them as evidence.

Reported per design, over the segment statuses of the frames after the first
``settle_s`` seconds (0.5 s):

- ``ok_fraction``: the fraction of statuses that are ``ok`` (target >= 98 %);
- ``wrong_given_ok``: of the ``ok`` statuses, the fraction whose markers are not exactly
  the true ones (:func:`~stent_instantiation.sim.detections.segments_correct`; target
  <= 0.2 %);
- ``ok_given_right``: of the right segments, the fraction reported ``ok``;
- the lock and release events (frame, text) of every stream.

Run ``python -m stent_instantiation.evaluation.streams --out DIR`` (JSON + Markdown).
Lengths in px, times in s.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.classify.tracking import TrackerConfig
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.pipeline import StreamInstantiator
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import (
    match_detections,
    segments_correct,
    synthetic_detections,
)
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.shape_evidence import synthetic_shape_probs
from stent_instantiation.sim.stream import DEFAULT_FPS, FluoroStream, move_scene

__all__ = ["StreamEvaluation", "StreamsConfig", "evaluate_streams", "main", "streams_markdown"]


@dataclass(frozen=True)
class StreamsConfig:
    """What :func:`evaluate_streams` runs.

    Attributes:
        designs: shipped design names.
        streams: streams per design.
        frames: frames per stream.
        fps: frame rate (frames per second).
        seed: seed of the first stream (stream ``j`` has ``seed + j``; the demo uses 0).
        noise_px: centre noise (std, px).
        merge_px: centres closer than this merge (px).
        distractors: designs whose scenes carry commercial distractor markers.
        settle_s: statuses of frames before this time are not counted (s).
        carm: the C-arm (shipped name or file).
        centres: ``"synthetic"`` (projected ground truth, above) or ``"detector"``: each
            frame rendered (:meth:`FluoroStream.frame`) and run through the marker
            detector ``detector``; a detection is the marker whose projected centre is
            within 1 mm (at the isocentre) of it
            (:func:`~stent_instantiation.sim.detections.match_detections`).
        detector: ``"onnx"``, ``"weighted"``, ``"classical"`` (``centres="detector"``);
            ``"onnx"`` on a shape-coded design is the ``"shapes"`` detector (the network
            and the shape classifier, whose shape probabilities the tracker uses).
    """

    designs: tuple[str, ...] = (
        "iliac",
        "fenestrated",
        "thoracic",
        "iliac_coded",
        "fenestrated_coded",
        "thoracic_coded",
    )
    streams: int = 3
    frames: int = 30
    fps: float = DEFAULT_FPS
    seed: int = 1000
    noise_px: float = 0.5
    merge_px: float = 1.5
    distractors: tuple[str, ...] = ("fenestrated", "fenestrated_coded")
    settle_s: float = 0.5
    carm: str = DEFAULT_CARM
    centres: str = "synthetic"
    detector: str = "onnx"

    def __post_init__(self) -> None:
        if self.centres not in ("synthetic", "detector"):
            raise ValueError(
                f"StreamsConfig.centres must be 'synthetic' or 'detector', got {self.centres!r}"
            )


@dataclass(frozen=True)
class StreamEvaluation:
    """The counts of one design (module docstring)."""

    design: str
    streams: int
    frames: int
    statuses: int
    ok: int
    wrong_and_ok: int
    right: int
    right_and_ok: int
    refused_frames: int
    events: tuple[tuple[int, int, str], ...]

    @property
    def ok_fraction(self) -> float:
        """Fraction of the counted statuses that are ``ok``."""
        return self.ok / self.statuses if self.statuses else float("nan")

    @property
    def wrong_given_ok(self) -> float:
        """Fraction of the ``ok`` statuses whose markers are wrong (0 when none is ok)."""
        return self.wrong_and_ok / self.ok if self.ok else 0.0

    @property
    def ok_given_right(self) -> float:
        """Fraction of the right segments reported ``ok``."""
        return self.right_and_ok / self.right if self.right else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values, with the fractions."""
        d = asdict(self)
        d["events"] = [{"stream": s, "frame": f, "event": e} for s, f, e in self.events]
        d.update(
            ok_fraction=self.ok_fraction,
            wrong_given_ok=self.wrong_given_ok,
            ok_given_right=self.ok_given_right,
        )
        return d


def evaluate_design(
    name: str, cfg: StreamsConfig, tracker: TrackerConfig | None = None
) -> StreamEvaluation:
    """The streams of one design (module docstring)."""
    design = load_design(resolve_design(name))
    carm = load_carm(resolve_carm(cfg.carm))
    options = SceneOptions(distractors=name in cfg.distractors)
    detector = gate_px = None
    if cfg.centres == "detector":
        from stent_instantiation.detect import mm_per_px_at_isocenter
        from stent_instantiation.evaluation.detection import make_detector
        from stent_instantiation.evaluation.protocol import MATCH_GATE_MM

        # A shape-coded design's detections carry shape probabilities: the shipped
        # network with the shape classifier after it.
        kind = "shapes" if design.shape_coded and cfg.detector == "onnx" else cfg.detector
        detector = make_detector(kind)
        gate_px = MATCH_GATE_MM / mm_per_px_at_isocenter(carm)
    counts = dict(statuses=0, ok=0, wrong_and_ok=0, right=0, right_and_ok=0, refused=0)
    events: list[tuple[int, int, str]] = []
    solver = None
    for j in range(cfg.streams):
        stream = FluoroStream(design, carm, options, fps=cfg.fps, seed=cfg.seed + j)
        solver = StreamInstantiator(
            design, carm, tracker=tracker, instantiator=solver.instantiator if solver else None
        )
        rng = np.random.default_rng(np.random.SeedSequence(cfg.seed + j, spawn_key=(7,)))
        for k in range(cfg.frames):
            t = stream.time_s(k)
            motion = stream.motion_at(t)
            scene = move_scene(stream.base_scene, motion.R, motion.t_mm)
            view = stream.view_at(t)
            probs = None
            if detector is not None:
                frame = stream.frame(k).frame
                det = detector.detect(frame.image, view)
                n, m = scene.deployment.marker_positions.shape[:2]
                truth = match_detections(det.uv, frame.marker_uv.reshape(n, m, 2), gate_px)
                probs = getattr(det, "shape_probs", None)
            else:
                truth = synthetic_detections(
                    scene.deployment.marker_positions,
                    view,
                    rng,
                    cfg.noise_px,
                    scene.distractor_positions if len(scene.distractor_positions) else None,
                    merge_px=cfg.merge_px,
                )
            if design.shape_coded and detector is None:
                ids = np.asarray(design.marker_shape_ids)
                index = np.where(truth.labels[:, 1] >= 0, ids[truth.labels[:, 1]], -1)
                probs = synthetic_shape_probs(index, rng)
            result = solver.solve(truth.uv, shape_probs=probs)
            if result.event:
                events.append((j, k, result.event))
            counted = t >= cfg.settle_s - 1e-9
            if result.instantiation is None:
                if counted:
                    counts["refused"] += 1
                    counts["statuses"] += len(design.segments)
                continue
            segs = result.instantiation.segments
            cls = result.instantiation.classification
            right = segments_correct(
                [s.detections for s in cls.segments],
                [s.status == SegmentStatus.FAILED for s in segs],
                truth,
            )
            if not counted:
                continue
            ok = np.array([s.status == SegmentStatus.OK for s in segs])
            counts["statuses"] += len(segs)
            counts["ok"] += int(ok.sum())
            counts["wrong_and_ok"] += int((ok & ~right).sum())
            counts["right"] += int(right.sum())
            counts["right_and_ok"] += int((ok & right).sum())
    return StreamEvaluation(
        name,
        cfg.streams,
        cfg.frames,
        counts["statuses"],
        counts["ok"],
        counts["wrong_and_ok"],
        counts["right"],
        counts["right_and_ok"],
        counts["refused"],
        tuple(events),
    )


def evaluate_streams(
    cfg: StreamsConfig | None = None, tracker: TrackerConfig | None = None
) -> list[StreamEvaluation]:
    """Every design of ``cfg`` (module docstring)."""
    cfg = cfg or StreamsConfig()
    return [evaluate_design(name, cfg, tracker) for name in cfg.designs]


def streams_markdown(results: list[StreamEvaluation], cfg: StreamsConfig) -> str:
    """The Markdown report of :func:`evaluate_streams`."""
    lines = [
        "# Evaluate streams: lock-on tracking",
        "",
        f"{cfg.streams} streams per design, {cfg.frames} frames at {cfg.fps:g} fps, seeds "
        f"{cfg.seed}..{cfg.seed + cfg.streams - 1}; "
        + (
            f"detector centres ({cfg.detector}, rendered frames)"
            if cfg.centres == "detector"
            else f"synthetic centres ({cfg.noise_px:g} px noise, merged within {cfg.merge_px:g} px)"
        )
        + f", distractors on {', '.join(cfg.distractors) or 'none'}; statuses counted "
        f"after the first {cfg.settle_s:g} s.",
        "",
        "| design | statuses | ok | wrong given ok | ok given right | refused frames | "
        "locks | releases |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        locks = sum("lock" in e.split(";")[-1] for _, _, e in r.events)
        releases = sum(e.startswith("release") for _, _, e in r.events)
        lines.append(
            f"| {r.design} | {r.statuses} | {100 * r.ok_fraction:.1f} % | "
            f"{100 * r.wrong_given_ok:.2f} % ({r.wrong_and_ok}) | "
            f"{100 * r.ok_given_right:.1f} % | {r.refused_frames} | {locks} | {releases} |"
        )
    lines += ["", "Events (stream, frame, event):", ""]
    for r in results:
        for s, f, e in r.events:
            lines.append(f"- {r.design} stream {s}, frame {f}: {e}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m stent_instantiation.evaluation.streams --out DIR``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder (streams.json, streams.md)")
    ap.add_argument("--designs", nargs="+", default=list(StreamsConfig.designs))
    ap.add_argument("--streams", type=int, default=StreamsConfig.streams)
    ap.add_argument("--frames", type=int, default=StreamsConfig.frames)
    ap.add_argument("--seed", type=int, default=StreamsConfig.seed)
    ap.add_argument("--centres", choices=("synthetic", "detector"), default="synthetic")
    ap.add_argument("--detector", default=StreamsConfig.detector)
    args = ap.parse_args(argv)
    cfg = StreamsConfig(
        designs=tuple(args.designs),
        streams=args.streams,
        frames=args.frames,
        seed=args.seed,
        centres=args.centres,
        detector=args.detector,
    )
    results = evaluate_streams(cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"config": asdict(cfg), "designs": [r.to_dict() for r in results]}
    (out / "streams.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    md = streams_markdown(results, cfg)
    (out / "streams.md").write_text(md, encoding="utf-8")
    sys.stdout.write(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
