"""`inspect evaluate`: a readable summary on stderr, and a clear message for a reference that is not one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from inspect_cli.cli.main import app
from inspect_cli.errors import InputDataError
from inspect_cli.io.dem import Dem, Grid, grid_mesh, write_dem
from inspect_cli.landxml import write_landxml
from inspect_cli.survey.evaluate import evaluate, summary_rows

runner = CliRunner()
GRID = Grid(0.0, -2.0, 0.05, 80, 80)  # 4 m x 4 m


def _terrain(x, y):
    return 0.2 * np.sin(x) + 0.1 * np.cos(1.3 * y) + 0.05 * x


@pytest.fixture
def dems(tmp_path):
    """A reference DEM and a survey 1 cm above it with 2 mm of noise (seed 0)."""
    xc, yc = GRID.centers()
    ref = _terrain(xc, yc)
    noise = np.random.default_rng(0).normal(0.0, 0.002, ref.shape)
    write_dem(tmp_path / "ref.tif", Dem(GRID, {"elevation": ref}))
    write_dem(tmp_path / "survey" / "dem.tif", Dem(GRID, {"elevation": ref + 0.01 + noise}))
    return tmp_path / "survey", tmp_path / "ref.tif"


def test_summary_rows_are_cm_side_by_side(dems):
    out, ref = dems
    r = evaluate(out, ref)
    rows = {name: (as_is, aligned) for name, as_is, aligned in summary_rows(r)}
    # as-is: the 1 cm offset put in; the alignment takes it out, leaving the 2 mm noise (and its grid sampling)
    assert rows["mean error"][0] == f"{r['mean_cm']:+.2f} cm" and r["mean_cm"] == pytest.approx(1.0, abs=0.02)
    assert abs(r["aligned"]["mean_cm"]) < 0.05 and rows["mean error"][1].endswith(" cm")
    assert rows["median |error|"][0] == f"{r['median_abs_cm']:.2f} cm"
    assert rows["std"] == (f"{r['std_cm']:.2f} cm", f"{r['aligned']['std_cm']:.2f} cm")
    assert rows["coverage"] == ("100.0 %", "100.0 %")
    assert rows["alignment shift"][1].endswith(" cm") and rows["alignment rotation"][1].endswith(" deg")


def test_cli_evaluate_prints_a_table_not_truncated_json(dems):
    out, ref = dems
    r = runner.invoke(app, ["evaluate", str(out), "--reference", str(ref)])
    assert r.exit_code == 0, r.output
    err = r.stderr
    assert "as-is" in err and "aligned" in err
    for label in ("median |error|", "mean error", "std", "RMSE", "coverage", "alignment shift"):
        assert label in err, label
    assert "..." not in err and "{" not in err and "rotation_deg" not in err
    assert r.stdout == ""  # stdout only with --json
    r = runner.invoke(app, ["-q", "evaluate", str(out), "--reference", str(ref), "--json"])
    assert r.exit_code == 0 and r.stderr == ""
    e = json.loads(r.stdout)
    assert e["count"] == GRID.nx * GRID.ny and len(e["aligned"]["rotation_deg"]) == 3


def test_a_landxml_reference_says_designs_go_to_report(dems, tmp_path):
    out, _ = dems
    g = Grid(-0.5, -2.5, 1.0, 6, 6)
    xs, ys = g.centers()
    design = write_landxml(tmp_path / "design.xml", {"s": grid_mesh(g, _terrain(xs, ys))})
    with pytest.raises(InputDataError, match="designs go to `inspect report`"):
        evaluate(out, design)
    r = runner.invoke(app, ["evaluate", str(out), "--reference", str(design)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "a LandXML design, not a reference surface: designs go to `inspect report`" in " ".join(
        r.output.split()
    )


@pytest.mark.parametrize("name", ["frame.png", "frame.tif", "frame.jpg"])
def test_an_image_is_not_a_dem(dems, tmp_path, name):
    # a camera frame (no transform, no CRS) read as a DEM would be pixels 1 m wide at the origin
    out, ref = dems
    img = tmp_path / name
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (40, 60), dtype=np.uint8)).save(img)
    r = runner.invoke(app, ["evaluate", str(out), "--reference", str(img)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert f"{name}: not a DEM (no georeferencing)" in " ".join(r.output.split())
    r = runner.invoke(app, ["evaluate", str(img), "--reference", str(ref)])
    assert r.exit_code == 1 and "not a DEM (no georeferencing)" in " ".join(r.output.split())


def test_other_files_are_not_a_dem_either(dems, tmp_path):
    out, _ = dems
    cloud = tmp_path / "asbuilt.ply"
    cloud.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(InputDataError, match=r"asbuilt.ply: not a DEM \(.ply\)"):
        evaluate(out, cloud)
    with pytest.raises(InputDataError, match="reference not found"):
        evaluate(out, tmp_path / "nope.tif")


def test_a_survey_in_us_feet_is_evaluated_in_centimetres(tmp_path):
    """The same ground in EPSG:26945 (metres) and EPSG:2229 (US survey feet, the same projection): equal errors
    in cm, to the float32 storage of heights near 30 m (~2e-6 m); the alignment's centroid in each CRS's unit."""
    ft = 1200.0 / 3937.0
    x0, y0 = 1_950_000.0, 600_000.0
    xc, yc = GRID.centers()
    ref = _terrain(xc, yc) + 30.0
    noise = np.random.default_rng(0).normal(0.0, 0.002, ref.shape)
    out = {}
    for crs, k in (("EPSG:26945", 1.0), ("EPSG:2229", ft)):
        g = Grid((x0 + GRID.x0_m) / k, (y0 + GRID.y0_m) / k, GRID.cell_m / k, GRID.nx, GRID.ny)
        d = tmp_path / crs.replace(":", "")
        write_dem(d / "ref.tif", Dem(g, {"elevation": ref / k}, crs=crs))
        write_dem(d / "survey" / "dem.tif", Dem(g, {"elevation": (ref + 0.01 + noise) / k}, crs=crs))
        out[crs] = evaluate(d / "survey", d / "ref.tif")
    m, f = out["EPSG:26945"], out["EPSG:2229"]
    assert m["mean_cm"] == pytest.approx(1.0, abs=0.05)  # the 1 cm put in, 2 mm noise over 6400 cells
    for key in ("median_abs_cm", "mean_cm", "std_cm", "rmse_cm"):
        assert f[key] == pytest.approx(m[key], abs=1e-3), key
        assert f["aligned"][key] == pytest.approx(m["aligned"][key], abs=1e-3), key
    assert f["coverage"] == pytest.approx(m["coverage"])
    np.testing.assert_allclose(
        np.asarray(f["aligned"]["about"][:2]) * ft, m["aligned"]["about"][:2], atol=1e-3
    )
    assert "US survey foot" in f["units"] and "units" not in m
