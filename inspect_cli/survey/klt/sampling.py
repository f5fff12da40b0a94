"""Image pyramids and batched bilinear sampling of many patches (one ``cv2.remap`` call).

Pixel convention: pixel (0, 0) is the centre of the top-left pixel; pyramid level ``l`` maps a
level-0 position ``x`` to ``(x + 0.5) / 2**l - 0.5``.
"""

from __future__ import annotations

import cv2
import numpy as np

REMAP_MAX_ROWS = 32000
"""cv2.remap refuses maps with 32,767 rows or more; batched maps are folded below this."""


def pyramid(img: np.ndarray, levels: int) -> list[np.ndarray]:
    """Gaussian pyramid of float32 images, level 0 = the image."""
    out = [np.asarray(img, dtype=np.float32)]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at arrays ``x, y`` of any shape (one ``cv2.remap`` call).

    Outside the image the value is NaN. A 2D map of fewer than 32,767 rows (e.g. one row per patch)
    is passed as it is; anything else is folded into rows of 4,096 (below remap's row limit).
    """
    shape = x.shape
    if x.ndim == 2 and x.shape[0] < REMAP_MAX_ROWS and x.shape[0] > 0:
        mx = np.ascontiguousarray(x, dtype=np.float32)
        my = np.ascontiguousarray(y, dtype=np.float32)
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    n = x.size
    width = max(4096, int(np.ceil(n / REMAP_MAX_ROWS)))
    rows = max(1, int(np.ceil(n / width)))
    mx = np.full(rows * width, -10.0, np.float32)
    my = np.full(rows * width, -10.0, np.float32)
    mx[:n] = x.ravel()
    my[:n] = y.ravel()
    mx = mx.reshape(rows, width)
    my = my.reshape(rows, width)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.ravel()[:n].reshape(shape)


def to_level(uv: np.ndarray, level: int) -> np.ndarray:
    s = 2.0**level
    return (uv + 0.5) / s - 0.5
