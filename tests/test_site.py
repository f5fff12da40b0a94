"""site.yaml: the region of interest is parsed once (Site.roi_vehicle_m) and is what every stage uses."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml

from inspect_cli import prior as prior_stage
from inspect_cli.errors import SchemaError
from inspect_cli.rig import load_rig
from inspect_cli.site import load_site, parse_roi_vehicle
from inspect_cli.survey.run import run as survey_run


def _with_roi(src, dst, roi):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("calibration"))
    meta = yaml.safe_load((dst / "site.yaml").read_text())
    meta["roi_vehicle_m"] = roi
    (dst / "site.yaml").write_text(yaml.safe_dump(meta))
    return dst


def test_roi_forms():
    assert parse_roi_vehicle([1, 2, 3, 4], "x") == (1.0, 2.0, 3.0, 4.0)
    assert parse_roi_vehicle({"xmin": 1, "xmax": 2, "ymin": 3, "ymax": 4}, "x") == (1.0, 2.0, 3.0, 4.0)
    assert parse_roi_vehicle(None, "x") is None
    for bad in ([1, 2, 3], [2, 1, 3, 4], ["1", 2, 3, 4], [1, 2, float("nan"), 4], "1,2,3,4", {"xmin": 1}):
        with pytest.raises(SchemaError, match="site.yaml: roi_vehicle_m"):
            parse_roi_vehicle(bad, "site.yaml: roi_vehicle_m")


def test_survey_uses_the_list_form_roi(tiny_site, tmp_path):
    roi = [5.0, 8.0, -3.0, 3.0]
    site = load_site(_with_roi(tiny_site, tmp_path / "site", roi))
    assert site.roi_vehicle_m == tuple(roi)
    rig = load_rig(site.root / "truth" / "rig.yaml")
    # A prior wider than the ROI: the survey must still keep to the site's ROI, not the prior's extent.
    wide = prior_stage.PriorConfig(roi=(2.0, 11.0, -8.0, 8.0))
    p = prior_stage.run(site, rig, wide, tmp_path / "prior.tif")
    s = survey_run(site, rig, p.paths[0], tmp_path / "survey")
    assert s.summary["roi"] == roi
    X, Y = s.dem.grid.centers()
    seen = np.isfinite(s.dem.elevation)
    assert seen.any()
    half = s.dem.grid.cell_m / 2
    assert X[seen].min() >= roi[0] - half and X[seen].max() <= roi[1] + half
    assert Y[seen].min() >= roi[2] - half and Y[seen].max() <= roi[3] + half


def test_site_folder_messages(tmp_path):
    from inspect_cli.errors import InputDataError

    with pytest.raises(InputDataError, match="does not exist"):
        load_site(tmp_path / "nowhere")
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputDataError, match="is a file"):
        load_site(tmp_path / "f")
    with pytest.raises(InputDataError, match="has no site.yaml"):
        load_site(tmp_path)


def test_a_job_folder_is_not_a_site(tmp_path):
    from inspect_cli.errors import InputDataError

    (tmp_path / "site.yaml").write_text("kind: job\nstations: [station-01, station-02]\n")
    with pytest.raises(InputDataError, match="job of 2 station.*inspect survey JOB"):
        load_site(tmp_path)
