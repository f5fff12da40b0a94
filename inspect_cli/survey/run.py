"""`inspect survey`: the landscape from the swing-sweep stereo images (paper section VII).

Stages (each timed in ``survey.json`` ``timings_s``):

1. ``poses``: every frame's left-camera pose from the joint readings through the calibrated chain, with
   the sensor accuracies as their covariance (``ba.pose_prior_covariance``).
2. ``blur``: variance of the Laplacian of every left image; frames far below the sweep's median are
   motion-blurred, reported and dropped.
3. ``tracking``: FAST features in keyframes, tracked by the batched affine KLT (tracking.py) into the
   left and right images of the following frames, every guess predicted from the prior. While
   tracking, each new frame's pose is corrected on-line (pyramidal LK from the previous frame, then
   PnP on the keyframes' stereo points), because the swing encoder's 2 degrees would put the
   prediction tens of pixels off; those corrected poses only seed the tracker, the bundle adjustment
   starts from the joint readings.
4. ``bundle_adjustment``: ``ba.two_step`` (poses with the FAST tracks, then every point alone), or
   ``ba.full_ba`` with ``--ba full``.
5. ``dense``: a grid of patches in keyframes inside the region of interest, seeded by the refined poses
   and the prior, tracked the same way, triangulated and refined point by point (``ba.refine_points``).
6. ``dem`` and ``write``: inverse-variance weighted plane fit per DEM cell (``np.bincount`` sums), and
   every output written into ``OUT`` at once (``atomic_dir``).

Images are read frame by frame (a sliding window of keyframes is all that is held).
"""

from __future__ import annotations

import logging
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError, InspectError, ParameterError
from ..geometry import invert, mean_rotation
from ..io.dem import Dem, Grid, read_dem
from ..jsonutil import to_jsonable
from ..progress import track as progress
from ..rig import Rig
from ..site import Site, load_site
from . import ba
from . import klt as tk
from .clock import SurveyClock
from .config import BA_MODES, METHODS, SurveyConfig, SurveyResult
from .frames import select_frames, swing_travel_deg
from .gridding import grid_points
from .inputs import survey_inputs
from .outputs import SurveyOutputs, prefetch_imports, write_survey
from .planning import DenseFeatures, FastFeatures, assign_cells, dense_plan, klt_for, pose_plan
from .poses import align_chain, interpolate_poses, kinematic_poses, pose_from_pnp, se3_power
from .single_view import run_single_view
from .sweep import Images, Sweep, load_sweep
from .types import BAProblem, Observations

# What the CLI, the pipeline and the benchmarks import from here; each lives in its own module.
__all__ = [
    "BA_MODES",
    "METHODS",
    "SurveyConfig",
    "SurveyResult",
    "kinematic_poses",
    "load_sweep",
    "run",
    "select_frames",
]

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# Inputs


# --------------------------------------------------------------------------------------------
# Tracking over the sweep


@dataclass
class _Ref:
    frame: int
    pyr: list
    uv: np.ndarray
    X: np.ndarray
    tmpl: list
    ids: np.ndarray
    targets: set
    last_uv: np.ndarray
    last_ok: np.ndarray
    tangent: tk.TangentPoints
    X_stereo: np.ndarray | None = None


@dataclass
class _Obs:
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
class Tracks:
    obs: Observations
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


def track_sweep(
    sweep: Sweep,
    images: Images,
    rig: Rig,
    surface: tk.PriorSurface,
    kept: np.ndarray,
    refs: np.ndarray,
    targets: dict[int, list[int]],
    feature_fn,
    T_init: np.ndarray,
    config: SurveyConfig,
    online: bool,
    roi: tuple[float, float, float, float],
    desc: str | None,
) -> Tracks:
    """Track features of keyframes ``refs`` into the left and right images of ``targets[ref]``.

    Every patch is tracked from its keyframe (no chaining, so no drift), its guess predicted from the
    prior with the current pose of the target frame. With ``online`` the pose of each new frame is
    first corrected from the previous frame (LK + PnP); otherwise ``T_init`` is used as it is.
    ``desc``: the progress bar's title (None: no bar).
    """
    L, Rc = rig.camera("left"), rig.camera("right")
    T_rl = rig.T("T_right_left")
    T_lr = invert(T_rl)
    klt = klt_for(config.klt if online else config.dense_klt, L, config.track_width_px)
    # How many frames back a keyframe may look: the buffer of image pyramids held.
    pos_all = {int(k): i for i, k in enumerate(kept)}
    max_back = max(
        [0] + [pos_all[int(r)] - pos_all[t] for r in refs for t in targets.get(int(r), []) if t in pos_all]
    )
    margin = (klt.half_px + 3) * 2**klt.finest_level
    T = T_init.copy()
    refset = set(int(r) for r in refs)
    active: dict[int, _Ref] = {}
    obs = _Obs()
    prior_pts, ref_frame = [], []
    n_points = 0
    attempts = 0
    succ = np.full(len(sweep), np.nan)
    prev: tuple[int, np.ndarray] | None = None
    history: list[int] = []
    thresh = 2.0 * L.width / 1280 + 1.0
    kept_list = [int(k) for k in kept]
    kpos = {k: i for i, k in enumerate(kept_list)}
    buffer: dict[int, tuple] = {}

    def keep_back(j: int) -> set:
        i = kpos[j]
        return set(kept_list[max(0, i - max_back) : i + 1])

    def jobs(ref: _Ref, j: int, pyr_l, pyr_r) -> list[tuple]:
        """The KLT calls that track ``ref``'s patches into frame ``j``'s left and right images."""
        out = []
        for cam_i, (cam, pyr, Tj) in enumerate(((L, pyr_l, T[j]), (Rc, pyr_r, T[j] @ T_lr))):
            if j == ref.frame and cam_i == 0:
                continue
            uv_p, A, ok = tk.predict_tangent(ref.tangent, cam, Tj)
            ok &= tk.in_image(cam, uv_p, margin)
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                continue
            # (no copy of the templates when every patch is predicted inside: the common case)
            full = idx.size == len(ref.uv)
            tmpl = ref.tmpl if full else [None if t is None else t[idx] for t in ref.tmpl]
            out.append((ref, j, cam_i, idx, (ref.pyr, pyr, ref.uv[idx], uv_p[idx], A[idx], klt, tmpl)))
        return out

    def finish(ref: _Ref, j: int, cam_i: int, idx: np.ndarray, res: tk.KltResult) -> int:
        """Book one KLT call's tracks; returns how many succeeded."""
        nonlocal attempts
        r = ref.frame
        attempts += idx.size
        good = res.ok
        sig = np.maximum(res.sigma_px[good], config.sigma_floor_px)
        obs.add(ref.ids[idx[good]], j, cam_i, res.uv_px[good], sig)
        if cam_i == 0 and j > r:
            ref.last_ok[:] = False
            ref.last_ok[idx[good]] = True
            ref.last_uv[idx[good]] = res.uv_px[good]
        if j == r and cam_i == 1:
            # The keyframe's own measurement, as certain as its stereo match; then its stereo points for PnP.
            obs.add(ref.ids[idx[good]], j, 0, ref.uv[idx[good]], sig)
            ng = int(good.sum())
            o2 = Observations(
                np.r_[idx[good], idx[good]],
                np.zeros(2 * ng, np.int64),
                np.r_[np.zeros(ng, np.int8), np.ones(ng, np.int8)],
                np.r_[ref.uv[idx[good]], res.uv_px[good]],
                np.r_[sig, sig],
            )
            Xs, valid = ba.triangulate(L, Rc, T[j][None], T_rl, o2, len(ref.uv))
            Xs[~valid] = np.nan
            # Stereo points far from the prior are mismatches (or the prior is off there): not for PnP.
            far = np.linalg.norm(Xs - ref.X, axis=1) > 0.5
            Xs[far] = np.nan
            ref.X_stereo = Xs
            ref.last_ok[:] = False
            ref.last_ok[idx[good]] = True
        return int(good.sum())

    lev = images.level
    s_lev = 2.0**lev
    # The pool lives only as long as the sweep (and is shut down on an error too).
    with ThreadPoolExecutor(max_workers=max(1, config.threads)) as pool:
        for j in progress(kept_list, desc) if desc else kept_list:
            pyr_l, pyr_r = images.pyramids(j, klt.levels)
            # 8 bits for LK (the on-line pose) and for the keyframes' features only.
            img_l = images.u8(j) if online or j in refset else None
            if online and prev is not None:
                pj, pimg = prev
                if len(history) >= 2:
                    a, b = history[-2], history[-1]
                    D = T[b] @ invert(T[a])
                    # Constant velocity in time: the motion a -> b scaled to b -> j (frames may have been dropped).
                    s = (sweep.timestamps_s[j] - sweep.timestamps_s[b]) / max(
                        sweep.timestamps_s[b] - sweep.timestamps_s[a], 1e-9
                    )
                    T_pred = se3_power(D, s) @ T[b]
                else:
                    T_pred = T_init[j] @ invert(T_init[pj]) @ T[pj]
                Xs, us = [], []
                for ref in active.values():
                    if ref.X_stereo is None:
                        continue
                    m = ref.last_ok & np.all(np.isfinite(ref.X_stereo), axis=1)
                    Xs.append(ref.X_stereo[m])
                    us.append(ref.last_uv[m])
                if Xs and sum(len(x) for x in Xs) >= 12:
                    X = np.concatenate(Xs)
                    u0 = np.concatenate(us).astype(np.float32)
                    if len(X) > config.pose_seed_points:
                        # an even spread over the keyframes' points is plenty for a RANSAC seed
                        pick = np.round(np.linspace(0, len(X) - 1, config.pose_seed_points)).astype(np.int64)
                        X, u0 = X[pick], u0[pick]
                    u1, _ = tk.project_vehicle(L, T_pred, X)
                    # Translation-only LK at the tracking resolution: only a seed for this frame's pose.
                    lk, st, _ = cv2.calcOpticalFlowPyrLK(
                        pimg,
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
                    Tn, _n = pose_from_pnp(L, X[st], lk[st], T_pred, thresh)
                    T[j] = Tn if Tn is not None else T_pred
                else:
                    T[j] = T_pred
            if j in refset:
                uv = feature_fn(j, img_l, T[j])
                rays = tk.ref_rays(L, T[j], uv)
                X, ok = surface.intersect(rays.origin, rays.d[0])
                ok &= (X[:, 0] >= roi[0]) & (X[:, 0] <= roi[1]) & (X[:, 1] >= roi[2]) & (X[:, 1] <= roi[3])
                uv, X = uv[ok], X[ok]
                rays = tk.RefRays(rays.origin[ok], rays.d[:, ok], rays.step_px)
                if len(uv):
                    ids = np.arange(n_points, n_points + len(uv))
                    n_points += len(uv)
                    prior_pts.append(X)
                    ref_frame.append(np.full(len(uv), j))
                    tmpl = tk.templates(pyr_l, uv, klt.half_px, klt.finest_level)
                    active[j] = _Ref(
                        j,
                        pyr_l,
                        uv,
                        X,
                        tmpl,
                        ids,
                        set(targets.get(j, [])) | {j},
                        uv.copy(),
                        np.ones(len(uv), bool),
                        tk.tangent_points(surface, rays, X),
                    )
            buffer[j] = (pyr_l, pyr_r)
            for old in [k for k in buffer if k not in keep_back(j)]:
                del buffer[old]
            # A new keyframe first meets its own right image, then the buffered frames before it.
            order = ([j] if j in active else []) + [r for r in active if r != j]
            work, visited = [], []
            for r in order:
                ref = active[r]
                for t in sorted(ref.targets):
                    if t <= j and t in buffer:
                        work += jobs(ref, t, *buffer[t])
                        visited.append((ref, t))
            # The KLT calls of this frame are independent: two threads (numpy and cv2.remap release the
            # GIL); their bookkeeping then runs in the order of the list, as a sequential loop would.
            tried: dict[tuple[int, int], list[int]] = {}
            for (ref, t, cam_i, idx, _), res in zip(
                work, pool.map(lambda w: tk.track_fb(*w[4]), work), strict=True
            ):
                n = tried.setdefault((ref.frame, t), [0, 0])
                n[0] += idx.size
                n[1] += finish(ref, t, cam_i, idx, res)
            for (_r, t), (n_try, n_ok) in tried.items():
                prev_s = succ[t]
                succ[t] = n_ok / n_try if np.isnan(prev_s) else 0.5 * (prev_s + n_ok / n_try)
            for ref, t in visited:
                ref.targets.discard(t)
            for r in order:
                ref = active[r]
                # Targets that are no longer buffered (dropped frames) are given up.
                ref.targets = {t for t in ref.targets if t > j}
                if not ref.targets:
                    del active[r]
            prev = (j, img_l)
            history.append(j)
    P = n_points
    return (
        Tracks(
            obs.build(),
            np.concatenate(prior_pts) if prior_pts else np.zeros((0, 3)),
            np.concatenate(ref_frame) if ref_frame else np.zeros(0, np.int64),
            T,
            attempts,
            succ,
        )
        if P
        else Tracks(obs.build(), np.zeros((0, 3)), np.zeros(0, np.int64), T, attempts, succ)
    )


def track_sweep_parts(
    sweep: Sweep,
    images: Images,
    rig: Rig,
    surface: tk.PriorSurface,
    kept: np.ndarray,
    refs: np.ndarray,
    targets: dict[int, list[int]],
    feature_fn,
    T_init: np.ndarray,
    config: SurveyConfig,
    online: bool,
    roi: tuple[float, float, float, float],
    desc: str,
) -> Tracks:
    """``track_sweep`` with the keyframes cut into ``config.threads`` contiguous runs, one per thread.

    Each run tracks its own keyframes over the frames they reach, with its own on-line pose chain:
    a sweep's tracking is otherwise one sequential chain, each frame's pose waiting for the last.
    Where two runs meet, the frames between the first keyframe of the later run and the last target
    of the earlier one are tracked by both (features of both runs, as the single chain would have
    them), and the later chain is moved rigidly onto the earlier one there (its start has only the
    joint readings' pose). Merged, the tracks are the single chain's, with point ids renumbered.
    """
    parts = max(1, min(int(config.threads), len(refs) // 4))
    if parts == 1:
        return track_sweep(
            sweep, images, rig, surface, kept, refs, targets, feature_fn, T_init, config, online, roi, desc
        )
    from dataclasses import replace

    pos = {int(k): i for i, k in enumerate(kept)}
    # The first run (in this process, which also waits for the others and merges) gets the smaller
    # share of an odd count: on the standard sweep 6 + 5 keyframes took 0.89 / 0.65 s, 5 + 6 0.66 / 0.71 s.
    sizes = sorted(len(r) for r in np.array_split(np.asarray(refs), parts))
    runs = np.split(np.asarray(refs), np.cumsum(sizes)[:-1])
    sub = replace(config, threads=1)

    def one(i: int) -> tuple[Tracks, np.ndarray]:
        rr = runs[i]
        reach = [pos[int(r)] for r in rr] + [pos[t] for r in rr for t in targets.get(int(r), []) if t in pos]
        ks = kept[min(reach) : max(reach) + 1]
        # one progress bar (rich shows one live display at a time): the first run's
        tr = track_sweep(
            sweep,
            images,
            rig,
            surface,
            ks,
            rr,
            targets,
            feature_fn,
            T_init,
            sub,
            online,
            roi,
            desc if i == 0 else None,
        )
        return tr, ks

    if config.processes and _can_fork():
        # Threads share one GIL, and the KLT's bookkeeping between numpy calls holds it: two runs in
        # threads reached ~1.2x on 2 cores, in processes ~1.8x (their CPU seconds over the wall time).
        later = [_forked(lambda i=i: one(i)) for i in range(1, parts)]
        try:
            first = one(0)
            out = [first] + [wait() for wait in later]
        finally:
            for wait in later:
                wait.cancel()
    else:
        with ThreadPoolExecutor(max_workers=parts) as pool:
            out = list(pool.map(one, range(parts)))
    return _merge_tracks(out, T_init, online)


def _can_fork() -> bool:
    """Whether the later runs can go to forked processes: the platform forks, and this process may
    have children (a daemonic multiprocessing worker may not; it runs them in threads)."""
    import multiprocessing as mp

    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


@dataclass
class _Child:
    """A forked child computing one value (``_forked``)."""

    process: object
    conn: object

    def __call__(self):
        """Wait for the child and return its value (or raise its exception)."""
        try:
            kind, value = self.conn.recv()
        except EOFError:
            self.process.join()
            raise InspectError(
                f"a survey worker process died (exit code {self.process.exitcode}); "
                "rerun, or pass --threads 1 to run in one process"
            ) from None
        finally:
            self.conn.close()
        self.process.join()
        if kind == "err":
            raise value
        return value

    def cancel(self) -> None:
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()


def _forked(fn) -> _Child:
    """Run ``fn()`` in a forked child process, which inherits every array it needs without a copy.

    Its value (or exception) comes back pickled through a pipe; call the returned ``_Child`` to
    wait for it."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child() -> None:
        recv.close()
        try:
            out = ("ok", fn())
        except BaseException as e:  # noqa: BLE001  (handed to the parent, which raises it)
            out = ("err", e)
        try:
            send.send(out)
        except Exception as e:  # noqa: BLE001  (an exception that does not pickle)
            send.send(("err", InspectError(f"survey worker: {type(out[1]).__name__}: {out[1]} ({e})")))
        send.close()

    with warnings.catch_warnings():
        # Python 3.12+ warns about fork in a threaded process; nothing here holds a lock across it
        # (the decoding pool is shut down and the prefetching import has been joined).
        warnings.simplefilter("ignore", DeprecationWarning)
        proc = ctx.Process(target=child, daemon=True, name="survey run")
        proc.start()
    send.close()
    return _Child(proc, recv)


def _merge_tracks(parts: list[tuple[Tracks, np.ndarray]], T_init: np.ndarray, online: bool) -> Tracks:
    """One ``Tracks`` from those of consecutive runs of keyframes (``track_sweep_parts``)."""
    T = T_init.copy()
    done = np.zeros(len(T_init), bool)
    obs: list[Observations] = []
    offsets: list[int] = []
    prior, ref_frame = [], []
    off = 0
    succ = np.full((len(parts), len(T_init)), np.nan)
    for i, (tr, ks) in enumerate(parts):
        Tp = tr.T_track
        shared = ks[done[ks]]
        pts = tr.points_prior
        if online and shared.size:
            # the later chain onto the earlier one, on the frames both tracked (mean rigid motion);
            # its prior points (cast with its chain's poses) move with it
            D = T[shared] @ invert(Tp[shared])
            M = np.eye(4)
            M[:3, :3] = mean_rotation(D[:, :3, :3])
            M[:3, 3] = D[:, :3, 3].mean(axis=0)
            Tp = M @ Tp
            pts = pts @ M[:3, :3].T + M[:3, 3]
        elif online and i:
            log.warning(
                "tracking run %d shares no frame with the runs before it: its poses keep the readings' placement",
                i,
            )
        new = ks[~done[ks]]
        T[new] = Tp[new]
        done[ks] = True
        obs.append(tr.obs)
        offsets.append(off)
        prior.append(pts)
        ref_frame.append(tr.ref_frame)
        off += len(tr.points_prior)
        succ[i] = tr.frame_success
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: frames no run tracked into
        frame_success = np.nanmean(succ, axis=0)
    return Tracks(
        Observations.concat(obs, offsets),
        np.concatenate(prior),
        np.concatenate(ref_frame),
        T,
        sum(tr.attempts for tr, _ in parts),
        frame_success,
    )


# --------------------------------------------------------------------------------------------
# Gridding and outputs


# --------------------------------------------------------------------------------------------
# The stage


def run(
    site: Site | str | Path,
    rig: Rig | str | Path,
    prior: Dem | str | Path,
    out_dir: str | Path,
    config: SurveyConfig = SurveyConfig(),
    force: bool = False,
) -> SurveyResult:
    """Survey a site: poses, tracking, bundle adjustment, dense cloud, DEM; writes ``out_dir``.

    Parameters
    ----------
    site : a ``Site`` or site folder (survey/frames.csv and images).
    rig : the calibrated rig (cameras, stereo extrinsic, kinematic chain), or its rig.yaml.
    prior : the LiDAR prior DEM (``inspect prior``) or its path; any DEM with an ``elevation`` band.
    out_dir : folder to write (created atomically; must not exist unless ``force``).

    Returns
    -------
    SurveyResult

    Raises
    ------
    InputDataError
        Missing/unreadable images, size mismatch, rig without cameras.
    DegenerateCaptureError
        Too few frames, or too little texture to track and triangulate.

    Notes
    -----
    The multi-view survey splits its work ``config.threads`` ways: decoding threads, and runs of
    keyframes of which all but the first go to forked worker processes (``config.processes``; the
    caller's process must be allowed to fork). OpenCV's own thread pool is held at one thread
    meanwhile (and restored after), as its workers inside each call would only compete with them for
    the same cores (measured on 2 cores, tracking of the standard sweep: 2.45-2.83 s with, 2.25-2.36 s
    without).
    """
    n_cv = cv2.getNumThreads()
    if config.method == "multi-view" and config.threads > 1:
        cv2.setNumThreads(1)
    try:
        return _run(site, rig, prior, out_dir, config, force)
    finally:
        cv2.setNumThreads(n_cv)


def _run(site, rig, prior, out_dir, config: SurveyConfig, force: bool) -> SurveyResult:
    from ..rig import load_rig

    clock = SurveyClock()
    config.validate()
    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise ParameterError(f"output folder exists: {out_dir} (pass --force to replace it)")
    site = site if isinstance(site, Site) else load_site(site)
    prior_dem = prior if isinstance(prior, Dem) else read_dem(prior)
    with clock.stage("poses"):
        inputs = survey_inputs(site, rig, prior_dem, config)
    if config.method == "single-view":
        return run_single_view(inputs, out_dir, force, clock)
    sweep, surface, roi, T_kin, cov = (
        inputs.sweep,
        inputs.surface,
        inputs.roi,
        inputs.T_vehicle_left,
        inputs.pose_cov,
    )

    # The frames used, decoded once; blurred ones dropped.
    t0 = time.perf_counter()
    # One level below full resolution separates blurred from sharp frames best at both presets
    # (measured: blurred <= 0.46 x, sharp >= 0.75 x the median at 1280 px; 0.27 x vs 0.85 x at 320 px).
    level = klt_for(config.klt, rig.camera("left"), config.track_width_px).finest_level
    # laspy is needed by the last stage only: its import (0.06-0.14 s) runs beside the decoding
    prefetch = prefetch_imports()
    # Swing travel of every frame: the frame choice and the plans below space frames by it.
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    images, kept, blurred, examined = select_frames(sweep, level, config, travel)
    if blurred.size:
        log.warning("dropping %d motion-blurred frame(s): %s", blurred.size, blurred.tolist())
    if kept.size < 3:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {kept.size} sharp frame(s) among the {examined} examined; a survey needs at least 3"
        )
    # Decoding and the blur check are one step: each replacement of a blurred frame is decoded on demand.
    clock.record("decode", time.perf_counter() - t0)
    prefetch.join()  # before any fork (``track_sweep_parts``): no import may be half done in a child

    L = rig.camera("left")
    # Sparse tracks for the pose step.
    t0 = time.perf_counter()
    refs, targets = pose_plan(kept, travel[kept], config.keyframe_deg, config.window_deg)
    sp = track_sweep_parts(
        sweep,
        images,
        rig,
        surface,
        kept,
        refs,
        targets,
        FastFeatures.for_survey(config, L),
        T_kin,
        config,
        True,
        roi,
        "tracking",
    )
    clock.record("tracking", time.perf_counter() - t0)
    n_sparse = len(sp.points_prior)
    if n_sparse < 20 or len(sp.obs) < 60:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {n_sparse} features could be tracked (too little texture or overlap to triangulate)"
        )
    # Blur that the Laplacian missed shows up as a collapse of the tracking success.
    med_succ = np.nanmedian(sp.frame_success)
    collapsed = np.flatnonzero(sp.frame_success < 0.3 * med_succ)
    tracked = np.flatnonzero(np.isfinite(sp.frame_success))
    log.info(
        "tracking success per used frame: %s",
        dict(zip(tracked.tolist(), np.round(sp.frame_success[tracked], 2).tolist(), strict=True)),
    )
    obs = sp.obs
    if collapsed.size:
        log.warning("dropping %d frame(s) where tracking collapsed: %s", collapsed.size, collapsed.tolist())
        obs = obs.subset(~np.isin(obs.frame, collapsed))
        kept = np.setdiff1d(kept, collapsed)
        if kept.size < 3:
            raise DegenerateCaptureError(
                f"{sweep.frames_csv}: tracking collapsed in all but {kept.size} frame(s); a survey needs at least 3"
            )
    # Three robust (IRLS) iterations before the gate, not the library's five: from the readings' poses
    # (21-34 px rms) three already settle which observations are inliers. Measured on the four
    # standard scenes and the robust site: the same errors to 0.003 cm, BA 0.31 -> 0.25 s.
    bacfg = ba.BAConfig(backend=config.ba_backend, seed=config.seed, robust_iterations=3)
    # Points start from the tracking poses, moved rigidly onto the joint readings' poses on average
    # (the readings fix the absolute placement; the tracked chain the relative one).
    T_al = align_chain(sp.T_track, T_kin, kept)
    X0, valid = ba.triangulate(L, rig.camera("right"), T_al, rig.T("T_right_left"), obs, n_sparse)
    counts = np.bincount(obs.point, minlength=n_sparse)
    X0[~valid] = sp.points_prior[~valid]
    problem = _on_used_frames(
        BAProblem(L, rig.camera("right"), rig.T("T_right_left"), T_kin, cov, X0, obs), kept
    )
    t0 = time.perf_counter()
    dense_timing = 0.0
    if config.ba == "two-step":
        sel = np.flatnonzero(valid & (counts >= 3))
        res = ba.two_step(problem, bacfg, pose_points=sel if sel.size <= bacfg.pose_points else None)
        T_ref, _ = _place(
            _all_frames(res.T_vehicle_left, kept, T_kin),
            np.zeros((0, 3)),
            kept,
            T_kin,
            cov,
            sweep.timestamps_s,
        )
        clock.record("bundle_adjustment", time.perf_counter() - t0)
        t0 = time.perf_counter()
        dense = _dense(sweep, images, rig, surface, kept, travel[kept], T_ref, config, roi)
        dobs = dense.obs
        Xd0, dvalid = ba.triangulate(
            L, rig.camera("right"), T_ref, rig.T("T_right_left"), dobs, len(dense.points_prior)
        )
        Xd0[~dvalid] = np.nan
        Xd, covd, rms_d, inl_d = ba.refine_points(
            L, rig.camera("right"), T_ref, rig.T("T_right_left"), dobs, Xd0
        )
        dense_timing = time.perf_counter() - t0
        rms = dict(res.rms_px)
        rms["dense"] = rms_d
    else:
        t0d = time.perf_counter()
        dense = _dense(sweep, images, rig, surface, kept, travel[kept], T_al, config, roi)
        dense_timing = time.perf_counter() - t0d
        dobs = dense.obs
        off = n_sparse
        allobs = Observations.concat([obs, dobs], [0, off])
        Xd0, dvalid = ba.triangulate(
            L, rig.camera("right"), T_al, rig.T("T_right_left"), dobs, len(dense.points_prior)
        )
        Xd0[~dvalid] = np.nan
        t0 = time.perf_counter()
        full = BAProblem(L, rig.camera("right"), rig.T("T_right_left"), T_kin, cov, np.r_[X0, Xd0], allobs)
        res = ba.full_ba(_on_used_frames(full, kept), bacfg)
        T_ref, Xd = _place(
            _all_frames(res.T_vehicle_left, kept, T_kin),
            res.points[off:],
            kept,
            T_kin,
            cov,
            sweep.timestamps_s,
        )
        clock.record("bundle_adjustment", time.perf_counter() - t0)
        # The placement is a rigid motion: the points' covariances turn with it.
        G = (T_ref[kept[0]] @ invert(res.T_vehicle_left[0]))[:3, :3]
        covd = G @ res.point_cov[off:] @ G.T
        inl_d = res.inlier[len(obs) :]
        rms = dict(res.rms_px)
        rms["dense"] = res.rms_px.get("points")
    clock.record("dense", dense_timing)

    # Dense points: enough inlier views, a sane covariance, inside the ROI.
    t0 = time.perf_counter()
    Pd = len(Xd)
    views = np.bincount(dobs.point[inl_d], minlength=Pd)
    sz = np.sqrt(np.abs(covd[:, 2, 2]))
    keep = (
        np.all(np.isfinite(Xd), axis=1)
        & (views >= config.min_views)
        & np.isfinite(sz)
        & (sz <= config.max_point_sigma_m)
    )
    keep &= (Xd[:, 0] >= roi[0]) & (Xd[:, 0] <= roi[1]) & (Xd[:, 1] >= roi[2]) & (Xd[:, 1] <= roi[3])
    # Gross outliers against the prior (a mismatch that survived every check) cannot be right.
    dz_prior = Xd[:, 2] - surface.height(Xd[:, 0], Xd[:, 1])
    keep &= np.abs(dz_prior) < 0.5
    pts, szk = Xd[keep], sz[keep]
    if len(pts) < 10:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {len(pts)} dense points survived (too little texture or overlap)"
        )
    grid = Grid.covering(roi[0], roi[1], roi[2], roi[3], config.cell_m)
    dem = grid_points(pts, szk, grid)
    clock.record("dem", time.perf_counter() - t0)
    valid_cells = np.isfinite(dem.elevation)
    area = float(valid_cells.sum() * config.cell_m**2)
    # Frames not used (not chosen, blurred, collapsed): interpolated (by ``_place``).
    T_out = T_ref.copy()
    summary = {
        "method": "multi-view",
        "ba": config.ba,
        "ba_backend": res.backend,
        "frames": len(sweep),
        "frames_used": int(len(kept)),
        "frames_examined": int(examined),
        "blurred_frames": sorted(blurred.tolist() + collapsed.tolist()),
        "features": int(n_sparse),
        "tracks": int((np.bincount(obs.point, minlength=n_sparse) >= 2).sum()),
        "sparse_observations": int(len(obs)),
        "dense_tracks": int(Pd),
        "dense_observations": int(len(dobs)),
        "points": int(len(pts)),
        "residual_rms_px": rms,
        "area_m2": area,
        "cells": int(valid_cells.sum()),
        "cell_m": config.cell_m,
        "roi": list(roi),
        "patch_tracks": int(sp.attempts + dense.attempts),
        "config": to_jsonable(asdict(config)),
    }
    source = np.full(len(sweep), "interpolated", object)
    source[kept] = "refined"
    wall = write_survey(out_dir, SurveyOutputs(pts, szk, dem, T_out, source.tolist(), summary), clock, force)
    log.info(
        "survey: %d points, %.1f m2 in %.1f s (%.3f s/m2)",
        len(pts),
        area,
        wall,
        summary["s_per_m2"] or np.nan,
    )
    return SurveyResult(out_dir, T_out, pts, dem, summary)


def _dense(sweep, images, rig, surface, kept, travel_deg, T, config, roi) -> Tracks:
    refs, targets = dense_plan(kept, travel_deg, config.dense_keyframe_deg, config.dense_view_deg)
    L = rig.camera("left")
    klt = klt_for(config.dense_klt, L, config.track_width_px)
    uv = assign_cells(
        L,
        T[refs],
        surface,
        roi,
        config.cell_m,
        config.dense_patches_per_cell,
        (klt.half_px + 4) * 2**klt.finest_level,
    )
    cells = {int(r): u for r, u in zip(refs, uv, strict=True)}
    return track_sweep_parts(
        sweep,
        images,
        rig,
        surface,
        kept,
        refs,
        targets,
        DenseFeatures.for_survey(config, L, cells),
        T,
        config,
        False,
        roi,
        "dense tracking",
    )


def _on_used_frames(problem: BAProblem, used: np.ndarray) -> BAProblem:
    """The BA problem over the used frames only (frame ``used[i]`` becomes frame ``i``).

    The others have no observation, only their readings' prior, which holds them where they are:
    their poses come out as they went in, and the step's cost does not, since the reduced camera
    system is 6F x 6F over every frame of the sweep (140 where 13 are used)."""
    idx = np.full(len(problem.T_vehicle_left_init), -1, np.int64)
    idx[used] = np.arange(len(used))
    o = problem.obs
    if (idx[o.frame] < 0).any():
        raise ValueError(
            "observations on frames outside the used ones (a bug: they would map to another frame)"
        )
    return BAProblem(
        problem.left,
        problem.right,
        problem.T_right_left,
        problem.T_vehicle_left_init[used],
        problem.pose_prior_cov[used],
        problem.points_init,
        Observations(o.point, idx[o.frame], o.camera, o.uv_px, o.sigma_px),
    )


def _all_frames(T_used: np.ndarray, used: np.ndarray, T_kin: np.ndarray) -> np.ndarray:
    """Poses of every frame: the used ones' refined, the others' still at their readings (``_place``
    interpolates those)."""
    T = T_kin.copy()
    T[used] = T_used
    return T


def _place(
    T: np.ndarray, X: np.ndarray, used: np.ndarray, T_kin: np.ndarray, cov: np.ndarray, t_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sweep moved rigidly to where every frame's joint readings put it, the unused frames included.

    The bundle adjustment sees only the frames used (a third of the sweep): the others keep their
    readings' poses, and its gauge step (``ba.settle_gauge``) lets those pull the whole sweep back
    towards the readings of the used frames alone. But every frame's reading says where the sweep
    is (2 deg each, so 140 of them fix the yaw to 0.17 deg, the used 13 to 0.55): with the unused
    frames' poses interpolated from the refined ones, their readings count too.
    """
    return ba.settle_gauge(interpolate_poses(T, used, t_s), X, T_kin, cov)


# --------------------------------------------------------------------------------------------
# Baseline: single-view stereo (Table II's second row)
