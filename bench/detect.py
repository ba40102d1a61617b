"""Benchmark: marker detection on one 512 x 512 frame (onnxruntime, CPU).

Usage: .venv/bin/python bench/detect.py [--repeats N] [--threads T] [--seed S] [--stages-only]

Times ``MarkerDetector.detect`` with the shipped model (the whole call: validation,
normalisation, network, threshold, components, centres; and the network alone) on a
simulated fenestrated-graft frame, median and 90th percentile over ``--repeats`` runs
after 5 warm-up runs. Then the same for a standard U-Net (4 levels, 16-32-64-128
channels, two 3 x 3 convolutions per level; random weights: latency does not depend on
them) exported to ONNX and run in the same process through the same ``MarkerDetector``
code with the same session options, and prints the ratio. The classical detector is
timed too. The standard U-Net needs torch and onnx (the ``train`` extra); without them
its row is skipped.

A stage table follows for the shipped model: the p50 of each ``timings_ms`` stage of
``detect()`` (``normalize``: checks, normalisation, contrast channel; ``network``;
``extract``: thresholds, components, counting, splitting, centres) over the same runs,
each also as a ratio to the ``network`` stage of the same calls, and the ratio of
normalise + extract to it (issue #17: <= 0.25). ``--stages-only`` prints just that table.

Then, when the shapes network is shipped (``models/marker_unet_shapes.onnx``, or
``--shapes-model``), the shipped model, the shapes network and (when
``models/marker_shape_classifier.onnx`` ships) the shipped model with the shape
classifier (on the shipped model's own session) are timed on one frame of the
shape-coded fenestrated graft in the same run, interleaved call by call so that a
changing load on the machine hits them alike (their ``detect()`` includes the
per-detection shape probabilities), and the ratios printed; ``--shapes-only`` runs just
that comparison.

``--against OLD.onnx`` (issue #16: ``detect()`` <= 1.5 x today's): the shipped detector
(with its second-stage candidate check, when one ships for it), the same without the
check, and ``OLD.onnx`` (e.g. the previous shipped model, ``git show
REV:stent_instantiation/models/marker_unet.onnx > OLD.onnx``), interleaved call by call on
the fenestrated frame and on the same scene in front of a real radiograph (the held-out
real-anatomy set's background), with their ratios; ``--against-only`` runs just that.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from stent_instantiation.detect import (
    SHAPES_MODEL_PATH,
    ClassicalDetector,
    MarkerDetector,
    make_session,
    network_input,
    normalize_image,
)
from stent_instantiation.detect.shape_classifier import SHAPE_CLASSIFIER_PATH, ShapeClassifier
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import (
    DEFAULT_CARM,
    DEFAULT_MODEL_PATH,
    resolve_carm,
    resolve_design,
)
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator


def timeit(fn: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall times (ms) of ``repeats`` calls after 5 warm-up calls."""
    for _ in range(5):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(out)


def interleaved(fns: list[Callable[[], object]], repeats: int) -> list[np.ndarray]:
    """Wall times (ms) of ``repeats`` rounds calling every ``fn`` once, after 5 warm-ups."""
    for _ in range(5):
        for fn in fns:
            fn()
    out: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            out[k].append((time.perf_counter() - t0) * 1e3)
    return [np.asarray(o) for o in out]


def standard_unet_onnx(folder: Path, in_channels: int) -> Path | None:
    """Export the standard U-Net (random weights) to ``folder``; None without torch/onnx."""
    try:
        import torch

        from stent_instantiation.train.export import export_onnx
        from stent_instantiation.train.models import StandardUNet
    except ImportError:
        return None
    torch.manual_seed(0)
    net = StandardUNet((16, 32, 64, 128), in_channels=in_channels).eval()
    return export_onnx(net, folder / "standard_unet.onnx", stride=net.stride)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="timed runs (>= 50)")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--shapes-model", type=Path, default=SHAPES_MODEL_PATH, help="the shapes network"
    )
    parser.add_argument(
        "--shapes-only", action="store_true", help="only the shapes network vs the shipped one"
    )
    parser.add_argument(
        "--stages-only", action="store_true", help="only the shipped model's stage table"
    )
    parser.add_argument(
        "--against", type=Path, default=None, help="an older model to compare detect() with"
    )
    parser.add_argument("--against-only", action="store_true", help="only the --against comparison")
    args = parser.parse_args()
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    if args.shapes_only:
        shipped = MarkerDetector.load(intra_op_threads=args.threads, fallback=False)
        shapes_vs_plain(args, carm, shipped)
        return
    sim = Simulator(
        load_design(resolve_design("fenestrated")),
        carm,
        SceneOptions("paper", distractors=True),
        RenderOptions(),
    )
    rng = np.random.default_rng(args.seed)
    frame = sim.render(sim.scene(rng), carm.with_angles(30.0, 0.0), rng)
    image = frame.image
    x = normalize_image(image)
    print(
        f"{os.cpu_count()} cores, onnxruntime intra-op threads {args.threads}, "
        f"{image.shape[1]} x {image.shape[0]} uint16 frame, {args.repeats} runs\n"
    )
    shipped = MarkerDetector.load(intra_op_threads=args.threads, fallback=False)
    if args.against is not None:
        against(args, sim, frame, rng)
        if args.against_only:
            return
    if args.stages_only:
        stage_table(shipped, image, carm, args.repeats)
        return
    print("| detector | detect() p50 (ms) | p90 (ms) | network alone p50 (ms) |")
    print("|---|---|---|---|")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        std_path = standard_unet_onnx(Path(tmp), shipped.channels)
        candidates = [("Focal U-Net (shipped, fast)", shipped)]
        if std_path is not None:
            std = MarkerDetector(make_session(std_path, args.threads), model_path=std_path)
            candidates.append(("standard U-Net 16-32-64-128", std))
        for name, det in candidates:
            total = timeit(lambda det=det: det.detect(image, carm), args.repeats)
            inputs = network_input(x, det.channels)[0]
            net = timeit(lambda det=det, inputs=inputs: det.predict(inputs), args.repeats)
            rows[name] = (total, net)
            print(
                f"| {name} | {np.median(total):.1f} | {np.percentile(total, 90):.1f} "
                f"| {np.median(net):.1f} |"
            )
    stage_table(shipped, image, carm, args.repeats)
    classical = ClassicalDetector()
    t = timeit(lambda: classical.detect(image, carm), args.repeats)
    print(f"| classical (top-hat) | {np.median(t):.1f} | {np.percentile(t, 90):.1f} | - |")
    if len(rows) == 2:
        (ft, fn), (st, sn) = rows.values()
        print(
            f"\nstandard U-Net / shipped: detect() {np.median(st) / np.median(ft):.1f}x, "
            f"network alone {np.median(sn) / np.median(fn):.1f}x"
        )
    else:
        print("\n(standard U-Net skipped: torch and onnx are not installed)")
    if args.shapes_model.is_file():
        shapes_vs_plain(args, carm, shipped)
    else:
        print(f"\n(shapes network skipped: {args.shapes_model} not found)")


def against(
    args: argparse.Namespace, sim: Simulator, frame: object, rng: np.random.Generator
) -> None:
    """The shipped detector with and without its check against ``args.against``."""
    from dataclasses import replace

    carm = frame.carm
    real_sim = Simulator(
        sim.design, carm, sim.scene_options, replace(sim.render_options, background="radiograph")
    )
    real = real_sim.render(real_sim.scene(rng), carm.with_angles(30.0, 0.0), rng)
    dets = {
        "shipped": MarkerDetector.load(intra_op_threads=args.threads, fallback=False),
        "shipped, no check": MarkerDetector.load(
            intra_op_threads=args.threads, fallback=False, candidates=None
        ),
        f"{args.against.name}": MarkerDetector.load(
            args.against, intra_op_threads=args.threads, fallback=False, candidates=None
        ),
    }
    print(f"check: {'yes' if dets['shipped'].candidates is not None else 'none shipped'}\n")
    print("| frame | detector | detect() p50 (ms) | p90 (ms) | ratio to the last row |")
    print("|---|---|---|---|---|")
    for label, f in (("fenestrated, CT bank", frame), ("fenestrated, radiograph", real)):
        times = interleaved(
            [lambda d=d, f=f: d.detect(f.image, carm) for d in dets.values()], args.repeats
        )
        ref = float(np.median(times[-1]))
        for name, t in zip(dets, times, strict=True):
            print(
                f"| {label} | {name} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} "
                f"| {np.median(t) / ref:.2f} |"
            )
    print()


def stage_table(det: MarkerDetector, image: np.ndarray, carm: object, repeats: int) -> None:
    """Print the p50 of ``detect()``'s stages and their ratios to the network stage."""
    for _ in range(5):
        det.detect(image, carm)
    stages: dict[str, list[float]] = {}
    for _ in range(repeats):
        for name, ms in det.detect(image, carm).timings_ms.items():
            stages.setdefault(name, []).append(ms)
    med = {name: float(np.median(v)) for name, v in stages.items()}
    net = med["network"]
    print(f"\nshipped model, detect() stages over {repeats} calls:\n")
    print("| stage | p50 (ms) | / network |")
    print("|---|---|---|")
    for name, ms in med.items():
        print(f"| {name} | {ms:.2f} | {ms / net:.2f} |")
    around = med["normalize"] + med["extract"]
    print(f"\nnormalize + extract = {around:.2f} ms = {around / net:.2f} x the network stage")


def shapes_vs_plain(args: argparse.Namespace, carm: object, shipped: MarkerDetector) -> None:
    """Time the shipped model and the shapes network on a shape-coded frame; the ratio."""
    sim = Simulator(
        load_design(resolve_design("fenestrated_coded")),
        carm,
        SceneOptions("paper", distractors=True),
        RenderOptions(),
    )
    rng = np.random.default_rng(args.seed)
    image = sim.render(sim.scene(rng), carm.with_angles(30.0, 0.0), rng).image
    x = normalize_image(image)
    shapes = MarkerDetector(
        make_session(args.shapes_model, args.threads), model_path=args.shapes_model
    )
    print("\nshape-coded fenestrated frame:\n")
    print("| detector | detect() p50 (ms) | p90 (ms) | network alone p50 (ms) |")
    print("|---|---|---|---|")
    dets = {"shipped (plain)": shipped, "shapes network": shapes}
    if SHAPE_CLASSIFIER_PATH.is_file():
        # The shipped network's own session: the difference is the classifier alone.
        dets["plain + shape classifier"] = MarkerDetector(
            shipped.session,
            model_path=DEFAULT_MODEL_PATH,
            shape_classifier=ShapeClassifier.load(),
        )
    inputs = network_input(x, shipped.channels)[0]
    calls = {}
    for name, det in dets.items():
        calls[name] = (
            lambda det=det: det.detect(image, carm),
            lambda det=det: det.predict_maps(inputs),
        )
    totals = interleaved([c[0] for c in calls.values()], args.repeats)
    nets = interleaved([c[1] for c in calls.values()], args.repeats)
    med = {}
    for name, total, net in zip(dets, totals, nets, strict=True):
        med[name] = (float(np.median(total)), float(np.median(net)))
        print(
            f"| {name} | {np.median(total):.1f} | {np.percentile(total, 90):.1f} "
            f"| {np.median(net):.1f} |"
        )
    (pt, pn), (st, sn) = list(med.values())[:2]
    print(f"\nshapes network / shipped: detect() {st / pt:.2f}x, network alone {sn / pn:.2f}x")
    if "plain + shape classifier" in med:
        ct = med["plain + shape classifier"][0]
        print(f"plain + shape classifier / shipped: detect() {ct / pt:.2f}x")


if __name__ == "__main__":
    main()
