"""Marker segmentation networks: a U-Net built for CPU speed, and the standard U-Net.

All networks map the network input ``(B, C, H, W)`` float32 (``C`` = 1: the normalised
image; 2: plus its local contrast, :func:`stent_instantiation.detect.network_input`) to
per-pixel logits ``(B, out_channels, H, W)`` (marker, and optionally marker density);
``H`` and ``W`` must be multiples of :attr:`stride` (the detector pads to that).

:class:`FastMarkerUNet` keeps the U-Net shape (encoder, decoder, skip connections) but
spends almost nothing at full resolution: a space-to-depth stem folds each 2 x 2 pixel
block into 4 channels (no information is lost, unlike a pooling stem), every level
works at 1/2 resolution or coarser with depthwise-separable convolutions, and a
pixel-shuffle head turns 4 logits per 1/2-resolution position back into one logit per
pixel. The measured effect of each choice is in ``docs/detection.md``
(:mod:`stent_instantiation.train.arch_bench`).

:class:`StandardUNet` is the reference it is timed against: 4 levels, 16-32-64-128
channels, two 3 x 3 convolutions + batch norm + ReLU per level, max pooling, transposed
convolutions, all at full resolution (Ronneberger et al. 2015, as in the paper's Fig. 4
with fewer channels).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn
from torch.nn import functional


def _conv_bn_relu(
    c_in: int, c_out: int, k: int = 3, stride: int = 1, groups: int = 1
) -> nn.Sequential:
    """``k x k`` convolution (zero padding), batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, groups=groups, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class SeparableBlock(nn.Module):
    """Depthwise 3 x 3 (optionally strided) + BN + ReLU, then pointwise 1 x 1 + BN + ReLU.

    ``(B, c_in, H, W) -> (B, c_out, H / stride, W / stride)``.
    """

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.depthwise = _conv_bn_relu(c_in, c_in, 3, stride=stride, groups=c_in)
        self.pointwise = _conv_bn_relu(c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the block."""
        return self.pointwise(self.depthwise(x))


class PlainBlock(nn.Module):
    """A full 3 x 3 convolution + BN + ReLU (``(B, c_in, H, W) -> (B, c_out, H/s, W/s)``)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = _conv_bn_relu(c_in, c_out, 3, stride=stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the block."""
        return self.conv(x)


@dataclass(frozen=True)
class FastUNetConfig:
    """Architecture of :class:`FastMarkerUNet`.

    Attributes:
        widths: channels per level; level 0 is at 1/2 resolution (after the stem), level
            ``k`` at ``1 / 2**(k + 1)``.
        stem: ``"s2d"`` (2 x 2 space-to-depth, then a 3 x 3 conv on 4 channels) or
            ``"strided"`` (a 3 x 3 stride-2 conv on the full-resolution image).
        block: ``"separable"`` (depthwise-separable) or ``"plain"`` (full 3 x 3 conv)
            inside the levels.
        blocks_per_level: blocks after each down-sampling and after each merge.
        merge: ``"concat"`` (U-Net skip: concatenate, then a 1 x 1 conv) or ``"add"``.
        out_channels: output logits per pixel (1: marker vs background).
        in_channels: input channels (1: the normalised image; 2: plus its local
            contrast, :func:`stent_instantiation.detect.network_input`).
        refine: 0: the pixel-shuffle head gives the logits directly; ``n > 0``: it gives
            4 feature channels per pixel, which are concatenated with the input image and
            refined at full resolution by a 3 x 3 convolution with ``n`` channels (+ BN,
            ReLU) and a 1 x 1 convolution to the logits (sharper marker edges).
    """

    widths: tuple[int, ...] = (16, 24, 32, 48)
    stem: str = "s2d"
    block: str = "separable"
    blocks_per_level: int = 1
    merge: str = "concat"
    out_channels: int = 1
    refine: int = 0
    in_channels: int = 1

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (for checkpoints and the model card)."""
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FastUNetConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        return cls(**d)


class FastMarkerUNet(nn.Module):
    """U-Net for marker segmentation designed for onnxruntime on 2 CPU cores.

    ``(B, 1, H, W)`` normalised image -> ``(B, out_channels, H, W)`` logits, with
    ``H, W`` multiples of :attr:`stride` = ``2 ** len(widths)``.
    """

    def __init__(self, config: FastUNetConfig | None = None) -> None:
        super().__init__()
        cfg = config or FastUNetConfig()
        if cfg.stem not in ("s2d", "strided"):
            raise ValueError(f"stem must be 's2d' or 'strided', got {cfg.stem!r}")
        if cfg.block not in ("separable", "plain"):
            raise ValueError(f"block must be 'separable' or 'plain', got {cfg.block!r}")
        if cfg.merge not in ("concat", "add"):
            raise ValueError(f"merge must be 'concat' or 'add', got {cfg.merge!r}")
        self.config = cfg
        block = SeparableBlock if cfg.block == "separable" else PlainBlock
        w = list(cfg.widths)
        if cfg.stem == "s2d":
            self.stem = nn.Sequential(
                nn.PixelUnshuffle(2), _conv_bn_relu(4 * cfg.in_channels, w[0], 3)
            )
        else:
            self.stem = _conv_bn_relu(cfg.in_channels, w[0], 3, stride=2)
        self.enc0 = nn.Sequential(*[block(w[0], w[0]) for _ in range(cfg.blocks_per_level)])
        self.down = nn.ModuleList()
        for k in range(1, len(w)):
            layers: list[nn.Module] = [block(w[k - 1], w[k], stride=2)]
            layers += [block(w[k], w[k]) for _ in range(cfg.blocks_per_level - 1)]
            self.down.append(nn.Sequential(*layers))
        self.reduce = nn.ModuleList()
        self.up = nn.ModuleList()
        for k in range(len(w) - 1, 0, -1):
            if cfg.merge == "concat":
                self.reduce.append(_conv_bn_relu(w[k] + w[k - 1], w[k - 1], 1))
            else:
                self.reduce.append(_conv_bn_relu(w[k], w[k - 1], 1))
            self.up.append(
                nn.Sequential(*[block(w[k - 1], w[k - 1]) for _ in range(cfg.blocks_per_level)])
            )
        self.shuffle = nn.PixelShuffle(2)
        if cfg.refine > 0:
            self.head = nn.Conv2d(w[0], 4 * 4, 1)
            self.refine = nn.Sequential(
                _conv_bn_relu(4 + cfg.in_channels, cfg.refine, 3),
                nn.Conv2d(cfg.refine, cfg.out_channels, 1),
            )
        else:
            self.head = nn.Conv2d(w[0], 4 * cfg.out_channels, 1)
            self.refine = None

    @property
    def stride(self) -> int:
        """Input sizes must be multiples of this (px)."""
        return 2 ** len(self.config.widths)

    @property
    def in_channels(self) -> int:
        """Input channels."""
        return self.config.in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 1, H, W)`` -> ``(B, out_channels, H, W)`` logits."""
        y = self.shuffle(self.pre_shuffle(x))
        if self.refine is not None:
            y = self.refine(torch.cat([y, x], dim=1))
        return y

    def pre_shuffle(self, x: torch.Tensor) -> torch.Tensor:
        """The head's output before the pixel shuffle: ``(B, 4 C, H / 2, W / 2)``.

        Channel ``4 c + 2 i + j`` at ``(h, w)`` is output channel ``c`` at pixel
        ``(2 h + i, 2 w + j)`` (``C`` = ``out_channels``, or 4 feature channels with
        ``refine``). The shapes network's export keeps its shape channels in this layout.
        """
        return self.head(self.features(x))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The decoder's last features ``(B, widths[0], H / 2, W / 2)``, the head's input."""
        skips = [self.enc0(self.stem(x))]
        for down in self.down:
            skips.append(down(skips[-1]))
        y = skips.pop()
        for reduce, up in zip(self.reduce, self.up, strict=True):
            skip = skips.pop()
            y = functional.interpolate(y, scale_factor=2.0, mode="nearest")
            if self.config.merge == "concat":
                y = reduce(torch.cat([y, skip], dim=1))
            else:
                y = reduce(y) + skip
            y = up(y)
        return y


class StandardUNet(nn.Module):
    """The standard U-Net reference: ``(B, 1, H, W)`` -> ``(B, out_channels, H, W)`` logits.

    ``len(widths)`` levels (default 4: 16-32-64-128 channels), two 3 x 3 conv + BN + ReLU
    per level at every resolution, 2 x 2 max pooling down, 2 x 2 transposed convolution
    up, concatenated skips. ``H, W`` multiples of ``2 ** (len(widths) - 1)``.
    """

    def __init__(
        self, widths: Sequence[int] = (16, 32, 64, 128), out_channels: int = 1, in_channels: int = 1
    ) -> None:
        super().__init__()
        w = list(widths)
        self.widths = tuple(w)
        self.in_channels = in_channels
        self.enc = nn.ModuleList()
        c = in_channels
        for wk in w:
            self.enc.append(nn.Sequential(_conv_bn_relu(c, wk), _conv_bn_relu(wk, wk)))
            c = wk
        self.upconv = nn.ModuleList()
        self.dec = nn.ModuleList()
        for k in range(len(w) - 1, 0, -1):
            self.upconv.append(nn.ConvTranspose2d(w[k], w[k - 1], 2, stride=2))
            self.dec.append(
                nn.Sequential(
                    _conv_bn_relu(2 * w[k - 1], w[k - 1]), _conv_bn_relu(w[k - 1], w[k - 1])
                )
            )
        self.head = nn.Conv2d(w[0], out_channels, 1)

    @property
    def stride(self) -> int:
        """Input sizes must be multiples of this (px)."""
        return 2 ** (len(self.widths) - 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 1, H, W)`` -> logits."""
        skips = []
        for k, enc in enumerate(self.enc):
            x = enc(x if k == 0 else functional.max_pool2d(x, 2))
            skips.append(x)
        y = skips.pop()
        for upconv, dec in zip(self.upconv, self.dec, strict=True):
            y = dec(torch.cat([upconv(y), skips.pop()], dim=1))
        return self.head(y)


@dataclass
class ModelSpec:
    """What is needed to rebuild a network from a checkpoint.

    Attributes:
        kind: ``"fast"`` or ``"standard"``.
        config: :class:`FastUNetConfig` as a dict (``"fast"``) or ``{"widths": [...]}``.
    """

    kind: str = "fast"
    config: dict[str, Any] = field(default_factory=lambda: FastUNetConfig().to_dict())

    def build(self) -> nn.Module:
        """A freshly initialised network of this spec."""
        if self.kind == "fast":
            return FastMarkerUNet(FastUNetConfig.from_dict(self.config))
        if self.kind == "standard":
            return StandardUNet(**self.config)
        raise ValueError(f"unknown model kind {self.kind!r} (expected 'fast' or 'standard')")


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
