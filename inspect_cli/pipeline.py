"""The whole product on one screen: simulate -> calibrate -> prior -> survey -> report.

Each stage is one library call that reads the previous stage's files and writes its own; the
commands in inspect_cli/cli/ call the same functions one at a time.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoResult:
    root: Path
    """Folder holding everything the demo produced."""
    outputs: dict[str, str]
    """Stage name -> the main file or folder it wrote."""
    seconds: dict[str, float]
    """Stage name -> wall time."""


def run_demo(out: Path, scene: str = "smooth-slope", seed: int = 0, force: bool = False) -> DemoResult:
    """Simulate a tiny site in ``out`` and run every stage on it."""
    from .simulate.run import config_for, simulate

    out = Path(out)
    outputs: dict[str, str] = {}
    seconds: dict[str, float] = {}

    def stage(name: str, fn, *args, **kwargs):
        t0 = time.perf_counter()
        log.info("demo: %s", name)
        r = fn(*args, **kwargs)
        seconds[name] = round(time.perf_counter() - t0, 2)
        return r

    from . import prior as prior_stage
    from .calibrate.api import run_all as calibrate_all
    from .report.run import run as report_run
    from .rig import load_rig
    from .site import load_site
    from .survey.run import run as survey_run

    site_dir = out / "site"
    stage("simulate", simulate, site_dir, config_for(scene, "tiny", seed), force=force)
    outputs["simulate"] = str(site_dir)
    site = load_site(site_dir)
    stage("calibrate", calibrate_all, site_dir, out / "rig.yaml", out / "calibration_report")
    outputs["calibrate"] = str(out / "rig.yaml")
    rig = load_rig(out / "rig.yaml")
    stage("prior", prior_stage.run, site, rig, prior_stage.PriorConfig(), out / "prior.tif")
    outputs["prior"] = str(out / "prior.tif")
    stage("survey", survey_run, site, rig, out / "prior.tif", out / "survey", force=True)
    outputs["survey"] = str(out / "survey")
    stage("report", report_run, out / "survey", site.design_path, out / "report", force=True)
    outputs["report"] = str(out / "report" / "report.html")
    return DemoResult(out, outputs, seconds)
