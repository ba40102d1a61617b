"""ONNX export of a marker network for :class:`stent_instantiation.detect.MarkerDetector`.

The exported graph takes ``image``: ``(1, C, H, W)`` float32, the network input
(:func:`stent_instantiation.detect.network_input`; ``C`` is the metadata
``input_channels``), ``H, W`` any multiples of the network stride, and returns
``probability``: ``(1, 1, H, W)`` float32, the per-pixel marker probability (the sigmoid
is inside the graph), and, for a network with the second head, ``density``:
``(1, 1, H, W)`` float32, markers per pixel (it sums to the number of markers over a
marker's pixels). The model's metadata (``metadata_props``) carries what the detector
needs to use it the way it was trained: ``stride``, ``threshold``, ``normalization``,
``input_channels`` and a free-text ``description`` (training adds
``detection_threshold``, ``count_by``, ``loss``, ``seed`` and ``network``).
"""

from __future__ import annotations

import io
import json
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from stent_instantiation.detect import NORMALIZATION_ID
from stent_instantiation.train.losses import DENSITY_SCALE
from stent_instantiation.train.onnx_metadata import set_metadata

#: Version of the exported model's interface (inputs, outputs, metadata keys).
ONNX_INTERFACE_VERSION = 1
#: ONNX opset of the export.
OPSET = 17


class ProbabilityHead(nn.Module):
    """``net`` with its outputs made usable, for export.

    A sigmoid on channel 0 (marker probability) and, when ``density`` is true, channel 1
    rectified and divided by :data:`~stent_instantiation.train.losses.DENSITY_SCALE`
    (markers per pixel); with ``shapes = K > 0`` (the shapes network, a
    :class:`~stent_instantiation.train.models.FastMarkerUNet` without ``refine``), the
    shape logits as the head gives them before its pixel shuffle, ``shape_logits_s2d``
    ``(B, 4 K, H / 2, W / 2)`` (channel ``4 k + 2 i + j`` at ``(h, w)``: shape ``k`` at
    pixel ``(2 h + i, 2 w + j)``). The detector reads them on the marker pixels only and
    takes the softmax there: a full-resolution shape map, and above all a full-frame
    softmax over the channel axis, cost onnxruntime a large part of the whole network's
    time (``docs/detection.md``).
    """

    def __init__(self, net: nn.Module, density: bool, shapes: int = 0) -> None:
        super().__init__()
        self.net = net
        self.density = density
        self.shapes = int(shapes)
        if self.shapes:
            # The head split into the plain model's head (marker, density) and the shape
            # head: the same weights, no slicing of a 4 (2 + K)-channel map.
            head = net.head
            self.main_head = nn.Conv2d(head.in_channels, 8, 1)
            self.shape_head = nn.Conv2d(head.in_channels, 4 * self.shapes, 1)
            with torch.no_grad():
                self.main_head.weight.copy_(head.weight[:8])
                self.main_head.bias.copy_(head.bias[:8])
                self.shape_head.weight.copy_(head.weight[8 : 8 + 4 * self.shapes])
                self.shape_head.bias.copy_(head.bias[8 : 8 + 4 * self.shapes])

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        """``(B, 1, H, W)`` -> probability [, density [, shape_logits_s2d]].

        Probability and density are ``(B, 1, H, W)``; shape_logits_s2d
        ``(B, 4 K, H / 2, W / 2)``.
        """
        if self.shapes:
            f = self.net.features(x)
            main = self.net.shuffle(self.main_head(f))
            prob = torch.sigmoid(main[:, :1])
            density = torch.relu(main[:, 1:2]) * (1.0 / DENSITY_SCALE)
            return prob, density, self.shape_head(f)
        y = self.net(x)
        prob = torch.sigmoid(y[:, :1])
        if not self.density:
            return prob
        density = torch.relu(y[:, 1:2]) * (1.0 / DENSITY_SCALE)
        return prob, density


def export_onnx(
    net: nn.Module,
    path: str | Path,
    stride: int,
    threshold: float = 0.5,
    metadata: Mapping[str, Any] | None = None,
    example_size: int = 256,
    shape_names: tuple[str, ...] = (),
) -> Path:
    """Write ``net`` (in eval mode, on the CPU) as an ONNX model with dynamic H and W.

    Args:
        net: the network (logits out).
        path: output ``.onnx`` file.
        stride: the network stride (input sizes must be multiples of it), stored in the
            metadata.
        threshold: probability threshold for the marker mask, stored in the metadata.
        metadata: further string-able metadata (JSON-encoded when not a string).
        example_size: side of the example input used for tracing (px, multiple of stride).
        shape_names: the shape classes of a shapes network (its channels ``2 ..``), in
            class order; adds the output ``shape_logits_s2d`` ``(1, 4 K, H / 2, W / 2)``
            and the metadata ``shape_names`` (JSON list). Empty: a plain network.

    Returns:
        The path written.
    """
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    net = net.eval().cpu()
    in_channels = int(getattr(net, "in_channels", 1))
    with torch.no_grad():
        out_channels = int(net(torch.zeros(1, in_channels, example_size, example_size)).shape[1])
    density = out_channels >= 2
    k = len(shape_names)
    if k and out_channels != 2 + k:
        raise ValueError(
            f"shape_names has {k} shapes, so the network needs 2 + {k} output channels, "
            f"got {out_channels}"
        )
    if k and (not hasattr(net, "pre_shuffle") or getattr(net, "refine", None) is not None):
        raise ValueError("a shapes network must be a FastMarkerUNet without refine")
    model = ProbabilityHead(net, density, k).eval().cpu()
    x = torch.zeros(1, in_channels, example_size, example_size)
    outputs = ["probability", "density"] if density else ["probability"]
    if k:
        outputs.append("shape_logits_s2d")
    axes = {name: {2: "height", 3: "width"} for name in ["image", *outputs]}
    if k:
        axes["shape_logits_s2d"] = {2: "half_height", 3: "half_width"}
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (x,),
            buf,
            input_names=["image"],
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    proto = onnx.load_from_string(buf.getvalue())
    meta = {
        "interface_version": str(ONNX_INTERFACE_VERSION),
        "stride": str(int(stride)),
        "threshold": f"{float(threshold):.6g}",
        "normalization": NORMALIZATION_ID,
        "input_channels": str(in_channels),
    }
    if k:
        meta["shape_names"] = json.dumps(list(shape_names))
    for key, value in (metadata or {}).items():
        meta[str(key)] = value if isinstance(value, str) else json.dumps(value)
    set_metadata(proto, meta, keep=False)
    onnx.checker.check_model(proto)
    path.write_bytes(proto.SerializeToString())
    return path
