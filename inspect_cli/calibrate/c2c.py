"""C2C: stereo camera intrinsics and the pair's extrinsic from checkerboard image pairs.

Per camera: corners (``findChessboardCornersSB``, classic detector + ``cornerSubPix`` as fallback), then
``calibrateCamera``; views whose reprojection RMS is far above the rest are reported and dropped, and the
camera is calibrated again without them. Then ``stereoCalibrate`` with the intrinsics fixed (this behaves
better than estimating everything at once, see docs/calibration.md), optionally followed by a joint
refinement of all parameters. The pair is the rig's (reference, other), ``left`` and ``right`` by default;
its ``T_<other>_<reference>`` (``T_right_left``) is OpenCV's (R, T): ``p_right = T_right_left @ p_left``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import CalibrationError, InputDataError, ParameterError
from ..geometry import invert, make_T, rotvec
from ..rig import BoomJoint, Rig, Transform, save_rig, transform_name
from . import _report
from .board import Board, T_from_rvec, board_pose
from .stereo_capture import DEFAULT_PAIR, StereoCorners, find_corners

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class C2CConfig:
    model: str = "radtan"
    """``radtan`` (pinhole, k1 k2 p1 p2 k3) or ``equidistant`` (pinhole fisheye, k1..k4)."""
    fix_k3: bool = True
    """Hold radtan k3 at 0: a 9x6 board rarely constrains it and a free k3 trades against k1, k2."""
    detector: str = "sb"
    """``sb`` (findChessboardCornersSB, classic as fallback) or ``classic`` only."""
    outlier_factor: float = 3.0
    """A view is an outlier when its RMS exceeds this many times the median view RMS ..."""
    outlier_min_px: float = 0.3
    """... and also exceeds this floor (so a very clean capture does not lose good views)."""
    min_views: int = 3
    """Fewest usable views per camera and stereo pairs."""
    refine: bool = True
    """After stereoCalibrate with fixed intrinsics, refine intrinsics and extrinsic jointly (radtan only).

    The stereo constraint ties the two cameras' board poses together, which pins the principal points
    better than either camera alone (0.46 -> 0.12 deg stereo rotation error on the tiny simulated capture)."""
    min_tilt_range_deg: float = 20.0
    """Warn when the board's tilt to the optical axis spans less than this over the views."""
    max_rms_px: float = 2.0
    """Refuse a result whose stereo or per-camera reprojection RMS is above this: a correct board
    definition gives well under 1 px (0.26 px on the real sample), a wrong board definition (corner counts, square size) far more."""


@dataclass(frozen=True)
class ViewStat:
    name: str
    camera: str
    rms_px: float
    used: bool
    tilt_deg: float = float("nan")
    detector: str = ""


@dataclass(frozen=True)
class C2CResult:
    cameras: dict[str, Camera]
    T_right_left: Transform
    """The pair's ``T_<other>_<reference>`` (named so for the default pair ``left``, ``right``)."""
    stereo_rms_px: float
    views: tuple[ViewStat, ...]
    """Per camera and view: reprojection RMS and whether it was used."""
    stereo_views: tuple[str, ...]
    warnings: tuple[str, ...]
    rig: Rig
    rig_path: Path | None
    report_path: Path | None
    intrinsics_std: dict = field(default_factory=dict)
    """Camera name -> 1-sigma of [fu, fv, pu, pv, distortion...] from calibrateCameraExtended (radtan only)."""

    def summary(self) -> dict:
        cams = [
            {
                "name": c.name,
                "intrinsics": list(c.intrinsics),
                "distortion_model": c.distortion_model,
                "distortion_coeffs": list(c.distortion_coeffs),
                "rms_px": c.rms_px,
                "intrinsics_std": self.intrinsics_std.get(c.name),
            }
            for c in self.cameras.values()
        ]
        T = self.T_right_left.matrix
        return {
            "cameras": cams,
            "stereo": {
                "rms_px": self.stereo_rms_px,
                "baseline_m": float(np.linalg.norm(T[:3, 3])),
                "T_right_left": _report.mat_list(T),
                "transform": self.T_right_left.name,
                "sigma": _report.sigma_summary(self.T_right_left.covariance),
                "views": len(self.stereo_views),
            },
            "dropped_views": [f"{v.camera}/{v.name}" for v in self.views if not v.used],
            "warnings": list(self.warnings),
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


def _camera_from_cv(
    name: str, K: np.ndarray, D: np.ndarray, size: tuple[int, int], model: str, rms: float
) -> Camera:
    d = np.asarray(D, float).ravel()
    coeffs = tuple(float(v) for v in (d[:4] if model == "equidistant" else d[:5]))
    return Camera(
        name=name,
        intrinsics=(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])),
        resolution=(int(size[0]), int(size[1])),
        distortion_model=model,
        distortion_coeffs=coeffs,
        rms_px=float(rms),
    )


def _view_rms(cam: Camera, obj: np.ndarray, uv: np.ndarray, T_cam_board: np.ndarray) -> float:
    p = obj @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    pr, _ = cam.project(p)
    return float(np.sqrt(np.mean(np.sum((pr - uv) ** 2, axis=1))))


def _calibrate_mono(obj: np.ndarray, uvs: list[np.ndarray], size: tuple[int, int], cfg: C2CConfig, name: str):
    """One camera: (Camera, list of T_cam_board, std of [fu fv pu pv dist...] or None)."""
    import cv2

    objs = [obj.astype(np.float32)] * len(uvs)
    ims = [u.astype(np.float32).reshape(-1, 1, 2) for u in uvs]
    if cfg.model == "equidistant":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        try:
            rms, K, D, rv, tv = cv2.fisheye.calibrate(
                [o.reshape(-1, 1, 3).astype(np.float64) for o in objs],
                [i.astype(np.float64) for i in ims],
                size,
                None,
                None,
                flags=flags,
                criteria=crit,
            )
        except cv2.error as err:
            raise CalibrationError(
                f"camera '{name}': fisheye calibration failed ({err.msg}); add views or try the radtan `model`"
            ) from err
        std = None
    else:
        flags = cv2.CALIB_FIX_K3 if cfg.fix_k3 else 0
        rms, K, D, rv, tv, std_i, _, _ = cv2.calibrateCameraExtended(objs, ims, size, None, None, flags=flags)
        std = std_i.ravel()[:9]
    cam = _camera_from_cv(name, K, D, size, cfg.model, rms)
    return cam, [T_from_rvec(r, t) for r, t in zip(rv, tv, strict=True)], std


def _tilt_deg(T_cam_board: np.ndarray) -> float:
    """Angle between the board normal and the camera's optical axis."""
    return float(np.degrees(np.arccos(np.clip(abs(T_cam_board[2, 2]), 0, 1))))


def _coverage_warnings(name: str, uvs: list[np.ndarray], size: tuple[int, int]) -> list[str]:
    w, h = size
    allc = np.concatenate(uvs)
    cells = np.zeros((3, 3), bool)
    ix = np.clip((allc[:, 0] / w * 3).astype(int), 0, 2)
    iy = np.clip((allc[:, 1] / h * 3).astype(int), 0, 2)
    cells[iy, ix] = True
    out = []
    names = {(0, 0): "top-left", (0, 2): "top-right", (2, 0): "bottom-left", (2, 2): "bottom-right"}
    empty = [n for (r, c), n in names.items() if not cells[r, c]]
    if empty:
        out.append(
            f"camera '{name}': no board corners in the {', '.join(empty)} of the image; add views there (distortion is least constrained at the frame corners)"
        )
    return out


@dataclass(frozen=True)
class MonoCalibration:
    """One camera calibrated alone, outlier views dropped."""

    camera: Camera
    poses: dict[str, np.ndarray] = field(repr=False)
    """Used view -> ``T_cam_board``."""
    views: list[ViewStat]
    """Every view with the board, used or dropped."""
    std: list[float] | None
    """1-sigma of [fu, fv, pu, pv, distortion...] (radtan only)."""


def calibrate_camera(
    found: StereoCorners, side: str, obj: np.ndarray, config: C2CConfig, warnings: list[str]
) -> MonoCalibration:
    """One camera from its views; views whose RMS is far above the rest are dropped and it is calibrated again."""
    det, size = found.corners[side], found.sizes[side]
    keys = sorted(det)
    if len(keys) < config.min_views:
        raise CalibrationError(
            f"camera '{side}': board found in only {len(keys)} images; need >= {config.min_views} (add views)"
        )
    cam, Ts, std = _calibrate_mono(obj, [det[k] for k in keys], size, config, side)
    rms = np.array([_view_rms(cam, obj, det[k], T) for k, T in zip(keys, Ts, strict=True)])
    thr = max(config.outlier_factor * float(np.median(rms)), config.outlier_min_px)
    bad = [k for k, r in zip(keys, rms, strict=True) if r > thr]
    if bad:
        warnings.append(
            f"camera '{side}': dropped {len(bad)} outlier view(s) {', '.join(bad)} (RMS above {thr:.3f} px)"
        )
        keep = [k for k in keys if k not in bad]
        if len(keep) < config.min_views:
            raise CalibrationError(
                f"camera '{side}': only {len(keep)} views left after dropping outliers; add views"
            )
        cam, Ts, std = _calibrate_mono(obj, [det[k] for k in keep], size, config, side)
        keys_used = keep
    else:
        keys_used = keys
    pose = dict(zip(keys_used, Ts, strict=True))
    views = []
    for k, r in zip(keys, rms, strict=True):
        r_final = _view_rms(cam, obj, det[k], pose[k]) if k in pose else float(r)
        views.append(
            ViewStat(
                k,
                side,
                r_final,
                k in pose,
                _tilt_deg(pose[k]) if k in pose else float("nan"),
                found.detector[(side, k)],
            )
        )
    warnings += _coverage_warnings(side, [det[k] for k in keys_used], size)
    tilts = np.array([_tilt_deg(T) for T in Ts])
    if tilts.max() - tilts.min() < config.min_tilt_range_deg:
        warnings.append(
            f"camera '{side}': board tilt spans only {tilts.min():.0f}-{tilts.max():.0f} deg; add views tilted 30-45 deg about both board axes (focal length and principal point need it)"
        )
    return MonoCalibration(cam, pose, views, None if std is None else [float(v) for v in std])


def calibrate_stereo(
    found: StereoCorners, cl: Camera, cr: Camera, keys: list[str], obj: np.ndarray, config: C2CConfig
) -> tuple[Camera, Camera, np.ndarray]:
    """``stereoCalibrate`` with the intrinsics fixed, then (radtan, ``refine``) all jointly from there.

    Returns the two cameras (refined or as given) and ``T_right_left``.
    """
    import cv2

    det, sizes = found.corners, found.sizes
    a, b = found.cameras
    objs = [obj.astype(np.float32)] * len(keys)
    L = [det[a][k].astype(np.float32).reshape(-1, 1, 2) for k in keys]
    R = [det[b][k].astype(np.float32).reshape(-1, 1, 2) for k in keys]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    if config.model == "equidistant":
        o64 = [o.reshape(-1, 1, 3).astype(np.float64) for o in objs]
        out = cv2.fisheye.stereoCalibrate(
            o64,
            [x.astype(np.float64) for x in L],
            [x.astype(np.float64) for x in R],
            cl.K,
            cl.D,
            cr.K,
            cr.D,
            sizes[a],
            flags=cv2.fisheye.CALIB_FIX_INTRINSIC,
            criteria=crit,
        )
        Rrl, Trl = out[5], out[6]
    else:
        flags = cv2.CALIB_FIX_INTRINSIC
        out = cv2.stereoCalibrateExtended(
            objs, L, R, cl.K, cl.D, cr.K, cr.D, sizes[a], None, None, flags=flags, criteria=crit
        )
        Rrl, Trl = out[5], out[6]
        if config.refine:
            fl = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_K3 if config.fix_k3 else 0)
            out = cv2.stereoCalibrateExtended(
                objs, L, R, cl.K, cl.D, cr.K, cr.D, sizes[a], Rrl, Trl, flags=fl, criteria=crit
            )
            cl = _camera_from_cv(a, out[1], out[2], sizes[a], "radtan", cl.rms_px)
            cr = _camera_from_cv(b, out[3], out[4], sizes[b], "radtan", cr.rms_px)
            Rrl, Trl = out[5], out[6]
    return cl, cr, make_T(np.asarray(Rrl), np.asarray(Trl).ravel())


def stereo_errors(
    found: StereoCorners, cl: Camera, cr: Camera, T_rl: np.ndarray, keys: list[str], obj: np.ndarray
) -> tuple[Transform, float, dict[str, float]]:
    """``T_right_left`` with its covariance, the stereo RMS (px), and each camera's RMS with its own board poses."""
    det = found.corners
    a, b = found.cameras
    # Stereo RMS over both images with the left board poses re-solved under the final intrinsics and
    # carried to the right camera by T_right_left.
    sq_err = []
    sq_side: dict[str, list[np.ndarray]] = {a: [], b: []}
    rel = []
    for k in keys:
        T_lb = board_pose(cl, obj, det[a][k])
        T_rb = board_pose(cr, obj, det[b][k])
        rel.append(T_rb @ invert(T_lb))
        pl, _ = cl.project(obj @ T_lb[:3, :3].T + T_lb[:3, 3])
        T_rb_s = T_rl @ T_lb
        pr, _ = cr.project(obj @ T_rb_s[:3, :3].T + T_rb_s[:3, 3])
        pr_own, _ = cr.project(obj @ T_rb[:3, :3].T + T_rb[:3, 3])
        e_l = np.sum((pl - det[a][k]) ** 2, axis=1)
        sq_err += [e_l, np.sum((pr - det[b][k]) ** 2, axis=1)]
        # Per-camera RMS: each camera with its own board pose (what calibrateCamera reports).
        sq_side[a].append(e_l)
        sq_side[b].append(np.sum((pr_own - det[b][k]) ** 2, axis=1))
    stereo_rms = float(np.sqrt(np.mean(np.concatenate(sq_err))))
    # Covariance from the spread of the per-view relative poses: each view is one independent estimate,
    # the joint solution is close to their mean, so its covariance is about their scatter / N.
    rel_a = np.array(rel)
    d = np.concatenate([rotvec(rel_a[:, :3, :3] @ T_rl[:3, :3].T), rel_a[:, :3, 3] - T_rl[:3, 3]], axis=1)
    cov = np.cov(d.T) / len(keys)
    tr = Transform(
        transform_name(b, a), T_rl, covariance=cov, rms=stereo_rms, rms_unit="px", source="c2c", frames=(b, a)
    )
    return tr, stereo_rms, {side: float(np.sqrt(np.mean(np.concatenate(v)))) for side, v in sq_side.items()}


def _with_calibration(cam: Camera, mono: MonoCalibration, rms_px: float, config: C2CConfig) -> Camera:
    """The camera with its ``calibration`` record (views, detector, 1-sigma) and, refined, its joint RMS."""
    extra = {
        "calibration": {
            "source": "c2c",
            "views": len(mono.poses),
            "detector": config.detector,
            "refined": config.refine,
        }
    }
    if mono.std is not None:
        # From the per-camera solve; the joint refinement can only tighten them.
        extra["calibration"]["intrinsics_std"] = mono.std[:4]
        extra["calibration"]["distortion_std"] = mono.std[4:]
    if config.refine and config.model == "radtan":
        cam = replace(cam, rms_px=rms_px)
    return replace(cam, extra=extra)


def _c2c_rig(rig: Rig | None, cams: dict[str, Camera], tr: Transform) -> Rig:
    """``rig`` with the two cameras and the pair's transform replaced, or a c2c-only rig."""
    if rig is not None:
        for cam in cams.values():
            rig = rig.with_camera(cam)
        return rig.with_transform(tr)
    return Rig(
        cameras=dict(cams),
        transforms={tr.name: tr},
        boom_joint=BoomJoint((0.0, 0.0, 0.0), (0.0, -1.0, 0.0), 0.0, source="unknown"),
        name="c2c",
        notes="c2c-only rig: cameras and T_right_left calibrated; boom_joint is a placeholder (source 'unknown'), no LiDARs or boom mounts.",
    )


def run(
    capture_dir: str | Path,
    board: Board,
    rig: Rig | None = None,
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
    config: C2CConfig = C2CConfig(),
) -> C2CResult:
    """Calibrate the stereo pair from the image pairs in ``capture_dir``.

    Parameters
    ----------
    capture_dir
        Folder with ``<ref>/`` and ``<other>/`` images (or ``<ref>*``/``<other>*`` files) of the rig's stereo
        pair (``left``, ``right`` without a rig), see :func:`~inspect_cli.calibrate.stereo_capture.find_image_pairs`.
    board
        The checkerboard (inner corners, square size).
    rig
        Rig to update (the stereo pair's cameras and ``T_<other>_<ref>`` are replaced). When None, a c2c-only
        rig is made: the two cameras, ``T_right_left`` and a placeholder boom joint with source ``unknown``.
    out_rig
        Where to write the rig (atomically); None writes nothing.
    report_dir
        Folder for ``c2c.json``, ``c2c_views.png`` and ``c2c_coverage.png``; None writes no report.
    """
    if config.model not in ("radtan", "equidistant"):
        raise ParameterError(f"`model` {config.model}: use radtan or equidistant")
    pair = DEFAULT_PAIR
    if rig is not None:
        rig.needs("c2c", cameras=2)
        rig.needs("c2c", stereo=True)
        pair = rig.stereo_pair
    a, b = pair
    warnings: list[str] = []
    obj = board.object_points()
    found = find_corners(Path(capture_dir), board, config.detector, warnings, pair)
    mono = {side: calibrate_camera(found, side, obj, config, warnings) for side in pair}
    stereo_keys = [k for k in found.both if k in mono[a].poses and k in mono[b].poses]
    if len(stereo_keys) < config.min_views:
        raise CalibrationError(
            f"board found in both cameras in only {len(stereo_keys)} usable pairs; need >= {config.min_views} (add pairs)"
        )
    sizes = found.sizes
    if sizes[a] != sizes[b]:
        raise InputDataError(
            f"{capture_dir}: {a} images are {sizes[a][0]}x{sizes[a][1]} but {b} images are {sizes[b][0]}x{sizes[b][1]}"
        )
    cl, cr, T_rl = calibrate_stereo(found, mono[a].camera, mono[b].camera, stereo_keys, obj, config)
    tr, stereo_rms, rms_side = stereo_errors(found, cl, cr, T_rl, stereo_keys, obj)
    cams = {
        side: _with_calibration(cam, mono[side], rms_side[side], config) for side, cam in ((a, cl), (b, cr))
    }
    worst = max(stereo_rms, *(c.rms_px for c in cams.values()))
    if not worst <= config.max_rms_px:  # also catches NaN
        raise CalibrationError(
            f"{capture_dir}: reprojection RMS {worst:.2f} px is far above a good calibration's (< {config.max_rms_px} px):"
            " check `board` (inner corners COLSxROWS, not squares) against the printed board"
        )
    new_rig = _c2c_rig(rig, cams, tr)
    rig_path = save_rig(new_rig, out_rig) if out_rig is not None else None
    stds = {side: m.std for side, m in mono.items() if m.std is not None}
    res = C2CResult(
        cameras=dict(cams),
        T_right_left=tr,
        stereo_rms_px=stereo_rms,
        views=tuple(v for m in mono.values() for v in m.views),
        stereo_views=tuple(stereo_keys),
        warnings=tuple(warnings),
        rig=new_rig,
        rig_path=rig_path,
        report_path=None,
        intrinsics_std={k: v[:4] for k, v in stds.items()},
    )
    for w in warnings:
        log.warning(w)
    if report_dir is not None:
        res = replace(res, report_path=_write_report(Path(report_dir), res, found.corners, sizes, config))
    return res


def _write_report(d: Path, res: C2CResult, det, sizes, cfg: C2CConfig) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    data = res.summary()
    data["views"] = [
        {
            "name": v.name,
            "camera": v.camera,
            "rms_px": v.rms_px,
            "used": v.used,
            "tilt_deg": v.tilt_deg,
            "detector": v.detector,
        }
        for v in res.views
    ]
    data["config"] = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    names = sorted({v.name for v in res.views})
    series = {}
    for cam in det:
        m = {v.name: v.rms_px for v in res.views if v.camera == cam}
        series[cam] = np.array([m.get(n, np.nan) for n in names])
    _report.plot_bars(
        d / "c2c_views.png", names, series, "reprojection RMS (px)", "C2C per-view reprojection error"
    )
    used = {cam: [det[cam][v.name] for v in res.views if v.camera == cam and v.used] for cam in det}
    _report.plot_coverage(d / "c2c_coverage.png", used, sizes)
    return _report.write_json(d / "c2c.json", data)
