"""FAST corners spread over the image by grid bucketing, and which pixels lie inside an image.

Bucketing keeps the highest-scoring few corners per cell, so the pose step sees the whole image rather
than the most textured corner of it.
"""

from __future__ import annotations

import operator

import cv2
import numpy as np

from ...camera import Camera


def detect_fast(
    img: np.ndarray,
    n_max: int = 500,
    grid: tuple[int, int] = (8, 12),
    threshold: int = 10,
    border_px: int = 12,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """FAST corners spread over the image by grid bucketing.

    Parameters
    ----------
    img : (H, W) uint8 image.
    n_max : total number of corners wanted; each of the ``grid`` cells keeps its best ``n_max / cells``.
    grid : rows and columns of the bucketing grid.
    threshold : FAST intensity threshold (grey levels).
    border_px : corners closer than this to the image edge are dropped (the patch must fit).
    mask : optional (H, W) bool, corners only where True.

    Returns
    -------
    uv_px : (N, 2) float64 corner positions, best first within each cell.
    score : (N,) FAST response.
    """
    fast = cv2.FastFeatureDetector_create(threshold=int(threshold), nonmaxSuppression=True)
    kps = fast.detect(img, None)
    if not kps:
        return np.zeros((0, 2)), np.zeros(0)
    # ~5,000 corners per image: OpenCV's converter and a C-level map instead of list comprehensions
    # (5 ms per image)
    uv = cv2.KeyPoint_convert(kps).astype(np.float64)
    score = np.fromiter(map(operator.attrgetter("response"), kps), np.float64, len(kps))
    h, w = img.shape[:2]
    keep = (
        (uv[:, 0] >= border_px)
        & (uv[:, 0] < w - border_px)
        & (uv[:, 1] >= border_px)
        & (uv[:, 1] < h - border_px)
    )
    if mask is not None:
        ui = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
        keep &= mask[vi, ui]
    uv, score = uv[keep], score[keep]
    return bucket(uv, score, (w, h), n_max, grid)


def bucket(
    uv: np.ndarray, score: np.ndarray, size: tuple[int, int], n_max: int, grid: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Keep the best ``n_max / cells`` points of each grid cell (vectorised rank within cell)."""
    if uv.shape[0] == 0:
        return uv, score
    w, h = size
    rows, cols = grid
    cell = np.minimum((uv[:, 1] * rows / h).astype(int), rows - 1) * cols + np.minimum(
        (uv[:, 0] * cols / w).astype(int), cols - 1
    )
    order = np.lexsort((-score, cell))
    cs = cell[order]
    first = np.searchsorted(cs, cs, side="left")
    rank = np.arange(cs.size) - first
    quota = max(1, int(np.ceil(n_max / (rows * cols))))
    sel = order[rank < quota]
    sel = sel[np.argsort(-score[sel], kind="stable")][:n_max]
    return uv[sel], score[sel]


# --------------------------------------------------------------------------------------------
# Pyramids and batched sampling


def in_image(cam: Camera, uv: np.ndarray, margin_px: float) -> np.ndarray:
    return (
        (uv[:, 0] >= margin_px)
        & (uv[:, 0] <= cam.width - 1 - margin_px)
        & (uv[:, 1] >= margin_px)
        & (uv[:, 1] <= cam.height - 1 - margin_px)
    )
