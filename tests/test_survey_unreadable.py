"""One unreadable frame (a truncated PNG) is skipped with a warning naming it; too few readable frames fail."""

from __future__ import annotations

import json
import logging
import shutil

import pytest

from inspect_cli import prior as prior_stage
from inspect_cli.errors import DegenerateCaptureError
from inspect_cli.rig import load_rig
from inspect_cli.site import load_site
from inspect_cli.survey.run import run as survey_run


def _truncate(png):
    data = png.read_bytes()
    png.write_bytes(data[: len(data) // 3])


@pytest.mark.slow
def test_a_truncated_frame_is_skipped_and_named(tiny_site_no_calibration, tmp_path, caplog):
    site = tmp_path / "site"
    shutil.copytree(tiny_site_no_calibration, site)
    rig = load_rig(site / "truth" / "rig.yaml")
    p = prior_stage.run(load_site(site), rig, prior_stage.PriorConfig(), tmp_path / "prior.tif")
    bad = site / "survey" / "left" / "000005.png"
    _truncate(bad)
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        s = survey_run(load_site(site), rig, p.paths[0], tmp_path / "out")
    assert s.summary["unreadable_frames"] == [5]
    assert 5 not in s.summary["blurred_frames"]
    assert any("000005.png" in r.getMessage() and "unreadable" in r.getMessage() for r in caplog.records)
    assert json.loads((tmp_path / "out" / "survey.json").read_text())["unreadable_frames"] == [5]
    assert s.summary["area_m2"] > 10  # the rest of the sweep still surveys the ground

    for k in range(12):
        if k != 5:
            _truncate(site / "survey" / "right" / f"{k:06d}.png")
    with pytest.raises(DegenerateCaptureError, match="decoded"):
        survey_run(load_site(site), rig, p.paths[0], tmp_path / "out2")
    assert not (tmp_path / "out2").exists()
