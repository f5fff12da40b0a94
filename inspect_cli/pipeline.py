"""The whole product on one screen: calibrate -> prior -> survey -> report, for a real site.

Each stage is one library call whose typed result feeds the next; the commands in inspect_cli/cli/
call the same functions one at a time. ``run`` is what `inspect run SITE -o OUT` does, and
``run_demo`` is `inspect simulate` of a tiny site followed by ``run``.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputDataError

log = logging.getLogger(__name__)


def _prior_config():
    from .prior import PriorConfig

    return PriorConfig()


def _survey_config():
    from .survey.run import SurveyConfig

    return SurveyConfig()


def _report_config():
    from .report.config import ReportConfig

    return ReportConfig()


@dataclass(frozen=True)
class PipelineConfig:
    """The configuration of each stage (their defaults are the documented ones)."""

    prior: object = field(default_factory=_prior_config)
    """``prior.PriorConfig``."""
    survey: object = field(default_factory=_survey_config)
    """``survey.run.SurveyConfig``."""
    report: object = field(default_factory=_report_config)
    """``report.config.ReportConfig``."""


@dataclass(frozen=True)
class PipelineResult:
    """What ``run`` produced, stage by stage (each stage's own typed result)."""

    out_dir: Path
    """Folder holding everything: rig.yaml (when calibrated here), prior.tif, survey/, report/."""
    rig_path: Path
    """The rig the prior and the survey used: the given one, or OUT/rig.yaml from the site's captures."""
    calibration: object | None
    """``calibrate.api.AllResult`` when the rig was calibrated here, else None."""
    prior: object | None
    """``prior.PriorResult``; None for a rig without LiDAR (the design was the survey's prior)."""
    survey: object
    """``survey.run.SurveyResult``."""
    report: object | None
    """``report.config.ReportResult``; None when there was no design to compare with."""
    seconds: dict[str, float]
    """Stage name -> wall time, s."""

    @property
    def outputs(self) -> dict[str, str]:
        """Stage name -> the main file or folder it wrote."""
        out = {"survey": str(self.survey.out_dir)}
        if self.prior is not None:
            out = {"prior": str(self.prior.paths[0]), **out}
        if self.calibration is not None:
            out = {"calibrate": str(self.rig_path), **out}
        if self.report is not None:
            out["report"] = str(self.report.out_dir / "report.html")
        return out


def run(
    site_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    rig: str | os.PathLike | None = None,
    design: str | os.PathLike | None = None,
    configs: PipelineConfig | None = None,
    force: bool = False,
    control: str | os.PathLike | None = None,
    control_columns: str | None = None,
    checkpoints: str | os.PathLike | None = None,
    checkpoint_columns: str | None = None,
) -> PipelineResult:
    """Inspect a site: calibrate (when no rig is given), prior, survey, report; writes ``out_dir``.

    Parameters
    ----------
    site_dir : a site folder (site.yaml, survey/, and calibration/ when ``rig`` is None).
    out_dir : folder to create; an existing one is an error unless ``force`` (then it is replaced).
    rig : a calibrated rig.yaml; None calibrates one from the site's captures into OUT/rig.yaml.
    design : the design surface (LandXML, DEM, or a ``plane:`` spec); None takes the site's
        design/design.xml, and without one the report is skipped (a warning says so).
    configs : the stages' configurations.
    force : replace ``out_dir`` if it exists.
    control, control_columns : control points the survey's placement is adjusted to (``survey.run``'s
        ``control``; the column order of a file without a header).
    checkpoints, checkpoint_columns : independent points the report checks the survey against.

    Both point files are read before any work, and a checkpoint that is one of the control points (same name,
    or within 1 cm in x and y) is refused then, not after the survey.
    """
    from . import prior as prior_stage
    from .calibrate.api import run_all as calibrate_all
    from .report.run import run as report_run
    from .rig import load_rig
    from .site import load_site
    from .survey.run import run as survey_run

    configs = configs or PipelineConfig()
    site = load_site(site_dir)
    out = Path(out_dir)
    if out.resolve() == site.root.resolve() or out.resolve() in site.root.resolve().parents:
        raise InputDataError(f"output folder {out} holds the site {site.root}; choose a folder outside it")
    if out.exists() and not force:
        raise InputDataError(f"{out} exists; choose another output folder or replace it with force")
    if design is None and site.design_path.is_file():
        design = site.design_path
    if rig is not None and not Path(rig).is_file():
        raise InputDataError(f"rig {rig} does not exist")
    from .io.control_points import read_control
    from .io.points import read_points

    ctrl = read_control(control, columns=control_columns) if control is not None else None
    if checkpoints is not None:
        _independent(read_points(checkpoints, checkpoint_columns, "`checkpoints`"), ctrl)
    if rig is not None and design is None:
        _prior_possible(load_rig(rig), Path(rig))  # before OUT is replaced
    if out.exists():
        # --force replaces OUT: what is read from inside it (last run's rig, a design put there) would go too.
        for what, p in (("rig", rig), ("design", design), ("checkpoints", checkpoints)):
            if p is not None and Path(str(p)).exists() and out.resolve() in Path(str(p)).resolve().parents:
                raise InputDataError(
                    f"the {what} {p} is inside {out}, which force would replace: copy it out first"
                )
        shutil.rmtree(out)
    out.mkdir(parents=True)
    seconds: dict[str, float] = {}

    def stage(name: str, fn, *args, **kwargs):
        t0 = time.perf_counter()
        log.info("%s ...", name)
        r = fn(*args, **kwargs)
        seconds[name] = round(time.perf_counter() - t0, 2)
        return r

    calibration = None
    if rig is None:
        calibration = stage(
            "calibrate", calibrate_all, site.root, out / "rig.yaml", out / "calibration_report"
        )
        rig = calibration.rig_path
    rig_path = Path(rig)
    the_rig = load_rig(rig_path)
    if the_rig.lidars:
        prior = stage("prior", prior_stage.run, site, the_rig, configs.prior, out / "prior.tif")
        # The prior's own file (its .tif carries the frame and CRS tags the survey checks), as `inspect survey` reads it.
        survey_prior = prior.paths[0]
    else:
        # No LiDAR: the design is the survey's prior, a guess it surveys coarse to fine (survey/guess_prior.py).
        if design is None:
            _prior_possible(the_rig, rig_path)
        prior, survey_prior = None, design
        log.info("rig '%s' has no LiDAR: the design %s is the survey's prior", the_rig.name, design)
    survey = stage(
        "survey", survey_run, site, rig_path, survey_prior, out / "survey", configs.survey, force=True,
        control=ctrl,
    )  # fmt: skip
    report = None
    if design is None:
        log.warning("%s has no design/design.xml and none was given: no report (give a design)", site.root)
    else:
        report = stage(
            "report", report_run, survey.out_dir, design, out / "report", configs.report, force=True,
            checkpoints=checkpoints, checkpoint_columns=checkpoint_columns,
        )  # fmt: skip
    return PipelineResult(out, rig_path, calibration, prior, survey, report, seconds)


def _independent(checks, control) -> None:
    """An InputDataError when a checkpoint (``io.points.PointTable``) is one of the control points
    (``io.control_points.ControlPoints``): the report would refuse it after the survey
    (``report.checks.matching_control``, as ``control_reuse`` takes it: the same name, or within 1 cm)."""
    if control is None:
        return
    from .report.checks import matching_control

    x, y = checks.xyz[:, 0], checks.xyz[:, 1]
    hit = matching_control(list(checks.row_names), x, y, list(control.names), control.xyz[:, :2], 0.01)
    if hit:
        raise InputDataError(
            f"`checkpoints` {checks.path}: {len(hit)} of its points are control points of {control.path}: "
            f"{', '.join(hit)}; they cannot check a survey adjusted to them: give checkpoints not used as control"
        )


def _prior_possible(rig, path: Path) -> None:
    """An InputDataError when ``rig`` has no LiDAR to make a prior from and no design was found to stand in."""
    if not rig.lidars:
        raise InputDataError(
            f"rig '{rig.name}' ({path}) has no LiDAR, so there is no prior to make: give the site's "
            "design (its design/design.xml or a design file) to serve as the survey's prior"
        )


def run_demo(
    out: str | os.PathLike, scene: str = "smooth-slope", seed: int = 0, rig_kind: str = "standard"
) -> PipelineResult:
    """Simulate a tiny site in ``out``/site and inspect it with ``run`` into ``out``/inspect (replacing both).

    ``rig_kind`` (``simulate.rigs.RIG_KINDS``): the site's rig is calibrated from its own simulated captures
    (``calibrate all`` runs the steps its sensors allow), except for ``stereo-only``: without a LiDAR the
    camera's mount cannot be calibrated, so that kind is inspected with the site's nominal rig.yaml (CAD
    values; a warning says so) and the design as the survey's prior.
    """
    from .simulate.run import config_for, simulate

    out = Path(out)
    t0 = time.perf_counter()
    # The stereo-only kind is inspected with its nominal rig: its captures would go unused.
    cfg = config_for(scene, "tiny", seed, rig_kind=rig_kind, calibration=rig_kind != "stereo-only")
    simulate(out / "site", cfg, force=True)
    simulate_s = round(time.perf_counter() - t0, 2)
    rig = None
    if rig_kind == "stereo-only":
        log.warning(
            "rig kind %s: no LiDAR to calibrate the camera's mount by; the site's nominal rig.yaml (CAD values) "
            "is used, so the placement is at CAD quality",
            rig_kind,
        )
        rig = out / "site" / "rig.yaml"
    r = run(out / "site", out / "inspect", rig=rig, force=True)
    return PipelineResult(
        r.out_dir,
        r.rig_path,
        r.calibration,
        r.prior,
        r.survey,
        r.report,
        {"simulate": simulate_s, **r.seconds},
    )
