"""The survey's options and its result (defaults and the measurements behind them in docs/survey.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..io.dem import Dem
from .klt.affine import KltConfig

METHODS = ("multi-view", "single-view")
"""Values of ``SurveyConfig.method``."""
BA_MODES = ("two-step", "full")
"""Values of ``SurveyConfig.ba``."""


@dataclass(frozen=True)
class SurveyConfig:
    """Options of the survey (defaults and their reasons in docs/survey.md)."""

    method: str = "multi-view"
    """``multi-view`` (the sweep, the paper's method) or ``single-view`` (one stereo pair, SGBM)."""
    ba: str = "two-step"
    """``two-step`` (the paper's) or ``full`` (joint BA of poses and all points, Table I's baseline)."""
    ba_backend: str = "numpy"
    """Step-one solver passed to ``ba.BAConfig.backend``."""
    features_per_image: int = 300
    """FAST corners per keyframe for the pose step (grid-bucketed)."""
    fast_threshold: int = 10
    """FAST's intensity threshold (grey levels at the tracking resolution)."""
    frame_step_deg: float = 6.0
    """Use a frame every this many degrees of swing (0: every frame), 11 of the standard sweep's 140
    (plus the two ``end_guard_deg`` frames). The other frames are neither decoded nor tracked; their
    poses are interpolated. Every patch is predicted from the prior, so a frame 6 degrees on is as
    easy to track into as the next one, and the longer baselines fix points and poses better:
    measured on the four standard scenes against 1.5 degrees (41 frames), the aligned errors stayed
    within 0.03 cm (better on smooth-slope and flat, 0.133 -> 0.162 cm median on crater-slope) in
    about half the wall time (docs/survey.md). A blurred frame is replaced by a sharp neighbour."""
    end_guard_deg: float = 1.5
    """The frames this far in from the first and the last are used too: the ground at the outer
    edge of the sweep's first and last images leaves the view within a few degrees, and these
    frames give it its third view (without them, 2.5 m2 of smooth-slope's 26 m2 was lost)."""
    keyframe_deg: float = 6.0
    """A keyframe every this many degrees of swing (every used frame at the default step)."""
    window_deg: float = 12.0
    """A keyframe's features are tracked into the frames within this swing angle after it (two)."""
    dense_keyframe_deg: float = 8.0
    """Keyframe spacing of the dense step: each keyframe's grid covers its own stretch of ground (the
    image's footprint spans about 60 degrees of swing, so 8 degrees gives every spot several keyframes)."""
    dense_view_deg: tuple[float, ...] = (-8.0, -4.0, 4.0, 8.0)
    """Swing angles, relative to the keyframe, of the frames each dense patch is tracked into (plus the
    keyframe's right image). Wider angles give longer baselines (4 degrees ~ 0.25 m, the stereo baseline)."""
    dense_patches_per_cell: int = 1
    """Dense patches per DEM cell, each from another keyframe: every cell's centre is tracked from the
    keyframe(s) that see it closest to the image centre (``assign_cells``)."""
    pose_seed_points: int = 200
    """At most this many of the previous frame's stereo points are followed by LK into a new frame for
    its PnP seed pose (all ~600 of them took 12 % of the pose step's time for no better a seed)."""
    dense_min_eig_ratio: float = 0.3
    """Patches whose structure tensor's smaller eigenvalue (cv2.cornerMinEigenVal) is below this times the
    image's median are too textureless to track."""
    klt: KltConfig = field(default_factory=lambda: KltConfig(half_px=5, levels=3, fb_px=0.0))
    """KLT of the pose step (predictions off by the on-line pose error: three pyramid levels). 11 x 11
    patches: a FAST corner is well localised by its own neighbourhood (15 x 15 gave the same errors
    on all four scenes for 20-30 % more tracking), unlike the dense step's grid patches. No
    forward-backward check: the NCC, warp and shift gates, PnP's RANSAC and step one's robust gate
    already reject what it would; measured on the four standard scenes and the robust one, the
    errors were the same to 0.003 cm with and without it, and the check doubled the KLT work
    (pose-step tracking 0.45-0.68 s with it, 0.36-0.47 s without)."""
    dense_klt: KltConfig = field(
        default_factory=lambda: KltConfig(half_px=7, levels=1, iterations=5, fb_px=0.0, eps_px=0.05)
    )
    """KLT of the dense step, 15 x 15 patches (11 x 11 on crater-slope: aligned std 0.31 -> 0.42 cm),
    stopping once a patch moves less than 0.05 px of the tracking level (0.02 px took 20 % longer
    for the same errors: the last steps of a converged patch are remap's 1/32 px jitter).
    Predictions from the refined poses and the prior are within a pixel or
    two (median 0.14 px, max 3 px on uneven-slope), inside the basin of the tracking level alone, so
    coarser levels only cost time. No forward-backward check: each dense point is tracked into its
    keyframe's right image and the neighbouring frames' images and kept only with three inlier views of the point-only BA's robust gate; with the
    check on, the same points survived (36,410 of 37,000 on uneven-slope, identical errors) at twice
    the cost."""
    track_width_px: int = 640
    """Images are tracked at the pyramid level closest to this width (level 1 for 1280 px): the
    simulated soil's texture is smooth at the pixel scale of 1280 x 720, where full-resolution
    patches see mostly sensor noise (NCC ~0.5); at half resolution the same patch size has half
    the noise and NCC ~0.99, and costs a quarter. ``levels`` of the KLT configs count from there."""
    sigma_floor_px: float = 0.05
    """Lower bound on a measurement's sigma (the KLT's own estimate is optimistic on clean patches)."""
    blur_ratio: float = 0.6
    """A frame whose variance of the Laplacian (at half resolution) is below this times the local median
    of the sweep (15 frames) is blurred."""
    cell_m: float = 0.05
    """DEM cell edge."""
    min_views: int = 3
    """A dense point needs inlier observations in this many images."""
    prior_gate_m: float = 0.5
    """Points (stereo points for PnP, dense points) farther than this from the prior are mismatches. Right for a
    LiDAR prior (a measurement, a few cm off at worst); a prior that is a guess (the design, a plane) needs
    more: see ``run``'s ``prior_kind``."""
    prior_kind: str = "auto"
    """``measured`` (a LiDAR prior of this ground), ``guess`` (the design, a plane, a previous survey: surveyed
    coarse to fine, ``survey.guess_prior``) or ``auto`` (by the prior DEM's tags)."""
    guess_gate_m: float = 2.0
    """``prior_gate_m`` of the first pass over a guess prior: a cut up to this far from the design is kept."""
    max_point_sigma_m: float = 0.03
    """Dense points with a larger vertical 1-sigma (from their covariance) are dropped."""
    control_max_offset_m: float = 0.5
    """Control points whose median offset from the survey exceeds this are refused as a datum or unit mismatch
    (``control.ControlConfig.datum_gate_m``); raise it for a placement known to be that far off."""
    roi: tuple[float, float, float, float] | None = None
    """``(xmin, xmax, ymin, ymax)`` vehicle frame; None: the site's ``roi_vehicle_m``, else the prior's extent."""
    single_view_frame: int | None = None
    """Frame used by ``single-view`` (default: the middle of the sweep)."""
    seed: int = 0
    """Seed of the bundle adjustment's random choices (``ba.BAConfig.seed``)."""
    threads: int = 2
    """Threads for decoding images and for the KLT calls of a frame (``cv2.imread``, ``cv2.remap`` and
    numpy's large-array operations release the GIL), and how many runs of keyframes are tracked at
    once (``track_sweep_parts``)."""
    processes: bool = True
    """Track the runs of keyframes after the first in forked processes rather than threads (where the
    platform forks): the results are the same, and processes do not share the GIL."""

    def validate(self) -> None:
        """Raise ``ParameterError`` naming the first option out of range."""
        if self.method not in METHODS:
            raise ParameterError(f"`method` {self.method!r}: choose one of {', '.join(METHODS)}")
        if self.ba not in BA_MODES:
            raise ParameterError(f"`ba` {self.ba!r}: choose one of {', '.join(BA_MODES)}")
        if self.cell_m <= 0:
            raise ParameterError("`cell_m` must be positive")
        if not np.isfinite(self.frame_step_deg) or self.frame_step_deg < 0:
            raise ParameterError("`frame_step_deg` must be 0 (every frame) or a positive angle in degrees")
        if not np.isfinite(self.end_guard_deg) or self.end_guard_deg < 0:
            raise ParameterError("SurveyConfig.end_guard_deg must be 0 (none) or a positive angle in degrees")
        if self.prior_kind not in ("auto", "measured", "guess"):
            raise ParameterError(
                f"`prior_kind` {self.prior_kind!r}: choose one of auto, measured, guess", "prior_kind"
            )
        if (
            not np.isfinite(self.prior_gate_m)
            or self.prior_gate_m <= 0
            or not self.guess_gate_m >= self.prior_gate_m
        ):
            raise ParameterError("`prior_gate_m` must be > 0 and `guess_gate_m` at least as large")
        if not isinstance(self.threads, int) or self.threads < 1:
            raise ParameterError("`threads` must be a whole number of at least 1")
        if self.pose_seed_points < 12:
            raise ParameterError(
                "SurveyConfig.pose_seed_points must be at least 12 (a PnP seed needs points)"
            )


@dataclass(frozen=True)
class SurveyResult:
    """What ``run`` produced (and wrote into ``out_dir``)."""

    out_dir: Path
    """The folder written."""
    T_vehicle_left: np.ndarray
    """(F, 4, 4) refined left-camera poses (interpolated for the frames not used)."""
    points: np.ndarray
    """(N, 3) dense cloud, vehicle frame."""
    dem: Dem
    """The DEM written to dem.tif (bands elevation, sigma, count; NaN where no point fell)."""
    summary: dict
    """The content of survey.json."""
