"""A prior that is not a measurement (the design, a plane, a previous survey): surveyed coarse to fine."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from inspect_cli.design import load_design
from inspect_cli.errors import DegenerateCaptureError, InputDataError, ParameterError
from inspect_cli.io.dem import Dem, Grid
from inspect_cli.landxml import write_landxml
from inspect_cli.rig import load_rig
from inspect_cli.site import load_site
from inspect_cli.survey.config import SurveyConfig
from inspect_cli.survey.evaluate import evaluate
from inspect_cli.survey.guess_prior import design_prior, prior_kind_of, refined_prior
from inspect_cli.survey.run import run

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
RIG = SAMPLE / "truth" / "rig.yaml"
CUT_M = 0.6
"""The remaining cut the test leaves above the design used as prior (the issue asks for 30-50 cm; at 60 cm
the survey gated at 0.5 m around a measured prior loses the ground)."""


@pytest.fixture(scope="module")
def lowered_design(tmp_path_factory) -> Path:
    """The sample's design lowered by CUT_M: the ground then stands CUT_M above the design (a cut to finish)."""
    d = load_design(SAMPLE / "design" / "design.xml")
    out = tmp_path_factory.mktemp("design") / "lowered.xml"
    return write_landxml(out, {"lowered": (d.points - [0.0, 0.0, CUT_M], d.faces)})


@pytest.fixture(scope="module")
def lidar_survey(sample_survey):
    """The sample surveyed from its LiDAR prior (conftest's sample_survey: the true rig, SurveyConfig()):
    what the guess prior's survey must match."""
    return evaluate(sample_survey.survey, SAMPLE / "truth" / "asbuilt.tif")


def test_prior_kinds_by_tags():
    g = Grid(0.0, 0.0, 0.1, 2, 2)
    z = {"elevation": np.zeros((2, 2))}
    assert prior_kind_of(Dem(g, z, tags={"stage": "prior"}))[0] == "measured"
    assert prior_kind_of(Dem(g, z, tags={"source": "inspect survey"})) == (
        "guess",
        "a previous survey (the ground before the last cut)",
    )
    assert prior_kind_of(Dem(g, z))[0] == "guess"  # a raster of unknown origin (a design .tif)
    assert prior_kind_of(Dem(g, z), "measured") == ("measured", "as given")
    with pytest.raises(ParameterError, match="`prior_kind` 'lidar'"):
        prior_kind_of(Dem(g, z), "lidar")


def test_refined_prior_follows_the_first_pass_and_the_guess_beyond_it():
    g = Grid(0.0, 0.0, 0.1, 40, 30)
    x, y = g.centers()
    guess = Dem(g, {"elevation": 0.2 * x})
    # the ground stands 0.6 m above the guess; the first pass measured only its left half
    first_z = np.where(x < 2.0, 0.2 * x + 0.6, np.nan)
    refined, found = refined_prior(guess, Dem(g, {"elevation": first_z, "sigma": np.full(g.shape, 0.01)}))
    np.testing.assert_allclose(refined.elevation, 0.2 * x + 0.6, atol=1e-9)  # the shape of the guess beyond
    assert found["offset_median_m"] == pytest.approx(0.6) and found["cells_measured"] == int((x < 2.0).sum())
    s = refined.bands["sigma"]
    assert np.all(s[x < 1.9] == 0.01) and np.all(s[x > 2.1] == 0.5)


def test_a_design_far_below_the_ground_as_prior(lowered_design, lidar_survey, tmp_path):
    """The design 60 cm below the ground as the prior of a rig without LiDAR: the same survey as from LiDAR.

    Taken as a measurement (the gate of 0.5 m around it) the survey loses the ground; coarse to fine it
    matches the LiDAR prior's survey of the same images (same noise): median |error| within 0.15 cm,
    coverage within a tenth."""
    with pytest.raises(DegenerateCaptureError, match="dense points survived"):
        run(SAMPLE, RIG, lowered_design, tmp_path / "measured", SurveyConfig(prior_kind="measured"))
    r = run(SAMPLE, RIG, lowered_design, tmp_path / "guess", SurveyConfig())
    e = evaluate(tmp_path / "guess", SAMPLE / "truth" / "asbuilt.tif")
    assert e["median_abs_cm"] == pytest.approx(lidar_survey["median_abs_cm"], abs=0.15)
    assert abs(e["mean_cm"] - lidar_survey["mean_cm"]) < 0.3
    assert e["coverage"] > 0.9 * lidar_survey["coverage"]
    p = json.loads((tmp_path / "guess" / "survey.json").read_text())["prior"]
    assert p["kind"] == "guess" and p["why"] == "a design" and p["passes"] == 2
    # The first pass saw the cut: the ground 60 cm above the design, to the survey's noise and the
    # sample's own as-built departures from its design (a few cm, with a spoil pile).
    assert p["first_pass"]["offset_median_m"] == pytest.approx(CUT_M, abs=0.05)
    assert r.summary["prior"] == p
    # the mount check holds the survey against its poses and stereo, never against a guess prior
    mc = r.summary["mount_check"]
    assert mc["ok"] and {e["reference"] for e in mc["estimates"]} <= {"poses", "stereo"}
    assert not list(tmp_path.glob("inspect-first-pass-*"))


def test_design_prior_needs_a_region_and_to_cover_it(tmp_path):
    site, rig = load_site(SAMPLE), load_rig(RIG)
    d = load_design(SAMPLE / "design" / "design.xml")
    dem = design_prior(d, site, rig, None)  # the site's roi_vehicle_m, and 2 m around it where the design is
    x, y = dem.grid.centers()
    r = site.roi_vehicle_m
    in_roi = (x > r[0]) & (x < r[1]) & (y > r[2]) & (y < r[3])
    assert dem.tags["prior_kind"] == "guess" and np.isfinite(dem.elevation[in_roi]).all()
    far = load_design("plane:0")  # unbounded: covers anything
    assert np.isfinite(design_prior(far, site, rig, (3.5, 9.5, -6.5, 6.5)).elevation).all()
    off = write_landxml(tmp_path / "off.xml", {"s": (d.points + [500.0, 0.0, 0.0], d.faces)})
    with pytest.raises(InputDataError, match="does not cover the region surveyed"):
        design_prior(load_design(off), site, rig, None)
