"""Reading fluoroscopy frames from image files (PNG, TIFF) into arrays.

What ``stent-instantiation detect IMAGE`` accepts (DESIGN.md, "Contracts"): an 8/16-bit
single-channel PNG or TIFF, as the simulator writes it, or a float TIFF. The pixel values
are returned as stored (no scaling); the detector normalises them.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stent_instantiation.errors import DetectionError


def read_image(path: str | Path) -> np.ndarray:
    """A single-channel 8/16-bit (or float TIFF) image file as an ``(H, W)`` array.

    The dtype is the file's (``uint8``, ``uint16``, ``float32``); a ``(H, W, 1)`` image
    is squeezed.

    Raises:
        DetectionError: the file cannot be read or is not single-channel.
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DetectionError(f"cannot read image {path}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise DetectionError(
            f"image {path} must be single-channel, got shape {img.shape} (convert it to grey)"
        )
    return img
