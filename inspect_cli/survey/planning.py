"""The plan of each tracking pass: which frames are keyframes, which frames each is tracked into, and
where in a keyframe its patches go (FAST corners for the pose step, the DEM cells for the dense step).

Frames are spaced by swing travel (``frames.swing_travel_deg``), not by index: the used frames need
not be evenly spaced (a blurred frame's replacement, the end guards).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..camera import Camera
from .config import SurveyConfig
from .klt.affine import KltConfig
from .klt.features import detect_fast
from .klt.prior_guess import PriorSurface, project_vehicle
from .tracker import TrackingPass


def pose_pass(
    kept: np.ndarray, travel_deg: np.ndarray, T_readings: np.ndarray, config: SurveyConfig, cam: Camera
) -> TrackingPass:
    """The pose step's pass over the ``kept`` frames (``travel_deg`` their swing travel): FAST corners
    of keyframes every ``keyframe_deg``, tracked into the frames ``window_deg`` after, each frame's
    pose corrected on-line from ``T_readings`` (F, 4, 4)."""
    refs, targets = pose_plan(kept, travel_deg, config.keyframe_deg, config.window_deg)
    klt = klt_for(config.klt, cam, config.track_width_px)
    return TrackingPass(
        kept, refs, targets, FastFeatures.for_survey(config, cam), T_readings, klt, True, "tracking"
    )


def dense_pass(
    kept: np.ndarray,
    travel_deg: np.ndarray,
    T: np.ndarray,
    surface: PriorSurface,
    cells_xy: np.ndarray,
    config: SurveyConfig,
    cam: Camera,
) -> TrackingPass:
    """The dense step's pass over the ``kept`` frames (``travel_deg`` their swing travel): every DEM
    cell (``cells_xy``, (M, 2) its centre in the vehicle frame) from its most central keyframe(s)
    (``assign_cells``, at the ``surface``'s height), tracked into the frames at ``dense_view_deg``,
    predicted with the poses ``T`` (F, 4, 4)."""
    refs, targets = dense_plan(kept, travel_deg, config.dense_keyframe_deg, config.dense_view_deg)
    klt = klt_for(config.dense_klt, cam, config.track_width_px)
    uv = assign_cells(
        cam,
        T[refs],
        surface,
        cells_xy,
        config.dense_patches_per_cell,
        (klt.half_px + 4) * 2**klt.finest_level,
    )
    cells = {int(r): u for r, u in zip(refs, uv, strict=True)}
    features = DenseFeatures.for_survey(config, cam, cells)
    return TrackingPass(kept, refs, targets, features, T, klt, False, "dense tracking")


def klt_for(klt: KltConfig, cam: Camera, track_width_px: int) -> KltConfig:
    """The KLT config with its finest level chosen for this camera's resolution (see ``track_width_px``)."""
    f = max(0, int(round(np.log2(max(cam.width, 1) / max(track_width_px, 1)))))
    return replace(klt, finest_level=f, levels=klt.levels + f)


def pose_plan(
    kept: np.ndarray, travel_deg: np.ndarray, key_deg: float, window_deg: float
) -> tuple[np.ndarray, dict[int, list[int]]]:
    """The pose step's keyframes among the ``kept`` frames, and each one's target frames.

    ``travel_deg`` is each kept frame's swing travel. A keyframe is the first frame at least
    ``key_deg`` (less half a frame step) past the last; its targets are every frame within
    ``window_deg`` after it, at least the next.

    Returns
    -------
    keyframes (frame indices), and ``{keyframe: [target frames]}``.
    """
    t, half, ref_i = _keyframes(travel_deg, key_deg)
    n = len(kept)
    targets: dict[int, list[int]] = {}
    for i in ref_i:
        # half a step of slack: each used frame sits at or just past its mark, so the frame two
        # marks on is a little more than two steps away
        w = np.flatnonzero((t > t[i]) & (t <= t[i] + window_deg + half))
        tg = list(w) if w.size else ([i + 1] if i + 1 < n else [])
        targets[int(kept[i])] = [int(kept[j]) for j in tg]
    return kept[np.array(ref_i)], targets


def dense_plan(
    kept: np.ndarray, travel_deg: np.ndarray, key_deg: float, view_deg: tuple[float, ...]
) -> tuple[np.ndarray, dict[int, list[int]]]:
    """The dense step's keyframes among the ``kept`` frames, and each one's target frames.

    Keyframes as ``pose_plan``'s, and the sweep's last frame; the targets are the frames nearest
    each of ``view_deg`` (swing relative to the keyframe), and the first and last keyframes' neighbours.

    Returns
    -------
    keyframes (frame indices), and ``{keyframe: [target frames]}``.
    """
    t, _, ref_i = _keyframes(travel_deg, key_deg)
    n = len(kept)
    if ref_i[-1] != n - 1:
        # The dense step also starts from the last frame: the ground beyond the last regular
        # keyframe's view is seen only at the end of the sweep.
        ref_i.append(n - 1)
    targets: dict[int, list[int]] = {}
    for i in ref_i:
        tg = set()
        for a in view_deg:
            j = int(np.argmin(np.abs(t - (t[i] + a))))
            # at a coarse frame step the keyframe itself can be the nearest: take the next one that way
            tg.add(j if j != i else i + int(np.sign(a)))
        if i in (ref_i[0], ref_i[-1]):
            # The ground at the outer edge of the sweep's first and last images leaves the view
            # within a few degrees: the neighbouring used frames give it its third view.
            tg |= {i - 1, i + 1}
        targets[int(kept[i])] = [int(kept[j]) for j in sorted(j for j in tg if 0 <= j < n and j != i)]
    return kept[np.array(ref_i)], targets


def _keyframes(travel_deg: np.ndarray, key_deg: float) -> tuple[np.ndarray, float, list[int]]:
    """Travel as floats, half the median frame step, and the keyframes' positions among the frames."""
    t = np.asarray(travel_deg, float)
    n = len(t)
    half = 0.5 * (float(np.median(np.diff(t))) if n > 1 else 0.0)
    ref_i = [0]
    for i in range(1, n):
        if t[i] - t[ref_i[-1]] >= key_deg - half:
            ref_i.append(i)
    return t, half, ref_i


@dataclass(frozen=True)
class FastFeatures:
    """The pose step's patches in a keyframe: FAST corners, grid-bucketed, found at the tracking resolution."""

    count: int
    """Corners per keyframe (``SurveyConfig.features_per_image``)."""
    threshold: int
    """FAST's threshold (``SurveyConfig.fast_threshold``)."""
    border_px: int
    """Corners this close to the edge (at the tracking level) are left out: a patch and its margin."""
    level: int
    """Pyramid level of the images given (``KltConfig.finest_level``)."""

    @classmethod
    def for_survey(cls, config: SurveyConfig, cam: Camera) -> FastFeatures:
        """The corners of ``config`` for the pose step's KLT on camera ``cam``."""
        klt = klt_for(config.klt, cam, config.track_width_px)
        return cls(config.features_per_image, config.fast_threshold, klt.half_px + 4, klt.finest_level)

    def __call__(self, frame: int, img: np.ndarray, T_vehicle_left: np.ndarray) -> np.ndarray:
        """(n, 2) full-resolution pixels of the corners in keyframe ``frame``'s 8-bit image ``img``."""
        # ``img`` is at the tracking resolution (level f): at full resolution FAST would fire on sensor noise.
        uv, _ = detect_fast(img, self.count, threshold=self.threshold, border_px=self.border_px)
        return (uv + 0.5) * 2**self.level - 0.5


@dataclass(frozen=True)
class DenseFeatures:
    """The dense step's patches in a keyframe: its cells' centres (``assign_cells``), where textured."""

    cells: dict[int, np.ndarray]
    """Keyframe -> (n, 2) pixels of its cells' centres, already a patch and its margin inside the image."""
    half_px: int
    """Half the patch edge at the tracking level (``KltConfig.half_px``)."""
    level: int
    """Pyramid level of the images given (``KltConfig.finest_level``)."""
    min_eig_ratio: float
    """Patches whose structure tensor's smaller eigenvalue is below this times the image's median are
    left out (``SurveyConfig.dense_min_eig_ratio``)."""

    @classmethod
    def for_survey(cls, config: SurveyConfig, cam: Camera, cells: dict[int, np.ndarray]) -> DenseFeatures:
        """The ``cells`` for the dense step's KLT on camera ``cam``."""
        klt = klt_for(config.dense_klt, cam, config.track_width_px)
        return cls(cells, klt.half_px, klt.finest_level, config.dense_min_eig_ratio)

    def __call__(self, frame: int, img: np.ndarray, T_vehicle_left: np.ndarray) -> np.ndarray:
        """(n, 2) full-resolution pixels of keyframe ``frame``'s textured cell centres (``img``: 8 bits)."""
        uv = self.cells.get(int(frame), np.zeros((0, 2)))
        if not len(uv):
            return uv
        scale = 2**self.level
        # Texture measured over one patch at the tracking level.
        gi = np.round((uv + 0.5) / scale - 0.5).astype(int)
        eig = cv2.cornerMinEigenVal(img.astype(np.float32), (2 * self.half_px + 1) | 1, 3)
        e = eig[gi[:, 1], gi[:, 0]]
        return uv[e >= self.min_eig_ratio * np.median(e)]


def assign_cells(
    cam: Camera,
    T_keys: np.ndarray,
    surface: PriorSurface,
    cells_xy: np.ndarray,
    per_cell: int,
    margin_px: float,
) -> list[np.ndarray]:
    """Which keyframes measure which DEM cells: each cell's centre goes to the ``per_cell`` keyframes
    that see it closest to their image centre (smallest ``max(|du| / W, |dv| / H)``, ``du, dv`` its
    offset from the centre), among those that see it at least ``margin_px`` inside the image.

    Planning the dense patches on the ground instead of on a pixel grid gives every cell the same
    number of patches, whether the ground is near (many pixels per cell) or far (few), and no cell is
    measured again by every keyframe whose image happens to contain it.

    Returns
    -------
    For each keyframe, the (n, 2) pixel positions of its cells' centres (on the prior surface).
    """
    X, Y = cells_xy[:, 0], cells_xy[:, 1]
    Z = surface.height(X, Y)
    ok = np.isfinite(Z)
    P = np.c_[X[ok], Y[ok], Z[ok]]
    K = len(T_keys)
    uv = np.zeros((K, len(P), 2))
    score = np.full((K, len(P)), np.inf)
    for k in range(K):
        uv[k], front = project_vehicle(cam, T_keys[k], P)
        inside = (
            front
            & (uv[k, :, 0] >= margin_px)
            & (uv[k, :, 0] < cam.width - margin_px)
            & (uv[k, :, 1] >= margin_px)
            & (uv[k, :, 1] < cam.height - margin_px)
        )
        d = np.maximum(
            np.abs(uv[k, :, 0] - cam.width / 2) / cam.width, np.abs(uv[k, :, 1] - cam.height / 2) / cam.height
        )
        score[k, inside] = d[inside]
    best = np.argsort(score, axis=0)[: max(1, per_cell)]
    out = []
    for k in range(K):
        m = np.any(best == k, axis=0) & np.isfinite(score[k])
        out.append(uv[k, m])
    return out
