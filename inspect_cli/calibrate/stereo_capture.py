"""The stereo capture for c2c: the pair's images paired by name, and the board's corners in them.

The pair's cameras are named as the rig's stereo pair (default :data:`DEFAULT_PAIR`); their images are in
folders of those names, or files whose names start with them.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from ..progress import track
from ..rig import V1_STEREO
from .board import Board, detect_corners

log = logging.getLogger(__name__)

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
DEFAULT_PAIR = V1_STEREO
"""The stereo pair's camera names when no rig says otherwise (c2c without a rig, a version-1 rig)."""


def find_image_pairs(
    capture_dir: Path, cameras: tuple[str, str] = DEFAULT_PAIR
) -> tuple[dict[str, Path], dict[str, Path]]:
    """The two cameras' images keyed by a shared name (``cameras``: the pair, reference first).

    Either ``capture_dir/<ref>/*`` and ``capture_dir/<other>/*`` (same file names, or names that differ only
    by the camera's name), or one folder of ``<ref>*.ext`` / ``<other>*.ext`` files (the OpenCV sample's
    ``left01.jpg`` / ``right01.jpg``).
    """
    capture_dir = Path(capture_dir)
    a, b = cameras
    if not capture_dir.is_dir():
        raise InputDataError(f"capture folder not found: {capture_dir}")

    def images(d: Path) -> list[Path]:
        return sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXT and p.is_file())

    def key(p: Path, side: str) -> str:
        return re.sub(re.escape(side), "", p.name, count=1, flags=re.IGNORECASE)

    if (capture_dir / a).is_dir() and (capture_dir / b).is_dir():
        left = {key(p, a): p for p in images(capture_dir / a)}
        right = {key(p, b): p for p in images(capture_dir / b)}
    else:
        files = images(capture_dir)
        left = {key(p, a): p for p in files if p.name.lower().startswith(a.lower())}
        right = {key(p, b): p for p in files if p.name.lower().startswith(b.lower())}
    if not left and not right:
        raise InputDataError(
            f"{capture_dir}: no images (expected {a}/ and {b}/ folders, or {a}*.png / {b}*.png files)"
        )
    return left, right


def _read_gray(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputDataError(f"cannot read image {path}")
    return img


@dataclass(frozen=True)
class StereoCorners:
    """The board's corners found in a stereo capture's images."""

    capture_dir: Path
    corners: dict[str, dict[str, np.ndarray]] = field(repr=False)
    """Camera -> view -> inner corners ``(N, 2)``, pixels, canonical order."""
    detector: dict[tuple[str, str], str]
    """(camera, view) -> the detector that found the board (``sb`` or ``classic``)."""
    sizes: dict[str, tuple[int, int]]
    """Camera -> image size (width, height), px."""
    both: list[str]
    """Views where both cameras found the board, sorted."""
    cameras: tuple[str, str] = DEFAULT_PAIR
    """The pair's (reference, other) camera names."""


def find_corners(
    capture_dir: Path,
    board: Board,
    detector: str,
    warnings: list[str],
    cameras: tuple[str, str] = DEFAULT_PAIR,
) -> StereoCorners:
    """The board's corners in every image of the pair ``cameras`` in ``capture_dir`` (:func:`find_image_pairs`).

    ``detector``: ``sb`` (findChessboardCornersSB, classic as fallback) or ``classic`` only. Warns about
    images without the board and views only one camera has; an error when a camera has none.
    """
    files_of = dict(zip(cameras, find_image_pairs(capture_dir, cameras), strict=True))
    det: dict[str, dict[str, np.ndarray]] = {c: {} for c in cameras}
    detector_used: dict[tuple[str, str], str] = {}
    sizes: dict[str, tuple[int, int]] = {}
    for side, files in files_of.items():
        for k, p in track(list(files.items()), f"c2c: finding the board in the {side} images"):
            img = _read_gray(p)
            s = (img.shape[1], img.shape[0])
            if sizes.setdefault(side, s) != s:
                raise InputDataError(
                    f"{p}: image size {s[0]}x{s[1]} differs from the other {side} images ({sizes[side][0]}x{sizes[side][1]})"
                )
            c, how = detect_corners(img, board, detector)
            if c is None:
                log.info("board %dx%d not found in %s", board.cols, board.rows, p)
                continue
            det[side][k] = c
            detector_used[(side, k)] = how
    for side in cameras:
        n_img = len(files_of[side])
        if not det[side]:
            raise InputDataError(
                f"{capture_dir}: a {board.cols}x{board.rows} board was not found in any of the {n_img} {side} images "
                "(check that `board` COLSxROWS counts inner corners, e.g. 9x6 for a 10x7-square board)"
            )
        missed = n_img - len(det[side])
        if missed:
            warnings.append(f"camera '{side}': board not found in {missed} of {n_img} images")
    a, b = cameras
    both = sorted(set(det[a]) & set(det[b]))
    one_only = sorted(set(det[a]) ^ set(det[b]))
    if one_only:
        warnings.append(
            f"board seen by one camera only in {len(one_only)} view(s) ({', '.join(one_only[:5])}): used for that camera's intrinsics, not for the stereo extrinsic"
        )
    return StereoCorners(capture_dir, det, detector_used, sizes, both, tuple(cameras))
