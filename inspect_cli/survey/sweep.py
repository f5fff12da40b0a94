"""The sweep: frames.csv's joint readings and image paths, checked, and the used frames' images decoded once."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError, InputDataError, UnreadableImageError
from ..io.tables import JOINT_COLUMNS, image_column, read_frames
from ..progress import track as progress
from ..rig import Rig
from ..site import Site


@dataclass(frozen=True)
class Sweep:
    """The survey's frames: joint readings and image paths, checked to exist."""

    frames_csv: Path
    """The table the frames come from (named in every message about them)."""
    readings_deg: np.ndarray
    """(F, 4) swing, boom, stick, bucket."""
    timestamps_s: np.ndarray
    """(F,) capture times."""
    left: list[Path]
    """(F,) images of the stereo pair's reference camera (``left`` in the survey's code)."""
    right: list[Path]
    """(F,) images of the pair's other camera."""

    def __len__(self) -> int:
        return len(self.left)

    def read(self, k: int, cam: str = "left") -> np.ndarray:
        """Frame ``k``'s image of camera ``cam`` (``left`` or ``right``), 8-bit grey."""
        p = (self.left if cam == "left" else self.right)[k]
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise UnreadableImageError(f"{p}: unreadable image (listed in {self.frames_csv}, frame {k})")
        return img

    def pair(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``k``'s left and right images, checked to be the same size."""
        a, b = self.read(k, "left"), self.read(k, "right")
        if a.shape != b.shape:
            raise InputDataError(
                f"frame {k}: left {self.left[k].name} is {a.shape[::-1]} but right {self.right[k].name} is {b.shape[::-1]} pixels"
            )
        return a, b


def load_sweep(site: Site, rig: Rig, min_frames: int = 3) -> Sweep:
    """Read frames.csv, check every listed image exists and the first pair matches the rig's cameras."""
    rig.needs("survey", stereo=True)
    ref, other = rig.stereo_pair
    rig.T_frames(other, ref)
    rig.T_link_sensor(ref)
    t = read_frames(site.frames_csv, (ref, other))
    base = site.frames_csv.parent
    cols = [t.file_columns[image_column(c)] for c in (ref, other)]
    left = [base / p for p in t[image_column(ref)]]
    right = [base / p for p in t[image_column(other)]]
    for i, (a, b) in enumerate(zip(left, right, strict=True)):
        for p, col in zip((a, b), cols, strict=True):
            if not str(p.relative_to(base)).strip() or not p.is_file():
                raise InputDataError(f"{site.frames_csv}: frame {int(t['frame'][i])} {col} {p} is missing")
    if len(left) < min_frames:
        raise DegenerateCaptureError(
            f"{site.frames_csv}: {len(left)} frame(s); a survey needs at least {min_frames}"
        )
    sw = Sweep(
        site.frames_csv,
        np.stack([t[c] for c in JOINT_COLUMNS], axis=1),
        np.asarray(t["timestamp_s"]),
        left,
        right,
    )
    k0 = _first_readable(sw)
    a, b = sw.pair(k0)
    for img, cam, p in ((a, rig.camera(ref), left[k0]), (b, rig.camera(other), right[k0])):
        if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
            raise InputDataError(
                f"{p}: image is {img.shape[1]}x{img.shape[0]} but rig camera '{cam.name}' is {cam.width}x{cam.height}"
            )
    return sw


def _first_readable(sw: Sweep) -> int:
    """The first frame whose two images decode (the unreadable ones are the survey's to skip)."""
    for k in range(len(sw)):
        try:
            sw.pair(k)
            return k
        except UnreadableImageError:
            continue
    raise DegenerateCaptureError(f"{sw.frames_csv}: none of the {len(sw)} frames' images can be decoded")


@dataclass(frozen=True)
class Images:
    """The stereo pairs of the frames the survey uses, at the tracking resolution, decoded once.

    Decoded in one pass (two threads: ``cv2.imread`` and ``cv2.pyrDown`` release the GIL), only
    pyramid level ``level`` held, as float32: a quarter of the pixels of the standard preset's
    1280x720 images, 0.9 MB per image, ~24 MB for the 13 pairs a standard sweep uses. The tracking
    and dense passes build the coarser levels from it when they need them; the full-resolution
    images are never held and never decoded twice.
    """

    level: int
    """Pyramid level held (0: full resolution)."""
    left: dict[int, np.ndarray]
    """Frame index -> left image at ``level``, float32."""
    right: dict[int, np.ndarray]
    """Frame index -> right image at ``level``, float32."""
    unreadable: dict[int, str] = field(default_factory=dict)
    """Frame index -> why it could not be decoded (a truncated or corrupt file): skipped, not fatal."""

    def pyramids(self, k: int, levels: int) -> tuple[list, list]:
        """Left and right pyramids of frame ``k`` with ``levels`` levels; levels below ``level`` are None."""
        out = []
        for base in (self.left[k], self.right[k]):
            pyr: list = [None] * self.level + [base]
            for _ in range(levels - self.level - 1):
                pyr.append(cv2.pyrDown(pyr[-1]))
            out.append(pyr)
        return out[0], out[1]

    def u8(self, k: int) -> np.ndarray:
        """Frame ``k``'s left image at ``level`` as 8 bits (FAST and OpenCV's LK want 8-bit images)."""
        return np.clip(self.left[k] + 0.5, 0, 255).astype(np.uint8)


def decode(sweep: Sweep, frames: np.ndarray, level: int, threads: int = 2) -> Images:
    """Decode ``frames`` of the sweep and keep pyramid level ``level`` of each (see ``Images``)."""
    left: dict[int, np.ndarray] = {}
    right: dict[int, np.ndarray] = {}
    unreadable: dict[int, str] = {}
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        pairs = pool.map(partial(_decode_pair, sweep, level), frames)
        for k, a, b, why in progress(pairs, "decoding images", total=len(frames)):
            if why is not None:
                unreadable[k] = why
            else:
                left[k], right[k] = a, b
    return Images(level, left, right, unreadable)


def _decode_pair(
    sweep: Sweep, level: int, k: int
) -> tuple[int, np.ndarray | None, np.ndarray | None, str | None]:
    """Frame ``k``'s left and right images at pyramid level ``level``, float32; or why they cannot be decoded."""
    out = []
    try:
        pair = sweep.pair(int(k))
    except UnreadableImageError as err:
        return int(k), None, None, str(err)
    for img in pair:
        f = img.astype(np.float32)
        for _ in range(level):
            f = cv2.pyrDown(f)
        out.append(f)
    return int(k), out[0], out[1], None
