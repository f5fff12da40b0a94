import logging
import os
from pathlib import Path
from typing import NamedTuple

import pytest

SHARED = Path(os.environ.get("INSPECT_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))


@pytest.fixture(autouse=True)
def _package_logger_as_found():
    """The CLI's root callback gives the package logger its own handler, a level and ``propagate = False``
    (inspect_cli/cli/main.py); left so after an in-process CLI test, it hid later tests' records from
    caplog. Each test starts with the logger as the library leaves it."""
    yield
    lg = logging.getLogger("inspect_cli")
    lg.handlers[:] = []
    lg.setLevel(logging.NOTSET)
    lg.propagate = True


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip("../shared/data is absent")
    return d


@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory) -> Path:
    """The tiny simulated site (smooth-slope, seed 0) with calibration captures, shared by every test that only reads it."""
    from inspect_cli.simulate.run import config_for, simulate

    out = tmp_path_factory.mktemp("shared-site") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 0))
    return out


@pytest.fixture(scope="session")
def tiny_site_no_calibration(tmp_path_factory) -> Path:
    """The same tiny site (smooth-slope, seed 0) without calibration captures (12 stereo frames at 320x180):
    what the prior, tracking and survey tests read (never write into it)."""
    from inspect_cli.simulate.run import config_for, simulate

    out = tmp_path_factory.mktemp("site-no-calibration") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 0, calibration=False))
    return out


@pytest.fixture(scope="session")
def tiny_prior(tiny_site_no_calibration, tmp_path_factory):
    """The real LiDAR prior of the tiny site (`inspect prior`), with the calibrated (true) rig."""
    from inspect_cli.prior import PriorConfig
    from inspect_cli.prior import run as prior_run
    from inspect_cli.rig import load_rig

    p = tmp_path_factory.mktemp("prior") / "prior.tif"
    prior_run(
        tiny_site_no_calibration, load_rig(tiny_site_no_calibration / "truth" / "rig.yaml"), PriorConfig(), p
    )
    return p


@pytest.fixture(scope="session")
def tiny_survey(tiny_site_no_calibration, tiny_prior, tmp_path_factory):
    """The tiny site surveyed with its true rig on tiny_prior and the default settings (SurveyConfig()):
    the SurveyResult (read only; tests/test_report.py has a fixture of this name of its own)."""
    from inspect_cli.survey import run as sr
    from inspect_cli.survey.config import SurveyConfig

    out = tmp_path_factory.mktemp("surv") / "out"
    return sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        out,
        SurveyConfig(),
    )


GEO_ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
"""SWEREF 99 TM (EPSG:3006), the vehicle's x axis 37 deg east of grid north: where tiny_geo_site stands."""


@pytest.fixture(scope="session")
def tiny_geo_site(tmp_path_factory) -> Path:
    """The tiny smooth-slope site of seed 2 placed in EPSG:3006 at GEO_ORIGIN with every placement error of
    the simulator (GNSS noise, site.yaml's stated placement, the antenna mount) and its calibration captures,
    the drive and the tape among them. Read only: tests write into their own tmp_path.

    Its survey inputs are those of the same site simulated with ``calibration=False`` byte for byte (the
    captures draw from their own streams; only site.yaml's ``simulated.calibration`` differs), so the
    tests that need no captures share it too."""
    from inspect_cli.simulate.run import config_for, georef_for, simulate

    out = tmp_path_factory.mktemp("geo-seed2") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 2), georef=georef_for("EPSG:3006", GEO_ORIGIN))
    return out


class GeoSurvey(NamedTuple):
    """tiny_geo_site surveyed once with its true rig, placed by its own GNSS (no control points)."""

    site: Path
    """The site folder (tiny_geo_site)."""
    prior: Path
    """Its LiDAR prior (`inspect prior` with the true rig), in site coordinates."""
    result: object
    """The survey's SurveyResult (``result.out_dir`` holds survey.json, dem.tif ...)."""


@pytest.fixture(scope="session")
def tiny_geo_survey(tiny_geo_site, tmp_path_factory) -> GeoSurvey:
    """tiny_geo_site's prior and survey with the true rig and the default settings (read only)."""
    from inspect_cli import prior as prior_stage
    from inspect_cli.rig import load_rig
    from inspect_cli.site import load_site
    from inspect_cli.survey.run import run as survey_run

    root = tmp_path_factory.mktemp("geo-seed2-survey")
    site, rig = load_site(tiny_geo_site), load_rig(tiny_geo_site / "truth" / "rig.yaml")
    p = prior_stage.run(site, rig, prior_stage.PriorConfig(), root / "prior.tif")
    return GeoSurvey(tiny_geo_site, p.paths[0], survey_run(site, rig, p.paths[0], root / "survey"))


SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
"""The repository's sample site (`make sample`), read only."""


class SampleSurvey(NamedTuple):
    """samples/tiny-site surveyed once with its true rig and the default settings."""

    prior: Path
    """Its LiDAR prior, made with `inspect prior` (the CLI, in process) and the true rig."""
    survey: Path
    """The survey's output folder (survey.json, dem.tif, poses.csv ...)."""


@pytest.fixture(scope="session")
def sample_survey(tmp_path_factory) -> SampleSurvey:
    """samples/tiny-site's prior (`inspect prior`) and survey (``survey.run``, SurveyConfig()) with its true
    rig: what the report, guess-prior and ingest tests compare with or read (never write into it)."""
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app
    from inspect_cli.survey.run import SurveyConfig
    from inspect_cli.survey.run import run as survey_run

    d = tmp_path_factory.mktemp("sample-survey")
    rig = SAMPLE / "truth" / "rig.yaml"
    r = CliRunner().invoke(app, ["-q", "prior", str(SAMPLE), "--rig", str(rig), "-o", str(d / "prior.tif")])
    assert r.exit_code == 0, r.output
    survey_run(SAMPLE, rig, d / "prior.tif", d / "survey", SurveyConfig())
    return SampleSurvey(d / "prior.tif", d / "survey")
