"""`inspect survey`: the landscape from the swing-sweep stereo images (paper section VII).

Stages (each timed in ``survey.json`` ``timings_s``), and the modules that hold them:

1. ``poses`` (inputs.py, poses.py): every frame's left-camera pose from the joint readings through
   the calibrated chain, with the sensor accuracies as their covariance (``ba.pose_prior_covariance``).
2. ``decode`` (frames.py, sweep.py): a frame every ``frame_step_deg`` of swing travel, decoded once
   at the tracking resolution; frames far below the sweep's running median of the variance of the
   Laplacian are motion-blurred, replaced by a sharp neighbour where there is one, and reported.
3. ``tracking`` (planning.py, tracker.py, parallel.py, klt/): FAST features in keyframes, tracked
   by the batched affine KLT into the left and right images of the following frames, every guess
   predicted from the prior. While tracking, each new frame's pose is corrected on-line (pyramidal
   LK from the previous frame, then PnP on the keyframes' stereo points), because the swing
   encoder's 2 degrees would put the prediction tens of pixels off; those corrected poses only seed
   the tracker, the bundle adjustment starts from the joint readings. The keyframes are tracked in
   ``threads`` runs at once, the later ones in forked processes.
4. ``bundle_adjustment`` (adjustment.py, ba): ``ba.two_step`` (poses with the FAST tracks, then
   every point alone), or ``ba.full_ba`` with ``ba="full"``; the sweep then placed on every frame's
   readings.
5. ``dense``: a patch per DEM cell of the region of interest, in the keyframe that sees it most
   centrally, seeded by the refined poses and the prior, tracked the same way, triangulated and
   refined point by point (``ba.refine_points``).
6. ``dem`` (gridding.py) and ``write`` (outputs.py): inverse-variance weighted plane fit per DEM
   cell (``np.bincount`` sums), and every output written into ``OUT`` at once (``atomic_dir``).

``method="single-view"`` runs the baseline of one stereo pair instead (single_view.py).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError, ParameterError
from ..io.control_points import ControlPoints, read_control
from ..io.dem import Dem, read_dem
from ..jsonutil import to_jsonable
from ..rig import Rig, load_rig
from ..site import Site, load_site
from .adjustment import adjust_all, adjust_poses, refine_dense, select_dense_points, sparse_start
from .clock import SurveyClock
from .config import BA_MODES, METHODS, SurveyConfig, SurveyResult
from .control_points import placed_cloud
from .frames import select_frames, swing_travel_deg
from .inputs import SurveyInputs, rig_placement_note, survey_inputs
from .mount_check.checks import check_sweep
from .mount_check.refine import MountRefinement, offset_prior, refined_rig
from .outputs import SurveyOutputs, prefetch_imports, write_survey
from .parallel import track_sweep_parts
from .planning import dense_pass, klt_for, pose_pass
from .poses import kinematic_poses
from .single_view import run_single_view
from .sweep import Images, load_sweep
from .tracker import TrackingInputs, Tracks, drop_collapsed_frames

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


def run(
    site: Site | str | Path,
    rig: Rig | str | Path,
    prior: Dem | str | Path,
    out_dir: str | Path,
    config: SurveyConfig = SurveyConfig(),
    force: bool = False,
    refine_mount: bool | None = None,
    control: ControlPoints | str | Path | None = None,
) -> SurveyResult:
    """Survey a site: poses, tracking, bundle adjustment, dense cloud, DEM; writes ``out_dir``.

    Parameters
    ----------
    site : a ``Site`` or site folder (survey/frames.csv and images).
    rig : the calibrated rig (cameras, stereo extrinsic, kinematic chain), or its rig.yaml.
    prior : the LiDAR prior DEM (``inspect prior``) or its path; any DEM with an ``elevation`` band; or a
        design (a LandXML / mesh file, ``plane:...``) for a rig without LiDAR. A prior that is not a
        measurement (``config.prior_kind``, by default decided by the DEM's tags: ``guess_prior``) is
        surveyed coarse to fine: a first pass with the gate widened to ``config.guess_gate_m``, then the
        survey proper from the guess corrected by that pass.
    out_dir : folder to write (created atomically; must not exist unless ``force``).
    refine_mount : survey once, move the rig's ``T_boom_left`` by what the mount check's poses see weighed
        against what the rig states (``mount_check.refined_rig``), survey again with it; survey.json's
        ``mount_refine`` says what was applied and how much the DEM moved. Multi-view only. None (the
        default): refine when the survey is placed in site coordinates and the rig states the camera's
        horizontal place no better than ``AUTO_REFINE_SIGMA_M`` (s2v's CAD cabin x, y: the largest link
        of the placement's error budget otherwise), and then only where the poses agree with the rig's
        statement (a contradiction keeps the rig and warns); False: never.
    control : control points (``io.control_points.read_control``) or their CSV: the placement is adjusted to
        them before the outputs are written (survey/control_points.py; survey.json ``control``).

    Returns
    -------
    SurveyResult

    Raises
    ------
    InputDataError
        Missing/unreadable images, size mismatch, rig without cameras.
    DegenerateCaptureError
        Too few frames, or too little texture to track and triangulate.
    ControlPointError
        Control points that cannot be read or cannot adjust the placement (control.fit_control).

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
        config.validate()  # before a coarse-to-fine first pass too
        if refine_mount is True and config.method != "multi-view":
            raise ParameterError(
                "refine_mount needs the multi-view survey: one stereo pair has no motion to see the mount by",
                parameter="refine_mount",
            )
        site = site if isinstance(site, Site) else load_site(site)
        # Read before the work: a bad control file is one error now, not after the survey (or its first pass).
        ctrl = control if isinstance(control, ControlPoints) or control is None else read_control(control)
        given, kind, why = _guess_prior(prior, site, rig, config)
        if kind == "measured":
            return _run(site, rig, given, out_dir, config, force, refine_mount, ctrl)
        guess = (given if isinstance(given, Dem) else read_dem(given), why)
        return _coarse_to_fine(site, rig, prior, guess, Path(out_dir), config, force, refine_mount, ctrl)
    finally:
        cv2.setNumThreads(n_cv)


def _is_design(prior) -> bool:
    from ..design import is_design_spec

    return not isinstance(prior, Dem) and is_design_spec(str(prior))


def _guess_prior(prior, site: Site, rig, config: SurveyConfig) -> tuple[Dem | str | Path, str, str]:
    """The prior (as given, or a design rasterised to a DEM), ``measured`` or ``guess``, and why."""
    from .guess_prior import design_prior, prior_kind_of

    if _is_design(prior):
        from ..design import load_design

        rig_obj = rig if isinstance(rig, Rig) else load_rig(rig)
        dem = design_prior(load_design(str(prior)), site, rig_obj, config.roi)
        if config.prior_kind == "measured":
            log.warning(
                "%s: a design taken as a measurement of the ground, as asked (`prior_kind` measured)", prior
            )
            return dem, "measured", "as given"
        return dem, "guess", "a design"
    dem = prior if isinstance(prior, Dem) else read_dem(prior)
    kind, why = prior_kind_of(dem, config.prior_kind)
    log.info("prior %s: %s (%s)", "the given DEM" if isinstance(prior, Dem) else prior, kind, why)
    return prior, kind, why


def _coarse_to_fine(
    site: Site,
    rig,
    prior,
    guess: tuple[Dem, str],
    out_dir: Path,
    config,
    force,
    refine_mount: bool | None = None,
    control: ControlPoints | None = None,
) -> SurveyResult:
    """A guess prior surveyed in two passes (``guess_prior``); survey.json's ``prior`` says what the first found."""
    import tempfile

    from .guess_prior import refined_prior

    guess_dem, why = guess
    # Both passes know their prior is no measurement (the mount check then does not hold the DEM against it).
    config = replace(config, prior_kind="guess")
    if out_dir.exists() and not force:  # before the first pass's minutes of work
        raise ParameterError(f"output folder exists: {out_dir} (pass `force=True` to replace it)", "force")
    log.info(
        "the prior is a guess (%s): a first pass with points within %.2g m of it", why, config.guess_gate_m
    )
    with tempfile.TemporaryDirectory(prefix="inspect-first-pass-") as tmp:
        try:
            first = _run(
                site,
                rig,
                guess_dem,
                Path(tmp) / "first",
                replace(config, prior_gate_m=config.guess_gate_m),
                True,
                False,  # the first pass finds the ground; the mount is refined in the survey proper
            )
        except DegenerateCaptureError as err:
            raise DegenerateCaptureError(
                f"{err} (first pass over a guess prior, {why}, points kept within {config.guess_gate_m:g} m of it: "
                "is the prior the design of this site, in its frame?)"
            ) from err
        first_dem = first.dem
        if bool(first_dem.crs) != bool(guess_dem.crs):
            from ..placement import placement_of
            from .site_coords import SiteFrame, prior_in_vehicle_frame

            rig_obj = rig if isinstance(rig, Rig) else load_rig(rig)
            frame = SiteFrame(site.site_crs, placement_of(site, rig_obj))
            first_dem = prior_in_vehicle_frame(first_dem, "the first pass", site, frame, None)
        refined, found = refined_prior(guess_dem, first_dem)
    log.info(
        "first pass: the ground stands %+.2f m from the guess prior (median; 5-95 %%: %+.2f..%+.2f m) over %d cells",
        found["offset_median_m"], found["offset_p5_m"], found["offset_p95_m"], found["cells_measured"],
    )  # fmt: skip
    extra: dict = {
        "prior": {
            "kind": "guess",
            "why": why,
            "passes": 2,
            "first_pass": {**found, "points": first.summary.get("points"), "area_m2": first.summary.get("area_m2"),
                           "gate_m": config.guess_gate_m},
        }
    }  # fmt: skip
    if isinstance(prior, str | Path) and Path(str(prior)).is_file():
        extra["inputs"] = {"prior": _inputs_record(site, None, Path(prior))["prior"]}
    return _run(site, rig, refined, out_dir, config, force, refine_mount, control, extra)


def _run(
    site: Site | str | Path,
    rig: Rig | str | Path,
    prior: Dem | str | Path,
    out_dir: str | Path,
    config: SurveyConfig,
    force: bool,
    refine_mount: bool | None = None,
    control: ControlPoints | str | Path | None = None,
    summary_extra: dict | None = None,
) -> SurveyResult:
    """The inputs read and checked and the poses stage, then the chosen method (``summary_extra``: keys
    survey.json gets beside the survey's own)."""
    clock = SurveyClock()
    config.validate()
    if refine_mount is True and config.method != "multi-view":
        raise ParameterError(
            "refine_mount needs the multi-view survey: one stereo pair has no motion to see the mount by",
            parameter="refine_mount",
        )
    rig_path = None if isinstance(rig, Rig) else Path(rig)
    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise ParameterError(f"output folder exists: {out_dir} (pass `force=True` to replace it)")
    site = site if isinstance(site, Site) else load_site(site)
    prior_dem = prior if isinstance(prior, Dem) else read_dem(prior)
    # Read before the work: a bad control file is one error now, not after the survey.
    ctrl = control if isinstance(control, ControlPoints) or control is None else read_control(control)
    record = _inputs_record(site, rig_path, None if isinstance(prior, Dem) else Path(prior))
    with clock.stage("poses"):
        inputs = survey_inputs(
            site, rig, prior_dem, config, "the prior DEM" if isinstance(prior, Dem) else str(prior)
        )
        inputs = replace(inputs, record=record, control=ctrl, summary_extra=summary_extra)
    if config.method == "single-view":
        return run_single_view(inputs, out_dir, force, clock)
    auto = refine_mount is None and auto_refine(inputs)
    if refine_mount or auto:
        return _refined(site, inputs, prior_dem, out_dir, force, clock, auto)
    return _multi_view(inputs, out_dir, force, clock)


AUTO_REFINE_SIGMA_M = 0.01
"""``refine_mount=None`` refines a site-coordinate survey whose rig states the camera's x or y in the cabin frame
no better than this (``mount_check.offset_prior``: s2v keeps the cabin LiDAR's x, y at CAD, 3 cm, which the
sweep's poses see to 3-4 mm; a rig calibrated to better needs no second survey)."""


def auto_refine(inputs: SurveyInputs) -> bool:
    """Whether ``refine_mount=None`` refines this survey (``AUTO_REFINE_SIGMA_M``): multi-view, placed in site
    coordinates, a rig that is not the simulator's truth (exact: nothing to refine) and states the camera's
    horizontal place in the cabin frame no better than that."""
    tb = inputs.rig.transforms.get("T_boom_left")
    if (
        inputs.config.method != "multi-view"
        or inputs.site_frame is None
        or tb is None
        or tb.source == "truth"
    ):
        return False
    boom = float(np.median(inputs.sweep.readings_deg[:, 1]))
    s = np.sqrt(np.diag(offset_prior(inputs.rig, boom))[3:5])
    return bool(s.max() > AUTO_REFINE_SIGMA_M)


def _refined(
    site: Site,
    inputs: SurveyInputs,
    prior: Dem,
    out_dir: Path,
    force: bool,
    clock: SurveyClock,
    auto: bool = False,
) -> SurveyResult:
    """``refine_mount``: the survey once (outputs discarded), the rig moved by what its poses saw, again;
    ``auto`` (``refine_mount=None``): a rig the poses contradict is kept as it was."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="inspect-mount-") as tmp:
        # Without the control points: the second survey fits them (once, with its own messages).
        first = _multi_view(replace(inputs, control=None), Path(tmp) / "first", False, SurveyClock())
    boom = float(np.median(inputs.sweep.readings_deg[:, 1]))
    rig, applied = refined_rig(inputs.rig, first.summary["mount_check"], boom, trust_poses=not auto)
    if applied:
        applied["mode"] = "auto (site coordinates, the rig's camera x, y at CAD)" if auto else "asked"
    refine = MountRefinement(
        rig,
        applied,
        first.dem,
        first.summary["area_m2"],
        first.summary["mount_check"],
        inputs.control is not None,
    )
    again = survey_inputs(site, rig, prior, inputs.config, "the prior DEM", sweep=inputs.sweep)
    return _multi_view(
        replace(again, record=inputs.record, control=inputs.control, summary_extra=inputs.summary_extra),
        out_dir, force, clock, refine,
    )  # fmt: skip


def _multi_view(
    inputs: SurveyInputs,
    out_dir: Path,
    force: bool,
    clock: SurveyClock,
    refine: MountRefinement | None = None,
) -> SurveyResult:
    """The paper's survey of the sweep: frames, pose tracks, bundle adjustment, dense points, DEM;
    ``refine``: survey.json's ``mount_refine`` against the first survey (``_refined``)."""
    config, sweep, L = inputs.config, inputs.sweep, inputs.rig.camera("left")
    with clock.stage("decode"):
        # laspy is needed by the last stage only: its import runs beside the decoding
        prefetch = prefetch_imports()
        travel, images, kept, blurred, examined = _sharp_frames(inputs)
    prefetch.join()  # before any fork (``track_sweep_parts``): no import may be half done in a child

    tracking = TrackingInputs(sweep, images, inputs.rig, inputs.surface, inputs.roi, config)
    with clock.stage("tracking"):
        sparse = track_sweep_parts(tracking, pose_pass(kept, travel[kept], inputs.T_vehicle_left, config, L))
    # Blur that the Laplacian missed shows up as a collapse of the tracking success.
    obs, kept, collapsed = drop_collapsed_frames(sparse, kept, sweep.frames_csv)
    start = sparse_start(inputs, sparse, obs, kept)
    if config.ba == "two-step":
        with clock.stage("bundle_adjustment"):
            poses = adjust_poses(start, config)
        with clock.stage("dense"):
            dense = _dense_tracks(tracking, inputs.cells_xy, kept, travel[kept], poses.T_vehicle_left)
            points = refine_dense(start, poses.T_vehicle_left, dense)
    else:
        with clock.stage("dense"):
            dense = _dense_tracks(tracking, inputs.cells_xy, kept, travel[kept], start.T_aligned)
        with clock.stage("bundle_adjustment"):
            poses, points = adjust_all(start, dense, config)

    roi = inputs.roi
    with clock.stage("dem"):
        pts, sz = select_dense_points(points, dense.obs, inputs)
        if len(pts) < 10:
            raise DegenerateCaptureError(
                f"{sweep.frames_csv}: only {len(pts)} dense points survived (too little texture or overlap)"
            )
        cloud, budget = placed_cloud(inputs, pts, sz, poses.T_vehicle_left)
        mount = check_sweep(inputs, start, poses.T_vehicle_left, pts, sz)
    for line in mount.warnings():
        log.warning(line)
    dem = cloud.dem
    valid_cells = np.isfinite(dem.elevation)
    area = float(valid_cells.sum() * config.cell_m**2)
    n_sparse = len(sparse.points_prior)
    summary = {
        "method": "multi-view",
        "ba": config.ba,
        "ba_backend": poses.backend,
        "frames": len(sweep),
        "frames_used": int(len(kept)),
        "frames_examined": int(examined),
        "blurred_frames": sorted(blurred.tolist() + collapsed.tolist()),
        "unreadable_frames": sorted(images.unreadable),
        "features": int(n_sparse),
        "tracks": int((np.bincount(obs.point, minlength=n_sparse) >= 2).sum()),
        "sparse_observations": int(len(obs)),
        "dense_tracks": int(len(points.points)),
        "dense_observations": int(len(dense.obs)),
        "points": int(len(pts)),
        "residual_rms_px": {**poses.rms_px, "dense": points.rms_px},
        "area_m2": area,
        "cells": int(valid_cells.sum()),
        "cell_m": config.cell_m,
        "roi": list(roi),
        "patch_tracks": int(sparse.attempts + dense.attempts),
        **cloud.frame,
        **budget,
        "inputs": inputs.record,
        "placement_note": rig_placement_note(inputs.rig),
        "config": to_jsonable(asdict(config)),
        "mount_check": to_jsonable(mount.to_dict()),
    }
    for k, v in (inputs.summary_extra or {}).items():
        summary[k] = {**summary[k], **v} if isinstance(v, dict) and isinstance(summary.get(k), dict) else v
    if refine is not None:
        summary["mount_refine"] = to_jsonable(refine.summary(dem, area))
        ch = summary["mount_refine"]["dem_change_m"]
        log.info(
            "refine mount: T_boom_left moved by %s; the DEM moved by %+.1f cm median (std %.1f cm) over "
            "%d cells, area %.1f -> %.1f m2",
            refine.describe(),
            100 * (ch["median"] or 0.0),
            100 * (ch["std"] or 0.0),
            ch["cells"],
            refine.area_before_m2,
            area,
        )
    # Frames not used (not chosen, blurred, collapsed): interpolated (``adjustment.place_sweep``).
    T_out = poses.T_vehicle_left.copy()
    source = np.full(len(sweep), "interpolated", object)
    source[kept] = "refined"
    outputs = SurveyOutputs(
        cloud.points, cloud.sigma_z, dem, cloud.T_left, source.tolist(), summary, cloud.frame["crs"]
    )
    wall = write_survey(out_dir, outputs, clock, force)
    log.info(
        "survey: %d points, %.1f m2 in %.1f s (%.3f s/m2)",
        len(pts),
        area,
        wall,
        summary["s_per_m2"] or np.nan,
    )
    return SurveyResult(out_dir, T_out, pts, dem, summary)


def _sharp_frames(inputs: SurveyInputs) -> tuple[np.ndarray, Images, np.ndarray, np.ndarray, int]:
    """Every frame's swing travel, and ``select_frames``' images, kept, blurred and examined frames.

    Raises ``DegenerateCaptureError`` with fewer than three sharp frames."""
    config, sweep = inputs.config, inputs.sweep
    # One level below full resolution separates blurred from sharp frames best at both presets
    # (measured: blurred <= 0.46 x, sharp >= 0.75 x the median at 1280 px; 0.27 x vs 0.85 x at 320 px).
    level = klt_for(config.klt, inputs.rig.camera("left"), config.track_width_px).finest_level
    # Swing travel of every frame: the frame choice and the tracking plans space frames by it.
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    images, kept, blurred, examined = select_frames(sweep, level, config, travel)
    if images.unreadable:
        log.warning(
            "skipping %d unreadable frame(s): %s",
            len(images.unreadable),
            "; ".join(images.unreadable.values()),
        )
    if blurred.size:
        log.warning("dropping %d motion-blurred frame(s): %s", blurred.size, blurred.tolist())
    if kept.size < 3:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {kept.size} sharp frame(s) among the {examined} examined; a survey needs at least 3"
        )
    return travel, images, kept, blurred, examined


def _dense_tracks(
    tracking: TrackingInputs, cells_xy: np.ndarray, kept: np.ndarray, travel_deg: np.ndarray, T: np.ndarray
) -> Tracks:
    """The dense pass over the ``kept`` frames for the DEM cells ``cells_xy`` (vehicle frame), predicted
    with the poses ``T`` (F, 4, 4)."""
    t = tracking
    return track_sweep_parts(
        t, dense_pass(kept, travel_deg, T, t.surface, cells_xy, t.config, t.rig.camera("left"))
    )


def _inputs_record(site: Site, rig: Path | None, prior: Path | None) -> dict:
    """survey.json's ``inputs``: the site, when it was surveyed, and the rig and prior files with their sha256.

    A report names these, so that two reports can be told apart by what they were made from (file
    modification times say nothing about content)."""
    import datetime
    import hashlib

    def file(p: Path | None) -> dict | None:
        if p is None:
            return None
        return {"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}

    return {
        "site": site.name,
        "site_path": str(site.root),
        "surveyed_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "rig": file(rig),
        "prior": file(prior),
    }
