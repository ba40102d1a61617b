"""Warm start of a marker network from an exported ONNX model (the shipped one).

The shapes network (``train_unet --shapes --init-from models/marker_unet.onnx``) starts
from the shipped model's weights: the same backbone, its marker and density logits, and
new shape logits. The ONNX export folds every batch norm into the convolution before it
(weights scaled, a bias added), so the weights cannot be loaded by name; they are loaded
by position instead: the ONNX graph's ``Conv`` nodes are in the order the network's
``Conv2d`` modules run (a forward pass with hooks gives that order), every shape is
checked, each folded bias goes into the batch norm after its convolution, and that batch
norm becomes the identity (scale 1, mean 0, variance ``1 - eps``). The network then
computes exactly what the ONNX model computes (checked in the tests to 1e-6) **as long as
its batch norms stay in eval mode**: :func:`warm_start` marks the network
(``frozen_batch_norm``) and :func:`~stent_instantiation.train.train_unet.train_step` keeps
them in eval mode while training it (fine-tuning without batch statistics).

The head's first ``4 * c`` output channels (``c`` the ONNX model's output channels before
the pixel shuffle: marker and density) are loaded; further channels (the shape logits)
keep their random initialisation.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch
from torch import nn

#: Attribute set on a warm-started network: keep its batch norms in eval mode.
FROZEN_BN_ATTR = "frozen_batch_norm"


def _convs_in_run_order(net: nn.Module, in_channels: int, stride: int) -> list[nn.Conv2d]:
    """The network's ``Conv2d`` modules in the order a forward pass runs them."""
    order: list[nn.Conv2d] = []
    hooks = [
        m.register_forward_hook(lambda mod, _i, _o: order.append(mod))
        for m in net.modules()
        if isinstance(m, nn.Conv2d)
    ]
    try:
        with torch.no_grad():
            was_training = net.training
            net.eval()
            net(torch.zeros(1, in_channels, 2 * stride, 2 * stride))
            net.train(was_training)
    finally:
        for h in hooks:
            h.remove()
    return order


def _batch_norm_after(net: nn.Module) -> dict[nn.Conv2d, nn.BatchNorm2d]:
    """Each convolution followed by a batch norm in its ``nn.Sequential``."""
    out: dict[nn.Conv2d, nn.BatchNorm2d] = {}
    for m in net.modules():
        if isinstance(m, nn.Sequential):
            kids = list(m.children())
            for a, b in itertools.pairwise(kids):
                if isinstance(a, nn.Conv2d) and isinstance(b, nn.BatchNorm2d):
                    out[a] = b
    return out


def warm_start(net: nn.Module, onnx_path: str | Path) -> nn.Module:
    """Load the folded weights of the ONNX model at ``onnx_path`` into ``net``.

    Args:
        net: a freshly built network of the ONNX model's architecture (its metadata
            ``network``), possibly with more output channels.
        onnx_path: an ONNX model exported by :func:`~stent_instantiation.train.export.
            export_onnx`.

    Returns:
        ``net`` (modified in place), marked to keep its batch norms in eval mode.

    Raises:
        ValueError: the model's convolutions do not match the network's (count, order,
            shapes).
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(onnx_path))
    init = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    nodes = [n for n in model.graph.node if n.op_type == "Conv"]
    stride = int(getattr(net, "stride", 32))
    convs = _convs_in_run_order(net, int(getattr(net, "in_channels", 1)), stride)
    if len(nodes) != len(convs):
        raise ValueError(
            f"{onnx_path}: {len(nodes)} convolutions, the network has {len(convs)}; "
            "build the network with the model's metadata 'network'"
        )
    bn_of = _batch_norm_after(net)
    with torch.no_grad():
        for k, (node, conv) in enumerate(zip(nodes, convs, strict=True)):
            w = np.array(init[node.input[1]], dtype=np.float32)
            b = np.array(init[node.input[2]], dtype=np.float32) if len(node.input) > 2 else None
            last = k == len(convs) - 1
            target = tuple(conv.weight.shape)
            if w.shape != target and not (
                last and w.shape[1:] == target[1:] and w.shape[0] < target[0]
            ):
                raise ValueError(
                    f"{onnx_path}: convolution {k} has weights {w.shape}, the network's {target}"
                )
            n_out = w.shape[0]
            conv.weight[:n_out].copy_(torch.from_numpy(w))
            if conv in bn_of:
                bn = bn_of[conv]
                bn.weight.fill_(1.0)
                bn.bias.copy_(torch.from_numpy(b) if b is not None else torch.zeros(n_out))
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
            elif conv.bias is not None and b is not None:
                conv.bias[:n_out].copy_(torch.from_numpy(b))
    setattr(net, FROZEN_BN_ATTR, True)
    return net


def keep_frozen_batch_norm(net: nn.Module) -> None:
    """Put a warm-started network's batch norms back in eval mode (after ``net.train()``)."""
    if getattr(net, FROZEN_BN_ATTR, False):
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()
