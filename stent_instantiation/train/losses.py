"""The paper's losses for binary marker segmentation (§II-D, Eq. 4-6), on logits.

With ``p`` the predicted marker probability and ``y`` the label (1 marker, 0
background), ``p_t = p`` where ``y = 1`` and ``1 - p`` elsewhere:

- weighted cross-entropy ("Weighted U-Net"): ``-w_y log(p_t)``;
- focal loss ("Focal U-Net"): ``-w_y (1 - p_t)^γ log(p_t)``,

with ``w_y`` = 30 for markers and 1 for background and ``γ`` = 2, as in the paper. Both
are averaged over all pixels. A single logit with a sigmoid is the two-class softmax of
the paper (``softmax([0, z]) = sigmoid(z)``). The density head's loss is a mean squared
error on the density scaled to a unit peak (:data:`DENSITY_SCALE`). The shapes network's
shape head (``K`` logits per pixel, one per marker shape) is trained with the mean
cross-entropy of the per-pixel softmax over the shapes on the stent-marker pixels only
(:func:`shape_loss`).
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional

#: Paper weights and focusing parameter.
MARKER_WEIGHT = 30.0
BACKGROUND_WEIGHT = 1.0
GAMMA = 2.0
#: The density head is trained on ``density * DENSITY_SCALE`` (a unit-mass Gaussian of
#: σ = 1 px then peaks at 1); the export divides it back.
DENSITY_SCALE = 2.0 * math.pi


def _log_pt(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``log(p_t)`` computed stably from logits ``(B, H, W)`` and 0/1 targets."""
    return -functional.binary_cross_entropy_with_logits(logits, target, reduction="none")


def pixel_weights(
    labels: torch.Tensor,
    w_marker: float = MARKER_WEIGHT,
    w_background: float = BACKGROUND_WEIGHT,
    w_distractor: float = BACKGROUND_WEIGHT,
) -> torch.Tensor:
    """``w_y`` per pixel from labels ``(B, H, W)`` (0 background, 1 marker, 2 distractor).

    Distractor pixels are background for the target; ``w_distractor`` > 1 makes them hard
    negatives (the shipped model uses the marker weight, 30).
    """
    w = torch.full(labels.shape, w_background, dtype=torch.float32)
    w[labels == 1] = w_marker
    w[labels == 2] = w_distractor
    return w


def weighted_ce(
    logits: torch.Tensor,
    target: torch.Tensor,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean of ``-w_y log(p_t)``, the paper's weighted cross-entropy.

    ``logits``, ``target`` (0/1 float) and ``weight`` are ``(B, H, W)`` (``weight`` None:
    the paper's 30 / 1 from the target).
    """
    w = torch.where(target > 0.5, MARKER_WEIGHT, BACKGROUND_WEIGHT) if weight is None else weight
    return -(w * _log_pt(logits, target)).mean()


def focal_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    weight: torch.Tensor | None = None,
    gamma: float = GAMMA,
) -> torch.Tensor:
    """Mean of ``-w_y (1 - p_t)^γ log(p_t)``; arguments as :func:`weighted_ce`."""
    log_pt = _log_pt(logits, target)
    pt = log_pt.exp()
    w = torch.where(target > 0.5, MARKER_WEIGHT, BACKGROUND_WEIGHT) if weight is None else weight
    return -(w * (1.0 - pt).pow(gamma) * log_pt).mean()


def density_loss(pred: torch.Tensor, density: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the scaled density.

    ``pred`` is the head's raw output ``(B, H, W)`` (already on the scaled density),
    ``density`` the target in markers per pixel.
    """
    return functional.mse_loss(pred, density * DENSITY_SCALE)


def shape_loss(logits: torch.Tensor, shapes: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of the per-pixel shape softmax over the stent-marker pixels.

    Args:
        logits: ``(B, K, H, W)`` shape logits.
        shapes: ``(B, H, W)`` integer targets: ``1 + shape class`` on stent-marker pixels,
            0 elsewhere (ignored).

    Returns:
        The mean over the marker pixels (0 when the batch has none).
    """
    target = shapes.long() - 1
    if not bool((target >= 0).any()):
        return logits.sum() * 0.0
    return functional.cross_entropy(logits, target, ignore_index=-1)
