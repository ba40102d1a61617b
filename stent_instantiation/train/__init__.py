"""Training of the marker segmentation network (PyTorch; the only layer that imports torch).

Owns the network definitions, the training data, losses, the two-step training command,
the choice of thresholds, ONNX export and shipping of the model:

- :mod:`.models`: the fast marker U-Net and the standard U-Net it is compared with;
- :mod:`.data`: simulated training frames, rendered on the fly into a per-epoch cache,
  with the paper's augmentation;
- :mod:`.losses`: the paper's weighted cross-entropy and focal loss;
- :mod:`.thresholds`: the mask / detection thresholds chosen on validation frames;
- :mod:`.export`: ONNX export of a trained network for :mod:`stent_instantiation.detect`;
- :mod:`.onnx_metadata`: the model file's metadata entries (no torch);
- :mod:`.train_unet`: the two-step training (``python -m
  stent_instantiation.train.train_unet``; its options: :mod:`.train_cli`);
- :mod:`.candidates`: the second-stage candidate check fitted on simulated hard negatives
  (numpy / scipy; ``python -m stent_instantiation.train.candidates``);
- :mod:`.ship`: the trained models copied into the package, evaluated, with their card;
- :mod:`.calibrate`: thresholds re-chosen for an exported model
  (``python -m stent_instantiation.train.calibrate``);
- :mod:`.arch_bench`: onnxruntime latency of the architecture choices
  (``python -m stent_instantiation.train.arch_bench``).

May import: every core package (``detect``, ``geometry``, ``io``, ``sim``, ``evaluation``
for the held-out test), ``progress``, torch, onnx, numpy, OpenCV. Never imports ROS.
Inference never imports this package: it runs the exported ONNX model with onnxruntime.

The names below are loaded on first use (PEP 562), so that importing one torch-free
module (``onnx_metadata``) does not import torch. The commands' functions (``ship``,
``calibrate``) are reached through their modules, which share their names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported lazily).
_EXPORTS = {
    "AugmentOptions": "stent_instantiation.train.data",
    "FrameCache": "stent_instantiation.train.data",
    "FrameConditions": "stent_instantiation.train.data",
    "FrameSource": "stent_instantiation.train.data",
    "SampleFrame": "stent_instantiation.train.data",
    "render_frames": "stent_instantiation.train.data",
    "FastMarkerUNet": "stent_instantiation.train.models",
    "FastUNetConfig": "stent_instantiation.train.models",
    "ModelSpec": "stent_instantiation.train.models",
    "StandardUNet": "stent_instantiation.train.models",
    "count_parameters": "stent_instantiation.train.models",
    "density_loss": "stent_instantiation.train.losses",
    "focal_loss": "stent_instantiation.train.losses",
    "pixel_weights": "stent_instantiation.train.losses",
    "weighted_ce": "stent_instantiation.train.losses",
    "select_thresholds": "stent_instantiation.train.thresholds",
    "export_onnx": "stent_instantiation.train.export",
    "set_metadata": "stent_instantiation.train.onnx_metadata",
    "TrainConfig": "stent_instantiation.train.train_unet",
    "load_checkpoint": "stent_instantiation.train.train_unet",
    "train": "stent_instantiation.train.train_unet",
    "train_step": "stent_instantiation.train.train_unet",
}

__all__ = [
    "AugmentOptions",
    "FastMarkerUNet",
    "FastUNetConfig",
    "FrameCache",
    "FrameConditions",
    "FrameSource",
    "ModelSpec",
    "SampleFrame",
    "StandardUNet",
    "TrainConfig",
    "count_parameters",
    "density_loss",
    "export_onnx",
    "focal_loss",
    "load_checkpoint",
    "pixel_weights",
    "render_frames",
    "select_thresholds",
    "set_metadata",
    "train",
    "train_step",
    "weighted_ce",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.train.data import (
        AugmentOptions,
        FrameCache,
        FrameConditions,
        FrameSource,
        SampleFrame,
        render_frames,
    )
    from stent_instantiation.train.export import export_onnx
    from stent_instantiation.train.losses import (
        density_loss,
        focal_loss,
        pixel_weights,
        weighted_ce,
    )
    from stent_instantiation.train.models import (
        FastMarkerUNet,
        FastUNetConfig,
        ModelSpec,
        StandardUNet,
        count_parameters,
    )
    from stent_instantiation.train.onnx_metadata import set_metadata
    from stent_instantiation.train.thresholds import select_thresholds
    from stent_instantiation.train.train_unet import TrainConfig, load_checkpoint, train, train_step

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
