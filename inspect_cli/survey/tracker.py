"""The sweep tracker: keyframes' patches tracked into the frames after them, in swing order.

Every patch is tracked from its keyframe (no chaining, so no drift) into the left and right images
of the keyframe's target frames, its guess predicted from the prior (``klt.predict_tangent``) with
the target frame's current pose. In the pose step (``TrackingPass.online``) each new frame's pose is
first corrected from the previous frame: constant-velocity prediction, pyramidal LK of the keyframes'
stereo points from the previous frame, then PnP on them. A sliding window of image pyramids is held:
a frame's stays as long as a keyframe may still look back at it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError
from ..geometry import invert
from ..progress import track as progress
from ..rig import Rig
from . import ba
from .config import SurveyConfig
from .klt.affine import KltConfig, KltResult, templates, track_fb
from .klt.features import in_image
from .klt.prior_guess import (
    PriorSurface,
    RefRays,
    TangentPoints,
    predict_tangent,
    project_vehicle,
    ref_rays,
    tangent_points,
)
from .poses import pose_from_pnp, se3_power
from .sweep import Images, Sweep
from .types import Observations

log = logging.getLogger(__name__)

FeatureFn = Callable[[int, np.ndarray | None, np.ndarray], np.ndarray]
"""``(frame, its 8-bit left image at the tracking level, T_vehicle_left) -> (n, 2)`` full-resolution
pixels of a keyframe's patch centres (``planning.FastFeatures``, ``planning.DenseFeatures``)."""


@dataclass(frozen=True)
class TrackingInputs:
    """What every tracking pass over one sweep shares."""

    sweep: Sweep
    """The frames (their timestamps time the on-line pose prediction)."""
    images: Images
    """The used frames' images at the tracking level."""
    rig: Rig
    """Cameras and stereo extrinsic."""
    surface: PriorSurface
    """The prior the guesses are predicted from."""
    roi: tuple[float, float, float, float]
    """``(xmin, xmax, ymin, ymax)``, vehicle frame: patches whose ray meets the prior outside are not tracked."""
    config: SurveyConfig
    """``threads``, ``sigma_floor_px`` and ``pose_seed_points`` are used."""


@dataclass(frozen=True)
class TrackingPass:
    """One pass of the tracker over (a run of) the sweep."""

    frames: np.ndarray
    """Sorted used frames the pass runs over."""
    keyframes: np.ndarray
    """The frames whose patches are tracked (``planning.pose_plan``, ``planning.dense_plan``)."""
    targets: dict[int, list[int]]
    """Keyframe -> the frames its patches are tracked into (and its own right image)."""
    features: FeatureFn
    """A keyframe's patch centres."""
    T_init: np.ndarray
    """(F, 4, 4) poses the predictions start from (the readings', or refined ones)."""
    klt: KltConfig
    """The KLT, its levels chosen for the camera (``planning.klt_for``)."""
    online: bool
    """Correct each new frame's pose on-line (LK + PnP) before tracking into it (the pose step)."""
    desc: str | None
    """Title of the progress bar (None: no bar)."""


@dataclass(frozen=True)
class Tracks:
    """What a tracking pass measured."""

    obs: Observations
    """The image measurements of the points."""
    points_prior: np.ndarray
    """(P, 3) each point's prior intersection (vehicle frame)."""
    ref_frame: np.ndarray
    """(P,) keyframe each point was detected in."""
    T_track: np.ndarray
    """(F, 4, 4) poses used for prediction (on-line corrected or given)."""
    attempts: int
    """Patch tracks attempted (forward), for the rate figures."""
    frame_success: np.ndarray
    """(F,) fraction of predicted patches tracked, NaN where not a target."""


def track_sweep(inputs: TrackingInputs, job: TrackingPass) -> Tracks:
    """Track the patches of ``job.keyframes`` into the left and right images of their targets.

    The frames are visited in order; at each, its pose is corrected (on-line passes), a keyframe's
    patches are found and cast onto the prior, and every active keyframe's patches are tracked into
    the buffered frames it targets (the KLT calls of one frame in ``config.threads`` threads).
    """
    tracker = _SweepTracker(inputs, job)
    frames = [int(k) for k in job.frames]
    # The pool lives only as long as the sweep (and is shut down on an error too).
    with ThreadPoolExecutor(max_workers=max(1, inputs.config.threads)) as pool:
        for j in progress(frames, job.desc) if job.desc else frames:
            tracker.visit(j, pool)
    return tracker.tracks()


def drop_collapsed_frames(
    tracks: Tracks, kept: np.ndarray, frames_csv: Path
) -> tuple[Observations, np.ndarray, np.ndarray]:
    """The pose step's tracks without the frames where tracking collapsed (blur the Laplacian missed).

    A frame collapsed when under 0.3 times the median fraction of its predicted patches was tracked.

    Returns
    -------
    observations, kept frames, collapsed frames.

    Raises
    ------
    DegenerateCaptureError
        Too few features tracked, or fewer than 3 frames left (``frames_csv`` named).
    """
    n_sparse = len(tracks.points_prior)
    if n_sparse < 20 or len(tracks.obs) < 60:
        raise DegenerateCaptureError(
            f"{frames_csv}: only {n_sparse} features could be tracked (too little texture or overlap to triangulate)"
        )
    succ = tracks.frame_success
    collapsed = np.flatnonzero(succ < 0.3 * np.nanmedian(succ))
    tracked = np.flatnonzero(np.isfinite(succ))
    log.info(
        "tracking success per used frame: %s",
        dict(zip(tracked.tolist(), np.round(succ[tracked], 2).tolist(), strict=True)),
    )
    obs = tracks.obs
    if collapsed.size:
        log.warning("dropping %d frame(s) where tracking collapsed: %s", collapsed.size, collapsed.tolist())
        obs = obs.subset(~np.isin(obs.frame, collapsed))
        kept = np.setdiff1d(kept, collapsed)
        if kept.size < 3:
            raise DegenerateCaptureError(
                f"{frames_csv}: tracking collapsed in all but {kept.size} frame(s); a survey needs at least 3"
            )
    return obs, kept, collapsed


@dataclass
class _ActiveKeyframe:
    """A keyframe whose patches are still to be tracked into some of its targets."""

    frame: int
    pyr: list
    """Its left image pyramid."""
    uv: np.ndarray
    """(n, 2) patch centres, full-resolution pixels."""
    X: np.ndarray
    """(n, 3) the patches' rays cast onto the prior."""
    tmpl: list
    """The KLT templates (``klt.templates``)."""
    ids: np.ndarray
    """(n,) point ids."""
    targets: set
    """Frames still to track into (itself: its right image)."""
    last_uv: np.ndarray
    """(n, 2) where each patch was last tracked in a left image (LK's start in the next frame)."""
    last_ok: np.ndarray
    """(n,) whether it was tracked there."""
    tangent: TangentPoints
    """The prior's tangent planes at the patches (the predicted warps)."""
    X_stereo: np.ndarray | None = None
    """(n, 3) the patches triangulated from the keyframe's stereo pair (NaN where not): PnP's points."""


@dataclass
class _ObservationLog:
    """Measurements as they are booked, concatenated once at the end."""

    point: list = field(default_factory=list)
    frame: list = field(default_factory=list)
    camera: list = field(default_factory=list)
    uv: list = field(default_factory=list)
    sigma: list = field(default_factory=list)

    def add(self, ids, frame, cam, uv, sigma) -> None:
        self.point.append(np.asarray(ids, np.int64))
        self.frame.append(np.full(len(ids), frame, np.int64))
        self.camera.append(np.full(len(ids), cam, np.int8))
        self.uv.append(np.asarray(uv, float).reshape(-1, 2))
        self.sigma.append(np.asarray(sigma, float))

    def build(self) -> Observations:
        if not self.point:
            return Observations(
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                np.zeros(0, np.int8),
                np.zeros((0, 2)),
                np.zeros(0),
            )
        return Observations(
            np.concatenate(self.point),
            np.concatenate(self.frame),
            np.concatenate(self.camera),
            np.concatenate(self.uv),
            np.concatenate(self.sigma),
        )


@dataclass(frozen=True)
class _KltCall:
    """One batched KLT call: some of a keyframe's patches into one image of frame ``frame``."""

    ref: _ActiveKeyframe
    frame: int
    cam_i: int
    """0 left, 1 right."""
    idx: np.ndarray
    """Which of the keyframe's patches."""
    args: tuple
    """``klt.track_fb``'s arguments."""

    def run(self) -> KltResult:
        return track_fb(*self.args)


class _SweepTracker:
    """The state of ``track_sweep`` between frames: poses so far, active keyframes, buffered pyramids,
    and the measurements booked."""

    def __init__(self, inputs: TrackingInputs, job: TrackingPass) -> None:
        self.inputs, self.job = inputs, job
        rig = inputs.rig
        self.L, self.R = rig.camera("left"), rig.camera("right")
        self.T_rl = rig.T("T_right_left")
        self.T_lr = invert(self.T_rl)
        klt = job.klt
        self.margin = (klt.half_px + 3) * 2**klt.finest_level
        # PnP's RANSAC threshold: 2 px per 1280 px of image width, plus one.
        self.thresh = 2.0 * self.L.width / 1280 + 1.0
        self.frames = [int(k) for k in job.frames]
        self.pos = {k: i for i, k in enumerate(self.frames)}
        # How many frames back a keyframe may look: the buffer of image pyramids held.
        self.max_back = max(
            [0]
            + [
                self.pos[int(r)] - self.pos[t]
                for r in job.keyframes
                for t in job.targets.get(int(r), [])
                if t in self.pos
            ]
        )
        self.keyframes = set(int(r) for r in job.keyframes)
        self.T = job.T_init.copy()
        self.active: dict[int, _ActiveKeyframe] = {}
        self.obs = _ObservationLog()
        self.prior_pts: list[np.ndarray] = []
        self.ref_frame: list[np.ndarray] = []
        self.n_points = 0
        self.attempts = 0
        self.succ = np.full(len(inputs.sweep), np.nan)
        self.prev: tuple[int, np.ndarray | None] | None = None
        self.history: list[int] = []
        self.buffer: dict[int, tuple] = {}

    def visit(self, j: int, pool: ThreadPoolExecutor) -> None:
        """Frame ``j``: its pose, its keyframe patches if it is one, and every KLT call it allows."""
        images, online = self.inputs.images, self.job.online
        pyr_l, pyr_r = images.pyramids(j, self.job.klt.levels)
        # 8 bits for LK (the on-line pose) and for the keyframes' features only.
        img_l = images.u8(j) if online or j in self.keyframes else None
        if online and self.prev is not None:
            self.T[j] = self._online_pose(j, img_l)
        if j in self.keyframes:
            self._start_keyframe(j, img_l, pyr_l)
        self.buffer[j] = (pyr_l, pyr_r)
        i = self.pos[j]
        back = set(self.frames[max(0, i - self.max_back) : i + 1])
        for old in [k for k in self.buffer if k not in back]:
            del self.buffer[old]
        self._track_into_buffer(j, pool)
        self.prev = (j, img_l)
        self.history.append(j)

    def tracks(self) -> Tracks:
        """What was measured, once every frame has been visited."""
        return Tracks(
            self.obs.build(),
            np.concatenate(self.prior_pts) if self.prior_pts else np.zeros((0, 3)),
            np.concatenate(self.ref_frame) if self.ref_frame else np.zeros(0, np.int64),
            self.T,
            self.attempts,
            self.succ,
        )

    def _predicted_pose(self, j: int) -> np.ndarray:
        """Frame ``j``'s pose by constant velocity in time from the last two frames (their readings'
        relative motion after the first)."""
        T, t_s = self.T, self.inputs.sweep.timestamps_s
        if len(self.history) >= 2:
            a, b = self.history[-2], self.history[-1]
            D = T[b] @ invert(T[a])
            # Constant velocity in time: the motion a -> b scaled to b -> j (frames may have been dropped).
            s = (t_s[j] - t_s[b]) / max(t_s[b] - t_s[a], 1e-9)
            return se3_power(D, s) @ T[b]
        pj = self.prev[0]
        T_init = self.job.T_init
        return T_init[j] @ invert(T_init[pj]) @ T[pj]

    def _online_pose(self, j: int, img_l: np.ndarray) -> np.ndarray:
        """Frame ``j``'s pose: predicted, then PnP on the active keyframes' stereo points followed
        into it by LK from the previous frame (the prediction where there are too few)."""
        T_pred = self._predicted_pose(j)
        Xs, us = [], []
        for ref in self.active.values():
            if ref.X_stereo is None:
                continue
            m = ref.last_ok & np.all(np.isfinite(ref.X_stereo), axis=1)
            Xs.append(ref.X_stereo[m])
            us.append(ref.last_uv[m])
        if not Xs or sum(len(x) for x in Xs) < 12:
            return T_pred
        X = np.concatenate(Xs)
        u0 = np.concatenate(us).astype(np.float32)
        n_seed = self.inputs.config.pose_seed_points
        if len(X) > n_seed:
            # an even spread over the keyframes' points is plenty for a RANSAC seed
            pick = np.round(np.linspace(0, len(X) - 1, n_seed)).astype(np.int64)
            X, u0 = X[pick], u0[pick]
        u1, _ = project_vehicle(self.L, T_pred, X)
        lev = self.inputs.images.level
        s_lev = 2.0**lev
        # Translation-only LK at the tracking resolution: only a seed for this frame's pose.
        lk, st, _ = cv2.calcOpticalFlowPyrLK(
            self.prev[1],
            img_l,
            ((u0 + 0.5) / s_lev - 0.5).reshape(-1, 1, 2),
            ((u1 + 0.5) / s_lev - 0.5).astype(np.float32).reshape(-1, 1, 2),
            winSize=(21, 21),
            maxLevel=max(1, 4 - lev),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
        )
        st = st.ravel().astype(bool)
        lk = (lk.reshape(-1, 2).astype(np.float64) + 0.5) * s_lev - 0.5
        Tn, _n = pose_from_pnp(self.L, X[st], lk[st], T_pred, self.thresh)
        return Tn if Tn is not None else T_pred

    def _start_keyframe(self, j: int, img_l: np.ndarray, pyr_l: list) -> None:
        """Keyframe ``j``'s patches: found, cast onto the prior inside the ROI, their templates cut."""
        job, roi, surface = self.job, self.inputs.roi, self.inputs.surface
        uv = job.features(j, img_l, self.T[j])
        rays = ref_rays(self.L, self.T[j], uv)
        X, ok = surface.intersect(rays.origin, rays.d[0])
        ok &= (X[:, 0] >= roi[0]) & (X[:, 0] <= roi[1]) & (X[:, 1] >= roi[2]) & (X[:, 1] <= roi[3])
        uv, X = uv[ok], X[ok]
        rays = RefRays(rays.origin[ok], rays.d[:, ok], rays.step_px)
        if not len(uv):
            return
        ids = np.arange(self.n_points, self.n_points + len(uv))
        self.n_points += len(uv)
        self.prior_pts.append(X)
        self.ref_frame.append(np.full(len(uv), j))
        tmpl = templates(pyr_l, uv, job.klt.half_px, job.klt.finest_level)
        self.active[j] = _ActiveKeyframe(
            j,
            pyr_l,
            uv,
            X,
            tmpl,
            ids,
            set(job.targets.get(j, [])) | {j},
            uv.copy(),
            np.ones(len(uv), bool),
            tangent_points(surface, rays, X),
        )

    def _track_into_buffer(self, j: int, pool: ThreadPoolExecutor) -> None:
        """Every active keyframe's patches into its buffered targets up to frame ``j``."""
        # A new keyframe first meets its own right image, then the buffered frames before it.
        order = ([j] if j in self.active else []) + [r for r in self.active if r != j]
        calls, visited = [], []
        for r in order:
            ref = self.active[r]
            for t in sorted(ref.targets):
                if t <= j and t in self.buffer:
                    calls += self._klt_calls(ref, t, *self.buffer[t])
                    visited.append((ref, t))
        # The KLT calls of this frame are independent: two threads (numpy and cv2.remap release the
        # GIL); their bookkeeping then runs in the order of the list, as a sequential loop would.
        tried: dict[tuple[int, int], list[int]] = {}
        for call, res in zip(calls, pool.map(_KltCall.run, calls), strict=True):
            n = tried.setdefault((call.ref.frame, call.frame), [0, 0])
            n[0] += call.idx.size
            n[1] += self._book(call, res)
        for (_r, t), (n_try, n_ok) in tried.items():
            prev_s = self.succ[t]
            self.succ[t] = n_ok / n_try if np.isnan(prev_s) else 0.5 * (prev_s + n_ok / n_try)
        for ref, t in visited:
            ref.targets.discard(t)
        for r in order:
            ref = self.active[r]
            # Targets that are no longer buffered (dropped frames) are given up.
            ref.targets = {t for t in ref.targets if t > j}
            if not ref.targets:
                del self.active[r]

    def _klt_calls(self, ref: _ActiveKeyframe, j: int, pyr_l: list, pyr_r: list) -> list[_KltCall]:
        """The KLT calls that track ``ref``'s patches into frame ``j``'s left and right images."""
        out = []
        T, klt = self.T, self.job.klt
        for cam_i, (cam, pyr, Tj) in enumerate(((self.L, pyr_l, T[j]), (self.R, pyr_r, T[j] @ self.T_lr))):
            if j == ref.frame and cam_i == 0:
                continue
            uv_p, A, ok = predict_tangent(ref.tangent, cam, Tj)
            ok &= in_image(cam, uv_p, self.margin)
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                continue
            # (no copy of the templates when every patch is predicted inside: the common case)
            full = idx.size == len(ref.uv)
            tmpl = ref.tmpl if full else [None if t is None else t[idx] for t in ref.tmpl]
            out.append(
                _KltCall(ref, j, cam_i, idx, (ref.pyr, pyr, ref.uv[idx], uv_p[idx], A[idx], klt, tmpl))
            )
        return out

    def _book(self, call: _KltCall, res: KltResult) -> int:
        """Book one KLT call's tracks; returns how many succeeded."""
        ref, j, cam_i, idx = call.ref, call.frame, call.cam_i, call.idx
        r = ref.frame
        self.attempts += idx.size
        good = res.ok
        sig = np.maximum(res.sigma_px[good], self.inputs.config.sigma_floor_px)
        self.obs.add(ref.ids[idx[good]], j, cam_i, res.uv_px[good], sig)
        if cam_i == 0 and j > r:
            ref.last_ok[:] = False
            ref.last_ok[idx[good]] = True
            ref.last_uv[idx[good]] = res.uv_px[good]
        if j == r and cam_i == 1:
            # The keyframe's own measurement, as certain as its stereo match; then its stereo points for PnP.
            self.obs.add(ref.ids[idx[good]], j, 0, ref.uv[idx[good]], sig)
            ng = int(good.sum())
            o2 = Observations(
                np.r_[idx[good], idx[good]],
                np.zeros(2 * ng, np.int64),
                np.r_[np.zeros(ng, np.int8), np.ones(ng, np.int8)],
                np.r_[ref.uv[idx[good]], res.uv_px[good]],
                np.r_[sig, sig],
            )
            Xs, valid = ba.triangulate(self.L, self.R, self.T[j][None], self.T_rl, o2, len(ref.uv))
            Xs[~valid] = np.nan
            # Stereo points far from the prior are mismatches (or the prior is off there): not for PnP.
            far = np.linalg.norm(Xs - ref.X, axis=1) > self.inputs.config.prior_gate_m
            Xs[far] = np.nan
            ref.X_stereo = Xs
            ref.last_ok[:] = False
            ref.last_ok[idx[good]] = True
        return int(good.sum())
