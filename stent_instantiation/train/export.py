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
    (markers per pixel).
    """

    def __init__(self, net: nn.Module, density: bool) -> None:
        super().__init__()
        self.net = net
        self.density = density

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``(B, 1, H, W)`` -> probability ``(B, 1, H, W)`` [, density ``(B, 1, H, W)``]."""
        y = self.net(x)
        prob = torch.sigmoid(y[:, :1])
        if not self.density:
            return prob
        return prob, torch.relu(y[:, 1:2]) * (1.0 / DENSITY_SCALE)


def export_onnx(
    net: nn.Module,
    path: str | Path,
    stride: int,
    threshold: float = 0.5,
    metadata: Mapping[str, Any] | None = None,
    example_size: int = 256,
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
    model = ProbabilityHead(net, density).eval().cpu()
    x = torch.zeros(1, in_channels, example_size, example_size)
    outputs = ["probability", "density"] if density else ["probability"]
    axes = {name: {2: "height", 3: "width"} for name in ["image", *outputs]}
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
    for key, value in (metadata or {}).items():
        meta[str(key)] = value if isinstance(value, str) else json.dumps(value)
    set_metadata(proto, meta, keep=False)
    onnx.checker.check_model(proto)
    path.write_bytes(proto.SerializeToString())
    return path
