"""Onnxruntime latency of the marker network's architecture choices (CPU, 512 x 512).

Usage: ``.venv/bin/python -m stent_instantiation.train.arch_bench [--repeats N] [--threads T]``

Each candidate is built with random weights (latency does not depend on them), put in
eval mode, exported to ONNX with :func:`stent_instantiation.train.export.export_onnx` and
run by onnxruntime exactly as :class:`stent_instantiation.detect.MarkerDetector` runs the
shipped model (same session options). Prints a Markdown table: parameters, multiply-adds
per 512 x 512 frame, median and 90th-percentile latency of the network alone.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from stent_instantiation.train.export import export_onnx
from stent_instantiation.train.models import (
    FastMarkerUNet,
    FastUNetConfig,
    StandardUNet,
    count_parameters,
)

#: The shipped configuration (two input channels, marker + density outputs, 5 levels).
SHIPPED = FastUNetConfig(widths=(16, 24, 32, 48, 64), in_channels=2, out_channels=2)
#: The first shipped configuration (4 levels); the variants below change one thing of it.
FOUR_LEVELS = FastUNetConfig(in_channels=2, out_channels=2)

#: The candidates measured: name -> configuration (None: the standard U-Net).
CANDIDATES: dict[str, FastUNetConfig | None] = {
    "standard U-Net 16-32-64-128": None,
    "fast (shipped): s2d, separable, 16-24-32-48-64 (5 levels), 1 block": SHIPPED,
    "fast, 4 levels 16-24-32-48 (shipped before)": FOUR_LEVELS,
    "fast 4 levels, 1 output (no density head)": replace(FOUR_LEVELS, out_channels=1),
    "fast 4 levels, 1 input channel (no contrast channel)": replace(FOUR_LEVELS, in_channels=1),
    "fast 4 levels, 2 blocks per level": replace(FOUR_LEVELS, blocks_per_level=2),
    "fast 4 levels, strided-conv stem": replace(FOUR_LEVELS, stem="strided"),
    "fast 4 levels, plain 3x3 convs": replace(FOUR_LEVELS, block="plain"),
    "fast 4 levels, additive skips": replace(FOUR_LEVELS, merge="add"),
    "fast, 3 levels 16-24-32": replace(FOUR_LEVELS, widths=(16, 24, 32)),
    "fast, wider 24-32-48-64": replace(FOUR_LEVELS, widths=(24, 32, 48, 64)),
    "fast, 32-32-48-64, 2 blocks": replace(
        FOUR_LEVELS, widths=(32, 32, 48, 64), blocks_per_level=2
    ),
    "fast 4 levels, full-resolution refinement (8 ch)": replace(FOUR_LEVELS, refine=8),
}


def multiply_adds(model: nn.Module, size: int = 512, in_channels: int = 2) -> int:
    """Multiply-adds of the convolutions for one ``size x size`` frame (hooks, one pass)."""
    total = 0

    def hook(mod: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal total
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
            total += int(out.numel()) * k
        elif isinstance(mod, nn.ConvTranspose2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.out_channels // mod.groups
            total += int(inp[0].numel()) * k

    handles = [m.register_forward_hook(hook) for m in model.modules()]
    with torch.no_grad():
        model(torch.zeros(1, in_channels, size, size))
    for h in handles:
        h.remove()
    return total


def time_onnx(
    path: Path, size: int, repeats: int, threads: int, in_channels: int = 2
) -> np.ndarray:
    """Per-run latency (ms) of an ONNX marker model on a random ``size x size`` input."""
    from stent_instantiation.detect import make_session

    session = make_session(path, intra_op_threads=threads)
    x = np.random.default_rng(0).normal(size=(1, in_channels, size, size)).astype(np.float32)
    for _ in range(5):
        session.run(None, {"image": x})
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        session.run(None, {"image": x})
        times.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(times)


def main() -> None:
    """Command line: print the latency table (``--repeats``, ``--threads``, ``--size``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--only", default="", help="substring of the candidate names to run")
    args = parser.parse_args()
    torch.manual_seed(0)
    print("| network | parameters | GMAC / frame | p50 (ms) | p90 (ms) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg in CANDIDATES.items():
            if args.only and args.only not in name:
                continue
            net = StandardUNet(in_channels=2) if cfg is None else FastMarkerUNet(cfg)
            net.eval()
            c = net.in_channels
            path = export_onnx(net, Path(tmp) / "m.onnx", stride=net.stride)
            t = time_onnx(path, args.size, args.repeats, args.threads, c)
            macs = multiply_adds(net, args.size, c) / 1e9
            print(
                f"| {name} | {count_parameters(net):,} | {macs:.3f} "
                f"| {np.median(t):.1f} | {np.percentile(t, 90):.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
