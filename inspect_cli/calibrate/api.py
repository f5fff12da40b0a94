"""Path-based entry points of the calibration commands (what `inspect calibrate ...` calls)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import DegenerateCaptureError, ParameterError
from ..rig import Rig, load_rig, save_rig
from ._report import write_json
from .board import Board, board_from_spec, load_board

log = logging.getLogger(__name__)


def resolve_board(
    board: str | None, square_m: float | None, board_file: str | Path | None, capture_dir: Path | None = None
) -> Board:
    """The board from ``board_file``, else ``board`` (COLSxROWS inner corners) with ``square_m``, else
    ``board.yaml`` in the capture folder or the one above it."""
    if board_file is not None:
        return load_board(board_file)
    if board is not None:
        if square_m is None:
            raise ParameterError("`board` needs `square_m` (edge of one square in metres, e.g. 0.03)")
        return board_from_spec(board, square_m)
    for d in (capture_dir, None if capture_dir is None else capture_dir.parent):
        if d is not None and (d / "board.yaml").is_file():
            return load_board(d / "board.yaml")
    raise ParameterError(
        "no board given: pass `board` COLSxROWS and `square_m` M, or `board_file` calib/<board>.yaml"
    )


def default_report_dir(out_rig: Path) -> Path:
    return out_rig.parent / "calibration_report"


def c2c(
    capture_dir: Path,
    board: str | None,
    square_m: float | None,
    board_file: Path | None = None,
    rig_path: Path | None = None,
    out: Path | None = None,
    report_dir: Path | None = None,
    **config,
):
    """`inspect calibrate c2c`: see :func:`inspect_cli.calibrate.c2c.run`. ``out`` defaults to ``rig_path`` (updated in place) or ./rig.yaml."""
    from . import c2c as step

    b = resolve_board(board, square_m, board_file, Path(capture_dir))
    rig: Rig | None = load_rig(rig_path) if rig_path is not None else None
    out = Path(out) if out is not None else (Path(rig_path) if rig_path is not None else Path("rig.yaml"))
    rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
    return step.run(capture_dir, b, rig=rig, out_rig=out, report_dir=rep, config=step.C2CConfig(**config))


def _out(out: Path | None, rig_path: Path) -> Path:
    return Path(out) if out is not None else Path(rig_path)


def l2c(
    capture_dir: Path,
    rig_path: Path,
    out: Path | None = None,
    report_dir: Path | None = None,
    board_file: Path | None = None,
    cameras: list[str] | None = None,
    lidars: list[str] | None = None,
    estimate_range_offset: bool = True,
    range_offset_prior_sigma_m: float | None = None,
):
    """`inspect calibrate l2c`: every (camera, lidar) pair of ``cameras`` x ``lidars`` (defaults from poses.csv)."""
    from . import l2c as step
    from .lidar_camera import read_index

    if range_offset_prior_sigma_m is not None and not (
        np.isfinite(range_offset_prior_sigma_m) and range_offset_prior_sigma_m >= 0
    ):
        raise ParameterError(
            f"`range_offset_prior_sigma_m` {range_offset_prior_sigma_m!r} must be finite and >= 0 (m)",
            "range_offset_prior_sigma_m",
        )
    capture_dir = Path(capture_dir)
    board = resolve_board(None, None, board_file, capture_dir)
    rig = load_rig(rig_path)
    pairs = None
    if cameras or lidars:
        cols = read_index(capture_dir)
        cams = cameras or [c[6:] for c in cols if c.startswith("image_")][:1]
        lids = lidars or [c[5:] for c in cols if c.startswith("scan_")]
        pairs = [(c, lid) for c in cams for lid in lids]
    out = _out(out, rig_path)
    rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
    cfg = step.L2CConfig(estimate_range_offset=estimate_range_offset)
    if range_offset_prior_sigma_m is not None:
        cfg = replace(cfg, range_offset_prior_sigma_m=range_offset_prior_sigma_m)
    return step.run(capture_dir, board, rig, pairs, out_rig=out, report_dir=rep, config=cfg)


def l2l(
    capture_dir: Path,
    rig_path: Path,
    report_dir: Path | None = None,
    global_init: bool = False,
    out: Path | None = None,
):
    """`inspect calibrate l2l`: the cabin LiDAR to the boom LiDAR at every boom step (report only; s2v uses them)."""
    from . import l2l as step

    rep = Path(report_dir) if report_dir is not None else default_report_dir(_out(out, rig_path))
    return step.run(
        capture_dir, load_rig(rig_path), report_dir=rep, config=step.L2LConfig(global_init=global_init)
    )


def s2v(
    capture_dir: Path,
    rig_path: Path,
    out: Path | None = None,
    report_dir: Path | None = None,
    global_init: bool = False,
):
    """`inspect calibrate s2v`: l2l on the boom sweep, then the boom joint and sensor mounts."""
    from . import l2l as l2l_step
    from . import s2v as step

    rig = load_rig(rig_path)
    out = _out(out, rig_path)
    rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
    lres = l2l_step.run(capture_dir, rig, report_dir=rep, config=l2l_step.L2LConfig(global_init=global_init))
    ground = sweep_ground_scan(Path(capture_dir), rig, lres.target)
    return step.run(lres, rig, ground, out_rig=out, report_dir=rep)


def sweep_ground_scan(capture_dir: Path, rig: Rig, lidar: str):
    """The first sweep scan of ``lidar`` with its range offset removed (it sees the ground all round)."""
    from .sweep import read_sweep, sweep_points

    # The sweep's other LiDAR: read_sweep checks both columns.
    other = next((n for n in rig.sweep_lidars("s2v") if n != lidar), lidar)
    cols = read_sweep(capture_dir, other, lidar)
    return sweep_points(capture_dir / cols[f"scan_{lidar}"][0], rig.lidars[lidar].range_offset_m)


@dataclass(frozen=True)
class AllResult:
    """The steps of `calibrate all` and the difference to the simulator's truth (None for real sites).

    A step the rig's sensors do not allow is None (``plan`` says why)."""

    c2c: object
    l2c: object
    l2l: object
    s2v: object
    rig_path: Path
    vs_truth: dict | None
    nominal: Rig | None = None
    """The site's rig the run started from (the first step's input)."""
    plan: dict | None = None
    """``calibrate.plan.CalibrationPlan.summary``: steps run and skipped (with why), parts at CAD quality."""
    placement: object = None
    """``calibrate.placement.PlacementCalibration`` when the site has a drive capture or a taped antenna
    height (and a CRS and a GNSS antenna); None otherwise (``plan['placement']`` says why)."""

    def overview(self) -> list[dict]:
        """One row per step and transform: residual, change from the step's input, good/poor."""
        from .overview import step_lines

        if self.nominal is None:
            return []
        return [ln.row() for ln in step_lines(self.nominal, self.c2c, self.l2c, self.l2l, self.s2v)]

    def summary(self) -> dict:
        return {
            "overview": self.overview(),
            **{s: None if r is None else r.summary() for s, r in self._steps().items()},
            "placement": None if self.placement is None else self.placement.summary(),
            "plan": self.plan,
            "rig": str(self.rig_path),
            "vs_truth": self.vs_truth,
        }

    def _steps(self) -> dict:
        return {"c2c": self.c2c, "l2c": self.l2c, "l2l": self.l2l, "s2v": self.s2v}


def run_all(
    site_dir: Path, out: Path | None = None, report_dir: Path | None = None, force: bool = False
) -> AllResult:
    """`inspect calibrate all SITE`: c2c, l2c, l2l + s2v on a site's calibration captures, from its nominal rig.yaml.

    Only the steps the rig's sensors allow run (:func:`~inspect_cli.calibrate.plan.plan_for`); the others are
    logged with why, and the report's ``plan.json`` and the rig's notes say which parts stay at CAD quality.

    Writes ``out`` (default ``SITE/calibration/rig.yaml``) and the reports (default beside it in
    ``calibration_report/``). Every input is checked before any work
    (:func:`~inspect_cli.calibrate.site_inputs.check_inputs`); the report folder is built under a temporary
    name and renamed at the end, so it is wholly this run's or absent, and an existing one is replaced only
    with ``force``. When the site has ``truth/rig.yaml`` (simulated), the result also holds the difference to it.
    """
    from ..io.atomic import atomic_dir
    from ..site import load_site
    from . import c2c as c2c_step
    from . import diff as diff_step
    from . import l2c as l2c_step
    from . import l2l as l2l_step
    from . import placement as placement_step
    from . import s2v as s2v_step
    from .plan import finish
    from .site_inputs import check_inputs, check_report_dir

    site = load_site(site_dir)
    out = Path(out) if out is not None else site.calibration_dir / "rig.yaml"
    rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
    check_report_dir(rep, force)
    inp = check_inputs(site.calibration_dir, site.rig_path)
    plan, rig = inp.plan, inp.rig
    # After the camera chain: the drive's heading offset is found against it (calibrate/placement.py).
    placement_why = placement_step.unavailable(site.calibration_dir, rig, site.site_crs)
    r1 = r2 = r3 = r4 = r5 = None
    with atomic_dir(rep, force=force) as tmp:
        if plan.runs("c2c"):
            r1 = c2c_step.run(inp.stereo_dir, inp.board, rig=rig, report_dir=tmp)
            rig = r1.rig
        if plan.runs("l2c"):
            r2 = l2c_step.run(inp.lidar_camera_dir, inp.board, rig, report_dir=tmp)
            rig = r2.rig
        if plan.runs("l2l"):
            # l2l's prior on the range offsets is l2c's posterior (not the spec again).
            sig = r2.offset_sigmas_m() if r2 is not None else ()
            l2l_cfg = l2l_step.L2LConfig(range_offset_prior_sigma_by_lidar_m=sig)
            r3 = l2l_step.run(inp.sweep_dir, rig, *plan.sweep, report_dir=tmp, config=l2l_cfg)
            ground = sweep_ground_scan(inp.sweep_dir, rig, r3.target)
            r4 = s2v_step.run(r3, rig, ground, report_dir=tmp)
            rig = r4.rig
        if placement_why is None:
            try:
                r5 = placement_step.run(site.calibration_dir, rig, site.site_crs)
            except DegenerateCaptureError as e:
                # The camera chain's minutes of work stand on their own; the mount stays the rig's.
                placement_why = f"the drive capture cannot be used: {e}"
                log.warning("placement: not calibrated: %s", placement_why)
            else:
                rig = r5.rig
                write_json(tmp / "placement.json", r5.summary())
        else:
            log.info("placement: skipped (%s)", placement_why)
        rig, cad = finish(rig, plan)
        plan_summary = {**plan.summary(cad), "placement": {"ran": r5 is not None, "why": placement_why}}
        write_json(tmp / "plan.json", plan_summary)
        # Last in the block, after every report file: a failure before it leaves the old rig and report.
        rig_path = save_rig(rig, out)
    r1, r2, r3, r4 = (None if r is None else _moved(r, rep) for r in (r1, r2, r3, r4))
    if r4 is not None:
        r4 = replace(r4, rig=rig, rig_path=rig_path)
    truth = site.truth_dir / "rig.yaml"
    vs = diff_step.diff_rigs(load_rig(truth), rig).summary() if truth.is_file() else None
    return AllResult(r1, r2, r3, r4, out, vs, inp.rig, plan_summary, r5)


def _moved(res, report_dir: Path):
    """A step's result with its report path in the final folder (it was written under a temporary name)."""
    if getattr(res, "report_path", None) is None:
        return res
    return replace(res, report_path=report_dir / res.report_path.name)


def placement(site_dir: Path, rig_path: Path, out: Path | None = None, tape: Path | None = None):
    """`inspect calibrate placement`: see :func:`inspect_cli.calibrate.placement.run`; ``out`` defaults to ``rig_path``."""
    from ..site import load_site
    from . import placement as step

    site = load_site(site_dir)
    return step.run(site.calibration_dir, load_rig(rig_path), site.site_crs, tape, _out(out, rig_path))
