"""Training of the marker segmentation network (PyTorch; the only layer that imports torch).

- :mod:`.models`: the fast marker U-Net and the standard U-Net it is compared with;
- :mod:`.data`: simulated training frames, rendered on the fly into a per-epoch cache,
  with the paper's augmentation;
- :mod:`.losses`: the paper's weighted cross-entropy and focal loss;
- :mod:`.export`: ONNX export of a trained network for :mod:`stent_instantiation.detect.detector`;
- :mod:`.train_unet`: the two-step training command;
- :mod:`.arch_bench`: onnxruntime latency of the architecture choices.

Inference never imports this package: it runs the exported ONNX model with onnxruntime.
"""

from __future__ import annotations
