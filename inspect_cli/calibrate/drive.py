"""The GNSS antenna's heading offset on the cabin from a straight drive of the tracks, seen by GNSS and the cameras.

A swing cannot see the baseline's heading offset against the cameras (docs/calibration.md, observability).
A straight drive with the cabin held still can, from three directions in the site frame:

- the *course*: the primary antenna's fixes move along the vehicle's x axis, so their line's direction
  is the vehicle's yaw ``psi`` (whatever the lever arm);
- the *baseline*: the dual-antenna heading is the azimuth of the cabin's baseline, ``psi + theta + h``
  with ``theta`` the cabin's true swing angle and ``h`` the heading offset;
- the *cameras*: the direction of travel in the reference camera's frame (the translation of its
  essential matrix between frames of the textured ground) turned into the vehicle frame by the rig's
  chain at each frame's readings is ``Rz(-delta) x`` where ``delta`` is the error of the rig's camera
  yaw about the swing axis at those readings; so ``theta = reading + swing_offset + delta`` is the
  cabin's swing angle *as the rig's camera chain places the cameras*, free of the reading's noise.

So ``h = baseline - psi - theta``, in the rig's camera chain: the survey's azimuth in site coordinates
(placed by the same chain and the same fit) then follows the cameras, and neither the swing encoder's
offset nor a yaw error of the cabin frame (both in ``theta``) matters for it. The swing offset itself,
``theta - reading``, is reported with the readings' noise (2 deg per reading averages slowly) and is not
written: with a GNSS placement it cancels (placement.py).

Sigmas: the course from the fixes' scatter across its line (a-posteriori), the heading as placement.py
takes it (the fixes' stated sigma with its white part averaged out: the bias does not average), the
cameras from the scatter of the frame pairs' directions. The RTK bias's drift over a ten-second drive
(a few mm) is not in the course's sigma.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError, InputDataError
from ..io.gnss import GnssFixes, read_gnss
from ..io.tables import read_frames
from ..kinematics import T_vehicle_sensor, joints_from_readings
from ..placement import with_antenna_sigmas_k
from ..rig import Rig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DriveConfig:
    """What a usable drive is, and how its frames are paired."""

    min_length_m: float = 2.0
    """Shortest drive: the course's direction is the fixes' scatter over the length (1 cm over 2 m: 0.3 deg)."""
    max_lateral_m: float = 0.05
    """Largest RMS of the fixes across the course's line: beyond it the drive is not straight (a turn of
    radius R over L strays ``L^2 / (2 R sqrt(180))``: 6 cm for 10 m over 4 m; a white RTK fix 1 cm). Gentler
    turns show in the heading (``max_heading_change_deg``)."""
    max_heading_change_deg: float = 1.0
    """Largest change of the dual-antenna heading over the drive (its 5-95 % range): the cabin or the tracks
    turned beyond it."""
    min_rtk_fixes: int = 10
    """Fewer RTK-class fixes than this cannot give the course."""
    frame_step: int = 2
    """Pairs of frames ``(k, k + step)``: a longer baseline between them gives a sharper direction."""
    max_camera_yaw_deg: float = 10.0
    """Largest turn between the cameras' direction of travel and the rig's x axis: beyond it the rig is
    the wrong one or the tracks did not drive straight ahead."""
    min_pairs: int = 3
    """Fewer usable frame pairs than this give no sigma."""


@dataclass(frozen=True)
class DriveResult:
    """What the drive determines (angles counter-clockwise about the site's and the cabin's vertical)."""

    heading_offset_deg: float
    """The baseline's direction in the cabin frame, as ``T_cabin_gnss``'s x axis (CAD: 90)."""
    heading_offset_sigma_deg: float
    """1-sigma of it: the course, the heading and the cameras combined."""
    swing_offset_deg: float
    """The swing encoder's offset as the cameras see it (``theta - mean reading``); not written to the rig."""
    swing_offset_sigma_deg: float
    """1-sigma of it: the readings' noise over the frames and the cameras'."""
    course_azimuth_deg: float
    """The vehicle's x axis in the site, clockwise from grid north."""
    sigmas_deg: dict
    """1-sigma of the three parts: ``course``, ``heading``, ``cameras``."""
    length_m: float
    """How far the antenna moved along the course."""
    lateral_rms_m: float
    """RMS of the fixes across the course's line."""
    fixes_used: int
    pairs_used: int
    gnss_csv: Path
    frames_csv: Path

    def summary(self) -> dict:
        return {
            "heading_offset_deg": self.heading_offset_deg,
            "heading_offset_sigma_deg": self.heading_offset_sigma_deg,
            "swing_offset_deg": self.swing_offset_deg,
            "swing_offset_sigma_deg": self.swing_offset_sigma_deg,
            "course_azimuth_deg": self.course_azimuth_deg,
            "sigmas_deg": dict(self.sigmas_deg),
            "length_m": self.length_m,
            "lateral_rms_m": self.lateral_rms_m,
            "fixes_used": self.fixes_used,
            "pairs_used": self.pairs_used,
            "gnss_csv": str(self.gnss_csv),
            "frames_csv": str(self.frames_csv),
        }


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Course:
    """The vehicle's yaw from the antenna's line over the drive."""

    yaw_rad: float
    """Counter-clockwise from the site's x (east)."""
    sigma_rad: float
    length_m: float
    lateral_rms_m: float


def fit_course(fixes: GnssFixes, units_per_m: float, config: DriveConfig) -> Course:
    """The course from the RTK fixes' horizontal positions (a line through them, oriented by time)."""
    xy = fixes.enh[:, :2] / units_per_m
    c = xy - xy.mean(0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    u = vt[0]
    if np.dot(xy[-1] - xy[0], u) < 0:
        u = -u
    along = c @ u
    lateral = c @ np.array([-u[1], u[0]])
    length = float(np.ptp(along))
    rms = float(np.sqrt(np.mean(lateral**2)))
    where = fixes.path
    if length < config.min_length_m:
        raise DegenerateCaptureError(
            f"{where}: the antenna moved {length:.2f} m over the drive; a straight drive of at least "
            f"{config.min_length_m:g} m is needed for the course (drive further with the cabin held still)"
        )
    if rms > config.max_lateral_m:
        raise DegenerateCaptureError(
            f"{where}: the fixes stray {100 * rms:.1f} cm RMS from a straight line (at most "
            f"{100 * config.max_lateral_m:g} cm): the drive is not straight; drive straight ahead on firm ground"
        )
    sigma = rms / math.sqrt(float(np.sum(along**2)))
    return Course(math.atan2(u[1], u[0]), sigma, length, rms)


def baseline_yaw(fixes: GnssFixes, config: DriveConfig) -> tuple[float, float]:
    """The baseline's mean yaw (rad, counter-clockwise from east) and its 1-sigma over the drive.

    The stated sigma holds the heading's white noise and its slowly varying error; the white part (the
    headings' scatter) averages over the fixes, the rest does not (as placement.py takes it).
    """
    has = np.isfinite(fixes.heading_deg)
    if has.sum() < config.min_rtk_fixes:
        raise DegenerateCaptureError(
            f"{fixes.path}: {int(has.sum())} RTK fixes with a heading; a dual-antenna heading on at least "
            f"{config.min_rtk_fixes} is needed for the heading offset"
        )
    yaw = np.radians(90.0 - fixes.heading_deg[has])
    m = float(np.angle(np.mean(np.exp(1j * yaw))))
    r = np.angle(np.exp(1j * (yaw - m)))
    lo, hi = np.percentile(np.degrees(r), [5, 95])
    if hi - lo > config.max_heading_change_deg:
        raise DegenerateCaptureError(
            f"{fixes.path}: the heading changes {hi - lo:.2f} deg over the drive (at most "
            f"{config.max_heading_change_deg:g}): the tracks turned or the cabin swung; drive straight, cabin held"
        )
    white = float(np.sqrt(np.mean(r**2)))
    stated = math.radians(float(np.median(fixes.sigma_heading_deg[has])))
    sigma = math.sqrt(max(stated**2 - white**2, 0.0) + white**2 / has.sum())
    return m, sigma


def translation_direction(x0: np.ndarray, x1: np.ndarray, noise: float, rounds: int = 4) -> np.ndarray | None:
    """The direction (sign free, unit) of a camera's pure translation from matches ``(N, 2)`` of normalised
    coordinates, or None when too few agree.

    With no rotation between the frames (the cabin held, the tracks on firm level ground) the epipolar
    constraint is linear in the translation, ``t . (x0 x x1) = 0``: its least-squares null vector,
    refitted without the matches beyond 3 robust sigmas of the residuals (``noise``: one pixel, normalised;
    a tenth of it floors that sigma). A free rotation would trade against the sideways direction (a ground plane
    at similar depths shows a small yaw and a sideways shift alike), which is the very direction sought.
    """
    a = np.cross(np.c_[x0, np.ones(len(x0))], np.c_[x1, np.ones(len(x1))])
    n = np.linalg.norm(a, axis=1)
    keep = n > 1e-9
    t = None
    for _ in range(rounds):  # a few reweighting rounds
        if keep.sum() < 20:
            return None
        an = a[keep] / n[keep, None]
        t = np.linalg.svd(an, full_matrices=False)[2][-1]
        r = np.abs(a @ t) / np.maximum(n, 1e-12)
        scale = max(1.4826 * float(np.median(r[keep])), 0.1 * noise)  # robust sigma, floored at 0.1 px
        keep = (r < 3 * scale) & (n > 1e-9)
    return t


def camera_directions(
    frames_dir: Path, table, rig: Rig, camera: str, config: DriveConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame pair's direction of travel ``(P, 3)`` in the vehicle frame as the rig places frame k's
    camera (unit vectors), and the pairs' first frames ``(P,)``."""
    cam = rig.camera(camera)
    files = table[f"image_{camera}"]
    imgs = []
    for f in files:
        p = frames_dir / f
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputDataError(f"{p}: not a readable image (listed in {table.path})")
        imgs.append(img)
    readings = np.c_[[table[c] for c in ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")]].T
    T_vc = T_vehicle_sensor(rig, joints_from_readings(rig, *readings.T), camera)
    dirs, first = [], []
    for k in range(len(imgs) - config.frame_step):  # a handful of pairs, each a small solve
        a, b = imgs[k], imgs[k + config.frame_step]
        p0 = cv2.goodFeaturesToTrack(a, 600, 0.01, 6)
        if p0 is None or len(p0) < 30:
            continue
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(21, 21), maxLevel=3)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, winSize=(21, 21), maxLevel=3)
        ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(back - p0, axis=2)[:, 0] < 0.3)
        if ok.sum() < 30:
            continue
        x0 = cam.undistort_normalized(p0[ok, 0].astype(np.float64))
        x1 = cam.undistort_normalized(p1[ok, 0].astype(np.float64))
        c = translation_direction(x0, x1, 1.0 / cam.intrinsics[0])
        if c is None:
            continue
        d = T_vc[k, :3, :3] @ c
        d = d if d[0] >= 0 else -d  # the drive is straight ahead: along the vehicle's +x
        dirs.append(d / np.linalg.norm(d))
        first.append(k)
    return np.array(dirs).reshape(-1, 3), np.array(first, int)


def solve_drive(
    drive_dir: Path, rig: Rig, units_per_m: float, config: DriveConfig = DriveConfig()
) -> DriveResult:
    """The heading offset (and the camera-seen swing offset) from a drive capture folder.

    Parameters
    ----------
    drive_dir : calibration/drive/ with frames.csv (readings, images) and gnss.csv (site units).
    rig : the rig whose camera chain the offset is found in (its ``T_cabin_gnss`` is not used).
    units_per_m : site units per metre of the site CRS.
    config : what a usable drive is.
    """
    drive_dir = Path(drive_dir)
    gpath = drive_dir / "gnss.csv"
    fpath = drive_dir / "frames.csv"
    # The sigmas the rig's antenna declares win over gnss.csv's, as in the survey's placement.
    fixes = with_antenna_sigmas_k(read_gnss(gpath), rig, units_per_m)
    rtk = fixes.rtk
    if rtk.sum() < config.min_rtk_fixes:
        kinds = ", ".join(sorted(set(np.asarray(fixes.fix)[~rtk].tolist()))) or "none"
        raise DegenerateCaptureError(
            f"{gpath}: {int(rtk.sum())} of {len(fixes)} fixes are RTK-class (the others: {kinds}); the drive "
            f"needs at least {config.min_rtk_fixes} RTK fixed or float fixes: repeat it with RTK corrections"
        )
    if (~rtk).any():
        log.warning("%s: %d fixes without RTK are left out", gpath, int((~rtk).sum()))
    use = fixes.subset(rtk)
    course = fit_course(use, units_per_m, config)
    yaw_b, s_b = baseline_yaw(use, config)
    ref = rig.stereo_pair[0] if rig.stereo_pair else next(iter(rig.cameras))
    table = read_frames(fpath, (ref,))
    d, first = camera_directions(drive_dir, table, rig, ref, config)
    if len(d) < config.min_pairs:
        raise DegenerateCaptureError(
            f"{fpath}: {len(d)} frame pairs give a direction of travel (at least {config.min_pairs}): the "
            "cameras must see textured ground throughout the drive"
        )
    delta = -np.arctan2(d[:, 1], d[:, 0])  # the rig's camera yaw error about the swing axis, per pair
    if np.max(np.abs(np.degrees(delta))) > config.max_camera_yaw_deg:
        raise DegenerateCaptureError(
            f"{fpath}: the cameras' direction of travel is {np.max(np.abs(np.degrees(delta))):.1f} deg off the "
            f"rig's x axis (at most {config.max_camera_yaw_deg:g}): the tracks did not drive straight ahead, "
            "or the rig is not this machine's"
        )
    reading = np.radians(np.asarray(table["swing_deg"], np.float64)[first])
    theta = reading + math.radians(rig.arm.swing_offset_deg) + delta
    th = float(np.angle(np.mean(np.exp(1j * theta))))
    s_cam = float(np.std(theta - th, ddof=1)) / math.sqrt(len(theta))
    h = _wrap(yaw_b - course.yaw_rad - th)
    s_h = math.sqrt(course.sigma_rad**2 + s_b**2 + s_cam**2)
    sw = np.radians(np.asarray(table["swing_deg"], np.float64))
    off = _wrap(th - float(np.mean(sw)))
    s_off = math.hypot(s_cam, math.radians(rig.joint_sigmas_deg[0]) / math.sqrt(len(sw)))
    deg = math.degrees
    return DriveResult(
        heading_offset_deg=deg(h),
        heading_offset_sigma_deg=deg(s_h),
        swing_offset_deg=deg(off),
        swing_offset_sigma_deg=deg(s_off),
        course_azimuth_deg=(90.0 - deg(course.yaw_rad)) % 360.0,
        sigmas_deg={"course": deg(course.sigma_rad), "heading": deg(s_b), "cameras": deg(s_cam)},
        length_m=course.length_m,
        lateral_rms_m=course.lateral_rms_m,
        fixes_used=len(use),
        pairs_used=len(d),
        gnss_csv=gpath,
        frames_csv=fpath,
    )
