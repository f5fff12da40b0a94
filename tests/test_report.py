"""Report stage: closed-form synthetic cases, significance, hotspots, sections, checkpoints, outputs, CLI, browser."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from markupsafe import escape
from typer.testing import CliRunner

from inspect_cli import __version__
from inspect_cli.cli.main import app
from inspect_cli.design import load_design, parse_plane
from inspect_cli.errors import InputDataError, ParameterError
from inspect_cli.io.dem import Dem, Grid, grid_mesh, read_dem, write_dem
from inspect_cli.landxml import write_landxml
from inspect_cli.report import ReportConfig, run
from inspect_cli.report import analysis as A
from inspect_cli.report.config import (
    CLASS_ABOVE,
    CLASS_BELOW,
    CLASS_UNCERTAIN,
    CLASS_WITHIN,
    parse_section,
    parse_tolerance,
)

GRID = Grid(0.0, -3.0, 0.05, 160, 120)  # 8 m x 6 m, 19,200 cells
GRADE = 0.1  # design rises 10 % along +x


def design_z(x, y):
    return GRADE * x - 1.0


def tin_file(path: Path, unit_m: float = 1.0, linear_unit: str = "meter") -> Path:
    """The design plane as a LandXML TIN covering the whole grid, coordinates divided by ``unit_m``."""
    g = Grid(-2.0, -5.0, 2.0, 6, 5)  # vertices (cell centres) x -1..9, y -4..4 every 2 m
    xs, ys = g.centers()
    pts, faces = grid_mesh(g, design_z(xs, ys))
    return write_landxml(path, {"plane": (pts / unit_m, faces)}, linear_unit=linear_unit)


def dem_with(offset, sigma=None, grid=GRID, holes=None) -> Dem:
    xc, yc = grid.centers()
    z = design_z(xc, yc) + offset(xc, yc)
    if holes is not None:
        z[holes(xc, yc)] = np.nan
    bands = {"elevation": z}
    if sigma is not None:
        bands["sigma"] = np.full(grid.shape, sigma)
        bands["count"] = np.ones(grid.shape)
    return Dem(grid, bands)


def deviation(dem: Dem, cfg=ReportConfig(), design=None):
    d = design or parse_plane(f"plane:0,0,-1,0,{GRADE * 100}")
    dv = A.compute_deviation(dem, d, cfg)
    return dv, A.statistics(dv, cfg, d.area_2d_m2)


def test_plane_offset_2cm_gives_bias_and_cut_volume():
    dem = dem_with(lambda x, y: np.full_like(x, 0.02), sigma=0.002)
    dv, r = deviation(dem)
    area = GRID.nx * GRID.ny * GRID.cell_m**2
    st, v, a = r["statistics"], r["volumes"], r["areas"]
    # no noise was put in: exact up to float arithmetic
    assert st["mean_m"] == pytest.approx(0.02, abs=1e-9) and st["median_m"] == pytest.approx(0.02, abs=1e-9)
    assert st["std_m"] < 1e-9 and st["rmse_m"] == pytest.approx(0.02, abs=1e-9)
    assert v["cut_m3"] == pytest.approx(0.02 * area, rel=1e-9) and v["fill_m3"] == 0.0
    assert v["net_m3"] == pytest.approx(0.02 * area, rel=1e-9)
    assert v["cut_beyond_tolerance_m3"] == 0.0
    # 0.02 + 1.96 * 0.002 = 0.0239 < 0.03: every cell within
    assert a["percent_within"] == 100.0 and r["verdict"] == "pass"
    # offset 4 cm: everything above tolerance, volume beyond tolerance 1 cm x area
    dv, r = deviation(dem_with(lambda x, y: np.full_like(x, 0.04), sigma=0.002))
    assert r["areas"]["percent_above"] == 100.0 and r["verdict"] == "fail"
    assert r["volumes"]["cut_beyond_tolerance_m3"] == pytest.approx(0.01 * area, rel=1e-9)


def test_gaussian_bump_volume_and_hotspot():
    h, s, x0, y0 = 0.10, 0.4, 4.0, 0.0

    def bump(x, y):
        return h * np.exp(-((x - x0) ** 2 + (y - y0) ** 2) / (2 * s**2))

    def pit(x, y):
        return -0.08 * np.exp(-((x - 1.5) ** 2 + (y + 1.5) ** 2) / (2 * 0.3**2))

    dem = dem_with(lambda x, y: bump(x, y) + pit(x, y))
    cfg = ReportConfig()
    dv, r = deviation(dem, cfg)
    # closed form: integral of h exp(-r^2 / 2 s^2) = 2 pi h s^2; cell sums of a smooth Gaussian on 5 cm cells
    # agree to far better than 0.1 %
    assert r["volumes"]["cut_m3"] == pytest.approx(2 * np.pi * h * s**2, rel=1e-3)
    assert r["volumes"]["fill_m3"] == pytest.approx(2 * np.pi * 0.08 * 0.3**2, rel=1e-3)
    # extremes at the cell centres nearest the bump's peak and the pit's bottom (half a 5 cm cell away at most)
    mx, mn = r["statistics"]["max_at"], r["statistics"]["min_at"]
    assert (mx["x_m"], mx["y_m"]) == (pytest.approx(x0, abs=0.026), pytest.approx(y0, abs=0.026))
    assert (mn["x_m"], mn["y_m"]) == (pytest.approx(1.5, abs=0.026), pytest.approx(-1.5, abs=0.026))
    hs, labels = A.hotspots(dv, cfg)
    assert [x["kind"] for x in hs] == ["above", "below"]
    top = hs[0]
    # out of tolerance where h exp(-r^2/2s^2) > 0.03: a disc of radius s sqrt(2 ln(h/0.03))
    r_out = s * np.sqrt(2 * np.log(h / 0.03))
    assert top["area_m2"] == pytest.approx(np.pi * r_out**2, rel=0.03)
    assert top["centroid_x_m"] == pytest.approx(x0, abs=0.01) and top["centroid_y_m"] == pytest.approx(
        y0, abs=0.01
    )
    assert top["max_deviation_m"] == pytest.approx(h, abs=2e-3)
    assert hs[1]["max_deviation_m"] == pytest.approx(-0.08, abs=2e-3) and hs[1]["volume_m3"] < 0
    assert labels.max() == 2 and (labels == 1).sum() == top["cells"]


def test_significance_marks_uncertain_cells():
    # deviation 2 cm, sigma 1 cm: the 3 cm limit is within 1.96 sigma -> uncertain, never "within"
    dv, r = deviation(dem_with(lambda x, y: np.full_like(x, 0.02), sigma=0.01))
    assert (dv.cls[dv.covered] == CLASS_UNCERTAIN).all()
    assert r["verdict"] == "inconclusive" and not r["pass"]
    # deviation 6 cm, sigma 1 cm: 6 - 1.96 > 3 -> above for sure
    dv, _ = deviation(dem_with(lambda x, y: np.full_like(x, 0.06), sigma=0.01))
    assert (dv.cls[dv.covered] == CLASS_ABOVE).all()
    dv, _ = deviation(dem_with(lambda x, y: np.full_like(x, -0.06), sigma=0.01))
    assert (dv.cls[dv.covered] == CLASS_BELOW).all()
    dv, _ = deviation(dem_with(lambda x, y: np.zeros_like(x), sigma=0.01))
    assert (dv.cls[dv.covered] == CLASS_WITHIN).all()


def test_no_data_is_never_filled_and_counts_as_uncovered():
    dv, r = deviation(dem_with(lambda x, y: np.zeros_like(x), sigma=0.002, holes=lambda x, y: x < 2.0))
    a = r["areas"]
    assert a["percent_uncovered"] == pytest.approx(25.0) and a["percent_within"] == pytest.approx(75.0)
    assert np.isnan(dv.deviation_m[:, :40]).all()
    # 75 % covered < 90 % required: no verdict
    assert r["verdict"] == "inconclusive" and any("surveyed" in m for m in r["verdict_reasons"])


def test_no_overlap_is_a_clear_error(tmp_path):
    far = Grid(100.0, 100.0, 0.05, 50, 50)
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.zeros_like(x), sigma=0.01, grid=far))
    with pytest.raises(InputDataError, match="does not overlap"):
        run(tmp_path, tin_file(tmp_path / "d.xml"), tmp_path / "rep")
    assert not (tmp_path / "rep").exists()


def test_design_in_feet_against_metres(tmp_path, caplog):
    d = load_design(tin_file(tmp_path / "ft.xml", unit_m=0.3048, linear_unit="foot"))
    assert any(
        "foot" in n and "converted to metres" in n for n in d.notes
    )  # run() copies notes into warnings
    _, r = deviation(dem_with(lambda x, y: np.full_like(x, 0.02), sigma=0.002), design=d)
    # after conversion the comparison is exact again (up to LandXML's 0.1 mm rounding of a foot value)
    assert r["statistics"]["mean_m"] == pytest.approx(0.02, abs=1e-4)
    # every cell on the grid is within; the TIN (10 m x 8 m) is larger than the 8 m x 6 m grid, and the part
    # off the grid counts as not surveyed: one denominator, the whole design
    a = r["areas"]
    assert a["within_area_m2"] == pytest.approx(a["design_area_on_grid_m2"]) == pytest.approx(48.0)
    # (LandXML keeps 0.1 mm of a foot value: the TIN's area is 80 m2 to a few 1e-6)
    assert a["design_area_m2"] == pytest.approx(80.0, rel=1e-5)
    assert a["percent_within"] == pytest.approx(60.0, rel=1e-5)
    assert a["percent_uncovered"] == pytest.approx(40.0, rel=1e-5)


@pytest.mark.slow
def test_full_run_outputs(tmp_path):
    def shape(x, y):
        return 0.02 + 0.06 * np.exp(-((x - 5) ** 2 + (y - 1) ** 2) / 0.1)

    write_dem(
        tmp_path / "survey" / "dem.tif",
        dem_with(shape, sigma=0.003, holes=lambda x, y: (x - 2) ** 2 + (y + 1) ** 2 < 0.3),
    )
    cp = tmp_path / "check.csv"
    xy = np.array([[1.0, 0.0], [3.0, 1.0], [6.0, -2.0], [7.0, 2.0], [50.0, 50.0]])
    e = np.array([0.01, -0.01, 0.02, -0.02, 0.0])
    zc = design_z(xy[:, 0], xy[:, 1]) + shape(xy[:, 0], xy[:, 1]) - e
    cp.write_text(
        "name,x,y,z\n"
        + "".join(
            f"cp{i},{a},{b},{c:.9f}\n" for i, (a, b, c) in enumerate(zip(xy[:, 0], xy[:, 1], zc, strict=True))
        )
    )
    cfg = ReportConfig(section=(0.5, -2.5, 7.5, 2.5), export_grid=True)
    res = run(tmp_path / "survey", tin_file(tmp_path / "d.xml"), tmp_path / "rep", cfg, checkpoints=cp)
    out = tmp_path / "rep"
    for f in ("report.html", "deviation.png", "deviation.tif", "summary.json", "hotspots.csv", "hotspots.geojson",
              "terrain_grid.png", "terrain_grid.npy", "terrain_grid.json"):  # fmt: skip
        assert (out / f).is_file(), f
    # strict JSON (no NaN)
    s = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert s["statistics"]["count"] == res.summary["statistics"]["count"]
    c = s["checkpoints"]
    assert c["used"] == 4 and c["outside_or_no_data"] == 1
    # the DEM is sampled bilinearly on a surface that is linear + a smooth bump: residuals are e to < 1 mm
    assert c["rmse_m"] == pytest.approx(np.sqrt(np.mean(e[:4] ** 2)), abs=1e-3)
    assert c["le90_normal_m"] == pytest.approx(1.6449 * c["rmse_m"])
    # deviation.tif: three bands, classes and no-data
    t = read_dem(out / "deviation.tif")
    assert list(t.bands) == ["deviation", "sigma", "class"]
    cls = t.bands["class"]
    assert set(np.unique(cls[np.isfinite(cls)])) <= {0, 1, 2, 3, 4} and (cls == 0).sum() > 0
    # sections: the along line follows the 10 % fall line; a1 ~ 0.1 as the as-built is the plane + 2 cm + a bump
    along = next(x for x in s["sections"] if x["name"] == "along")
    assert along["azimuth_deg"] == pytest.approx(0.0, abs=1e-6)
    assert along["fit"]["a1"] == pytest.approx(GRADE, abs=0.02)
    assert any(x["name"] == "user" and x["samples"] > 100 for x in s["sections"])
    # hotspots: one cut-remaining region round (5, 1)
    gj = json.loads((out / "hotspots.geojson").read_text())
    assert len(gj["features"]) == s["hotspots"]["count"] == 1
    f = gj["features"][0]
    assert f["geometry"]["type"] == "Polygon" and f["properties"]["kind"] == "above"
    ring = np.array(f["geometry"]["coordinates"][0])
    assert ring[:, 0].min() < 5 < ring[:, 0].max() and ring[:, 1].min() < 1 < ring[:, 1].max()
    assert len((out / "hotspots.csv").read_text().strip().splitlines()) == 2
    # the HTML is self-contained: images inline, no external references
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5 and 'src="http' not in html and "<link" not in html
    assert f"inspect {__version__}" in html
    # pseudo-image (EGTN eqs. 8-14): in [0, 1], row 0 = smallest y
    img = np.load(out / "terrain_grid.npy")
    assert img.shape == GRID.shape and img.min() == 0.0 and img.max() == 1.0
    # existing output without force
    with pytest.raises(ParameterError, match="`force=True`"):
        run(tmp_path / "survey", tin_file(tmp_path / "d.xml"), out, cfg)


def test_pseudo_image_orientation_and_normalisation():
    g = Grid(0.0, 0.0, 1.0, 4, 3)
    xc, yc = g.centers()
    z = 10.0 + yc + 0.1 * xc
    z[0, 0] = np.nan  # top-left of the GeoTIFF = largest y, smallest x
    img, valid, meta = A.pseudo_image(Dem(g, {"elevation": z}))
    # eq. 10: i_y counts from y_min, so the GeoTIFF's last row is row 0 here
    assert not valid[-1, 0] and valid.sum() == 11
    assert img[-1, 0] == 0.0  # eq. 11: no data -> 0 (bottom of the range)
    # valid z spans 10.55 (y 0.5, x 0.5) .. 12.85 (y 2.5, x 3.5): 2.3 m; row 0 = y 0.5, last row = y 2.5
    assert img.max() == 1.0 and img[0, 0] == 0.0 and valid[0, 0]  # the lowest valid cell, not the fill
    assert img[0, 1] == pytest.approx(0.1 / 2.3)  # y 0.5, x 1.5: z 10.65
    assert img[-1, 1] == pytest.approx(2.1 / 2.3)  # y 2.5, x 1.5: z 12.65
    assert img[-1, -1] == 1.0 and img[0, -1] == pytest.approx(0.3 / 2.3)  # x 3.5 at y 2.5 / y 0.5
    assert meta["grid_width"] == 4 and meta["grid_height"] == 3


def test_dem_without_sigma_skips_significance(tmp_path):
    write_dem(
        tmp_path / "asbuilt.tif",
        Dem(GRID, {"elevation": dem_with(lambda x, y: np.full_like(x, 0.02)).elevation}),
    )
    dem, _ = __import__("inspect_cli.report", fromlist=["load_asbuilt"]).load_asbuilt(
        tmp_path / "asbuilt.tif"
    )
    dv, r = deviation(dem)
    assert (
        dv.sigma_m is None
        and r["areas"]["percent_uncertain"] == 0.0
        and r["areas"]["percent_within"] == 100.0
    )


def test_parse_options():
    assert parse_tolerance("-0.03,+0.03") == (-0.03, 0.03)
    assert parse_tolerance("0.05") == (-0.05, 0.05)
    assert parse_tolerance("-0.05,0.02") == (-0.05, 0.02)
    with pytest.raises(ParameterError, match="--tolerance"):
        parse_tolerance("0.03,-0.03", "--tolerance")
    with pytest.raises(ParameterError, match="--tolerance"):
        parse_tolerance("abc", "--tolerance")
    assert parse_section("0,0,1,1") == (0, 0, 1, 1)
    with pytest.raises(ParameterError, match="--section.*finite"):
        parse_section("nan,0,1,1", "--section")
    with pytest.raises(ParameterError, match="--tolerance.*finite"):
        parse_tolerance("nan", "--tolerance")
    with pytest.raises(ParameterError, match="--section"):
        parse_section("0,0,1", "--section")


@pytest.mark.parametrize(
    "text, expected",
    [("3cm", (-0.03, 0.03)), ("30mm", (-0.03, 0.03)), ("0.03m", (-0.03, 0.03)), ("0.03", (-0.03, 0.03)),
     ("-5cm,+2cm", (-0.05, 0.02)), ("-50mm, 0.02m", (-0.05, 0.02)), ("3 CM", (-0.03, 0.03)), ("0.5", (-0.5, 0.5)),
     ("3m", (-3.0, 3.0))],
)  # fmt: skip
def test_tolerance_takes_units(text, expected):
    lo, hi = parse_tolerance(text)
    assert (lo, hi) == (pytest.approx(expected[0]), pytest.approx(expected[1]))


@pytest.mark.parametrize(
    "text, hint",
    [("3", "did you mean 3cm?"), ("-3,+3", "did you mean -3cm,+3cm?"), ("30", "did you mean 30mm?"),
     ("-5cm,3", "did you mean -5cm,3cm?")],
)  # fmt: skip
def test_bare_tolerance_above_half_a_metre_is_refused_with_the_unit_it_meant(text, hint):
    # taken as metres, --tolerance 3 put every cell "within" +-3 m: no hotspot, a pass (issue 18)
    with pytest.raises(ParameterError) as e:
        parse_tolerance(text, "--tolerance")
    m = str(e.value)
    assert m.startswith(f"--tolerance {text}: ") and "m is not a plausible cut tolerance" in m and hint in m


def test_tolerance_in_metres_on_purpose_warns_in_the_report(tmp_path):
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.full_like(x, 0.4), sigma=0.002))
    res = run(
        tmp_path / "dem.tif",
        f"plane:0,0,-1,0,{GRADE * 100}",
        tmp_path / "rep",
        ReportConfig(tolerance_m=(-3, 3)),
    )
    w = [x for x in res.summary["warnings"] if x.startswith("tolerance -3 / +3 m")]
    assert len(w) == 1 and "wider than any cut tolerance" in w[0]
    assert w[0] in (tmp_path / "rep" / "report.html").read_text()


def test_the_surveys_mount_check_warns_in_the_report(tmp_path):
    """A survey whose own data put the camera off its rig (survey.json mount_check): the report says so, in
    its warnings and on its page, instead of a verdict that looks as sound as any other."""
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.zeros_like(x), sigma=0.002))
    w = "mount check: the visual poses against the kinematic ones put the camera off the rig r.yaml: x +4.8 cm"
    (tmp_path / "survey.json").write_text(json.dumps({"mount_check": {"warnings": [w]}, "inputs": {}}))
    res = run(tmp_path / "dem.tif", f"plane:0,0,-1,0,{GRADE * 100}", tmp_path / "rep")
    assert f"survey: {w}" in res.summary["warnings"]
    assert html.escape(f"survey: {w}") in (tmp_path / "rep" / "report.html").read_text()


def test_checkpoints_from_a_headerless_export(tmp_path):
    """A PNEZD export (no header) reads with its column order, and a header of other words reads too."""
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.zeros_like(x), sigma=0.003))
    xy = np.array([[1.0, 0.5], [3.0, 1.0], [6.0, -2.0]])
    design = f"plane:0,0,-1,0,{GRADE * 100}"
    cp = tmp_path / "cp.txt"
    z = design_z(xy[:, 0], xy[:, 1]) - 0.01  # the DEM lies on the design: 1 cm above these points
    cp.write_text(
        "".join(f"P{i} {y} {x} {zi:.6f} grade\n" for i, ((x, y), zi) in enumerate(zip(xy, z, strict=True)))
    )
    res = run(tmp_path / "dem.tif", design, tmp_path / "rep", checkpoints=cp, checkpoint_columns="PNEZD")
    c = res.summary["checkpoints"]
    assert c["used"] == 3 and c["mean_m"] == pytest.approx(0.01, abs=1e-6)  # DEM minus checkpoint
    assert [r["name"] for r in c["residuals"]] == ["P0", "P1", "P2"]
    with pytest.raises(InputDataError, match="`checkpoints` .*no header row"):
        run(tmp_path / "dem.tif", design, tmp_path / "rep2", checkpoints=cp)


def test_cheap_argument_checks_come_before_the_analysis(tmp_path, monkeypatch):
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.zeros_like(x), sigma=0.01))
    (tmp_path / "rep").mkdir()

    def no_work(*args, **kwargs):
        pytest.fail("the analysis ran before the arguments were checked")

    monkeypatch.setattr(A, "compute_deviation", no_work)
    with pytest.raises(ParameterError, match="`force=True`"):
        run(tmp_path / "dem.tif", "plane:-1", tmp_path / "rep")
    with pytest.raises(InputDataError, match="`checkpoints` .*not found"):
        run(tmp_path / "dem.tif", "plane:-1", tmp_path / "rep2", checkpoints=tmp_path / "nope.csv")
    with pytest.raises(ParameterError, match="`section` .*misses"):
        run(tmp_path / "dem.tif", "plane:-1", tmp_path / "rep2", ReportConfig(section=(50, 50, 60, 60)))
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputDataError, match="not a folder"):
        run(tmp_path / "dem.tif", "plane:-1", tmp_path / "file")
    assert not (tmp_path / "rep2").exists() and list((tmp_path / "rep").iterdir()) == []


def test_missing_asbuilt(tmp_path):
    with pytest.raises(InputDataError, match="no dem.tif"):
        run(tmp_path, "plane:0", tmp_path / "rep")


runner = CliRunner()


def test_cli_report(tmp_path):
    r = runner.invoke(app, ["report", "--help"])
    assert r.exit_code == 0 and "--tolerance" in r.output and "--export-grid" in r.output
    write_dem(tmp_path / "out" / "dem.tif", dem_with(lambda x, y: np.full_like(x, 0.02), sigma=0.002))
    r = runner.invoke(
        app,
        ["-q", "report", str(tmp_path / "out"), "--design", f"plane:0,0,-1,0,{GRADE * 100}", "-o", str(tmp_path / "rep"),
         "--tolerance", "-0.03,+0.03", "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    for k in ("count", "bias_m", "median_m", "std_m", "rmse_m", "nmad_m", "percent_within", "percent_above",
              "percent_below", "percent_uncovered", "cut_m3", "fill_m3", "net_m3", "pass"):  # fmt: skip
        assert k in d, k
    assert d["pass"] is True and d["bias_m"] == pytest.approx(0.02, abs=1e-9)
    # bad input: design that does not exist -> exit 1, one message, no traceback, no report folder
    r = runner.invoke(
        app,
        [
            "report",
            str(tmp_path / "out"),
            "--design",
            str(tmp_path / "nope.xml"),
            "-o",
            str(tmp_path / "rep2"),
        ],
    )
    assert r.exit_code == 1 and "design file not found" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "rep2").exists()
    r = runner.invoke(
        app,
        [
            "report",
            str(tmp_path / "out"),
            "--design",
            "plane:0",
            "-o",
            str(tmp_path / "rep3"),
            "--tolerance",
            "0.03,-0.03",
        ],
    )
    assert r.exit_code == 1 and "--tolerance" in r.output


def test_cli_report_bad_section(tmp_path):
    write_dem(tmp_path / "out" / "dem.tif", dem_with(lambda x, y: np.full_like(x, 0.02), sigma=0.002))

    def report(section, name):
        args = ["report", str(tmp_path / "out"), "--design", f"plane:0,0,-1,0,{GRADE * 100}", "-o",
                str(tmp_path / name), "--section", section]  # fmt: skip
        return runner.invoke(app, args)

    for section in ("nan,0,1,1", "0,0,inf,1"):
        r = report(section, "rep_nan")
        assert r.exit_code == 1 and "--section" in r.output and "finite" in r.output, r.output
        assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "rep_nan").exists()
    # a line missing the 8 m x 6 m grid altogether
    r = report("100,100,200,100", "rep_out")
    assert r.exit_code == 1 and "--section" in r.output and "misses the survey DEM grid" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "rep_out").exists()
    # a line 1e9 m long is clipped to the grid (x 0..8) instead of being sampled every 2.5 cm along 1e9 m
    r = report("0,0,1e9,0", "rep_long")
    assert r.exit_code == 0, r.output
    user = next(x for x in json.loads((tmp_path / "rep_long" / "summary.json").read_text())["sections"]
                if x["name"] == "user")  # fmt: skip
    assert user["start_m"] == [0.0, 0.0] and user["end_m"] == pytest.approx([8.0, 0.0])
    assert user["length_m"] == pytest.approx(8.0) and 300 < user["samples"] <= 321


@pytest.mark.slow
def test_simulated_site_against_truth(tmp_path):
    """truth/asbuilt.tif vs design/design.xml: our deviation equals truth asbuilt - truth design up to the TIN's linearisation."""
    from inspect_cli.simulate.run import config_for, simulate

    site = tmp_path / "site"
    simulate(site, config_for("crater-slope", "tiny", 0, calibration=False))
    res = run(site / "truth" / "asbuilt.tif", site / "design" / "design.xml", tmp_path / "rep")
    asb, des = read_dem(site / "truth" / "asbuilt.tif"), read_dem(site / "truth" / "design.tif")
    dev = read_dem(tmp_path / "rep" / "deviation.tif").bands["deviation"]
    m = np.isfinite(dev)
    truth = (asb.elevation - des.elevation)[m]
    # the simulator's LandXML design is a coarser TIN of the analytic design: 7 mm worst case on this scene
    assert np.abs(dev[m] - truth).max() < 0.01
    assert res.summary["statistics"]["mean_m"] == pytest.approx(truth.mean(), abs=1e-3)
    assert any("no 'sigma' band" in w for w in res.summary["warnings"])
    assert res.summary["hotspots"]["count"] >= 2  # the crater (over-dug) and the mound (cut remaining)
    kinds = {h["kind"] for h in res.summary["hotspots"]["list"]}
    assert kinds == {"above", "below"}


def _find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture
def chromium() -> str:
    """The browser for the real-browser tests: skipped when absent, except under CI=true where it must be there."""
    found = _find_chromium()
    if found is None:
        if os.environ.get("CI") == "true":
            pytest.fail(
                "CI=true and no chromium on PATH: the real-browser test must run in CI (apt-get install -y chromium)"
            )
        pytest.skip("chromium not installed")
    return found


def _chromium_cmd(chromium: str, profile: Path) -> list[str]:
    return [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
            f"--user-data-dir={profile}"]  # fmt: skip


def _page_width_at(chromium: str, page: Path, width_px: int, tmp: Path) -> dict:
    """scrollWidth of ``page`` laid out ``width_px`` wide, as a phone of that width would.

    Headless Chromium keeps its window at least 500 px wide, so the page is shown in an iframe of
    ``width_px``; the parent reads the frame's layout (file pages may read each other with
    --allow-file-access-from-files) and leaves the figures in the DOM that --dump-dom prints.
    """
    wrap = tmp / f"wrap{width_px}.html"
    wrap.write_text(
        f"""<!DOCTYPE html><html><body style="margin:0"><iframe id="f" src="{page.as_uri()}" width="{width_px}"
 height="1500" style="border:0"></iframe><script>
document.getElementById("f").addEventListener("load", function () {{
  var e = this.contentDocument.scrollingElement;
  document.body.setAttribute("data-measure", JSON.stringify(
    {{scroll_width: e.scrollWidth, inner_width: this.contentWindow.innerWidth, images: this.contentDocument.images.length}}));
}});</script></body></html>"""
    )
    cmd = [*_chromium_cmd(chromium, tmp / "profile"), "--allow-file-access-from-files", "--window-size=800,1500",
           "--virtual-time-budget=10000", "--dump-dom", wrap.as_uri()]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False).stdout
    m = re.search(r'data-measure="([^"]*)"', out)
    assert m, f"the page did not load in chromium: {out[:500]}"
    return json.loads(html.unescape(m.group(1)))


@pytest.mark.slow
def test_report_renders_in_headless_chromium(tmp_path, chromium):
    write_dem(
        tmp_path / "dem.tif",
        dem_with(lambda x, y: 0.02 + 0.06 * np.exp(-((x - 5) ** 2 + y**2) / 0.1), sigma=0.003),
    )
    # the design (10 m x 8 m) is larger than the 8 m x 6 m grid: the maps show its outline and the part off the grid
    run(tmp_path / "dem.tif", load_design(tin_file(tmp_path / "d.xml")), tmp_path / "rep")
    page = tmp_path / "rep" / "report.html"
    shot = tmp_path / "shot.png"
    cmd = [
        *_chromium_cmd(chromium, tmp_path / "profile"),
        f"--screenshot={shot}",
        "--window-size=1400,2000",
        page.as_uri(),
    ]
    subprocess.run(cmd, capture_output=True, timeout=120, check=False)
    assert shot.is_file()
    from PIL import Image

    im = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert im.shape[:2] == (2000, 1400)
    # the page rendered (not blank) and the heatmap's green "within" band is on screen
    green = (np.abs(im - np.array([0x2C, 0xA2, 0x5F])).sum(axis=2) < 30).mean()
    assert im.std() > 20 and green > 0.02
    # on a phone (420 px) nothing runs off the side: wide tables scroll inside their own box, images shrink
    phone = _page_width_at(chromium, page, 420, tmp_path)
    assert phone["inner_width"] == 420 and phone["images"] >= 5
    assert phone["scroll_width"] <= 420, phone
    desk = _page_width_at(chromium, page, 1400, tmp_path)
    assert desk["scroll_width"] <= 1400, desk
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)


def test_interpolated_cells_are_no_data():
    from inspect_cli.report.run import _measured_only

    dem = dem_with(lambda x, y: np.zeros_like(x), sigma=0.01)
    filled = np.zeros(GRID.shape)
    filled[:, :16] = 1.0  # the prior's linear gap fill marks its cells like this
    dem = Dem(GRID, {**dem.bands, "filled": filled})
    out, n = _measured_only(dem, ReportConfig())
    assert (
        n == 16 * GRID.ny
        and np.isnan(out.elevation[:, :16]).all()
        and np.isfinite(out.elevation[:, 16:]).all()
    )
    _, r = deviation(out)
    assert r["areas"]["percent_uncovered"] == pytest.approx(10.0)
    assert _measured_only(dem, ReportConfig(use_filled=True))[1] == 0


@pytest.mark.slow
def test_warnings_crs_mismatch_and_unlabelled_feet(tmp_path):
    # design elevations in feet labelled as metres: as-built (metres) = 0.3048 x design value
    g = Grid(-1.5, -4.5, 1.0, 11, 9)  # vertices x -1..9, y -4..4 every metre
    xs, _ = g.centers()
    zft = 10.0 * xs / 0.3048  # a 1:1 slope, in feet
    p = write_landxml(tmp_path / "d.xml", {"s": grid_mesh(g, zft)}, crs="EPSG:25832")
    xc, yc = GRID.centers()
    write_dem(tmp_path / "dem.tif", Dem(GRID, {"elevation": 10.0 * xc}, crs="EPSG:32632"))
    # Two CRSs (even near-identical ones) are a mix the report does not resolve: one error naming both.
    with pytest.raises(InputDataError, match=r"EPSG:32632.*EPSG:25832"):
        run(tmp_path / "dem.tif", p, tmp_path / "rep")
    assert not (tmp_path / "rep").exists()
    p = write_landxml(tmp_path / "d.xml", {"s": grid_mesh(g, zft)}, crs="EPSG:32632")
    res = run(tmp_path / "dem.tif", p, tmp_path / "rep")
    w = " | ".join(res.summary["warnings"])
    assert "no 'sigma' band" in w
    # the unit mistake is the verdict's first reason (once: not a warning too), and a wrong unit gives no fail
    first = res.summary["verdict_reasons"][0]
    assert first.startswith("the design's elevations look like feet labelled as metres: scaled by 0.3048")
    assert "looks like feet" not in w and "median deviation" not in w
    u = res.summary["checks"]["unit_mismatch"]
    assert (u["plan_factor"], u["vertical_factor"]) == (1.0, 0.3048)
    assert res.verdict == "inconclusive"


def test_band_edges_symmetric_and_one_sided():
    from inspect_cli.report.figures import band_edges

    np.testing.assert_allclose(
        band_edges((-0.03, 0.03)), [-0.12, -0.09, -0.06, -0.03, 0.03, 0.06, 0.09, 0.12]
    )
    e = band_edges((-0.05, 0.0))
    assert np.all(np.diff(e) > 0) and e[3] == -0.05 and e[4] == 0.0


def test_ring_hotspot_inside_point_lies_in_the_region():
    def ring(x, y):
        r = np.hypot(x - 4, y)
        return np.where((r > 1.0) & (r < 1.5), 0.05, 0.0)

    dv, _ = deviation(dem_with(ring))
    hs, labels = A.hotspots(dv, ReportConfig())
    assert len(hs) == 1
    h = hs[0]
    assert h["area_m2"] == pytest.approx(np.pi * (1.5**2 - 1.0**2), rel=0.03)
    # the centroid is the ring's centre, outside the region; the inside point is on the ring
    assert h["centroid_x_m"] == pytest.approx(4.0, abs=0.01) and abs(h["centroid_y_m"]) < 0.01
    r_in = np.hypot(h["inside_x_m"] - 4, h["inside_y_m"])
    assert 1.0 < r_in < 1.5
    row, col, _ = GRID.index(np.array([h["inside_x_m"]]), np.array([h["inside_y_m"]]))
    assert labels[row[0], col[0]] == h["id"]


# --------------------------------------------- issue 18: never a silently wrong answer (samples/tiny-site)

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
FOOT = 0.3048


@pytest.fixture(scope="module")
def sample_survey_dir(sample_survey) -> Path:
    """samples/tiny-site surveyed once with its true rig, on a prior made with `inspect prior` (conftest's
    sample_survey, shared with the guess-prior and ingest tests; read only)."""
    return sample_survey.survey


@pytest.fixture(scope="module")
def tiny_report(sample_survey_dir, tmp_path_factory):
    """The tiny site's survey against its own (metric) design, with the defaults."""
    return run(sample_survey_dir, SAMPLE / "design" / "design.xml", tmp_path_factory.mktemp("rep") / "rep")


def _relabelled_design(path: Path, factor: float, linear_unit: str = "meter") -> Path:
    """The tiny site's design with its coordinates multiplied by ``factor`` and written with ``linear_unit``."""
    d = load_design(SAMPLE / "design" / "design.xml")
    return write_landxml(path, {d.name: (d.points * factor, d.faces)}, linear_unit=linear_unit)


@pytest.mark.slow
def test_design_in_feet_labelled_metres_names_the_factor(sample_survey_dir, tmp_path):
    # Feet written as metres: the design is 3.28 x too large. Before: "1577.53 m2 of the design lie outside the
    # survey DEM grid" and a fail on 62 % "out of tolerance". Now the factor is named and no verdict is given.
    res = run(sample_survey_dir, _relabelled_design(tmp_path / "ft.xml", 1 / FOOT), tmp_path / "rep")
    first = res.summary["verdict_reasons"][0]
    assert first.startswith(
        "the design looks like feet labelled as metres: scaled by 0.3048 it agrees with the survey"
    )
    assert "design x 3.69..35.68" in first and "survey x 3.5" in first and "check the design's units" in first
    assert res.verdict == "inconclusive" and not res.passed
    u = res.summary["checks"]["unit_mismatch"]
    assert u["plan_factor"] == u["vertical_factor"] == FOOT
    # rescaled, the design fits the survey as well as the true design does (the survey's own error, ~1-2 cm)
    assert u["median_abs_scaled_m"] < 0.03 < u["median_abs_as_read_m"]
    assert str(escape(first)) in (tmp_path / "rep" / "report.html").read_text()
    assert not any("feet" in w for w in res.summary["warnings"])  # once, as the reason


@pytest.mark.slow
def test_design_in_metres_labelled_feet_is_an_error_naming_the_factor(sample_survey_dir, tmp_path):
    # metres written as feet: read as feet the design shrinks to x 0.3..3.3 m and misses the survey altogether
    p = _relabelled_design(tmp_path / "m.xml", 1.0, linear_unit="foot")
    r = runner.invoke(
        app, ["report", str(sample_survey_dir), "--design", str(p), "-o", str(tmp_path / "rep")]
    )
    assert r.exit_code == 1 and "Traceback" not in r.output
    msg = " ".join(r.output.split())
    assert "cannot be compared with the survey as read" in msg
    assert "the design looks like metres labelled as feet (or the survey is in feet): scaled by 3.2808" in msg
    assert not (tmp_path / "rep").exists()


@pytest.mark.slow
def test_right_design_raises_no_unit_warning_and_counts_the_whole_design(tiny_report):
    s = tiny_report.summary
    assert s["checks"]["unit_mismatch"] is None
    a = s["areas"]
    design = load_design(SAMPLE / "design" / "design.xml")
    # one denominator: the whole design, its part off the survey grid (x < 3.5, y beyond +-6.5) included
    assert a["design_area_m2"] == pytest.approx(design.area_2d_m2)
    assert a["design_area_off_grid_m2"] == pytest.approx(design.area_2d_m2 - a["design_area_on_grid_m2"])
    assert a["design_area_off_grid_m2"] > 50
    shares = ("within", "above", "below", "uncertain", "uncovered")
    assert sum(a[f"percent_{k}"] for k in shares) == pytest.approx(100.0)
    assert sum(a[f"{k}_area_m2"] for k in shares) == pytest.approx(a["design_area_m2"])
    assert a["percent_covered"] == pytest.approx(100 * a["covered_area_m2"] / a["design_area_m2"])
    # the coverage is said once, as the verdict's reason, with the same denominator as the tiles
    cov = [r for r in s["verdict_reasons"] if "surveyed" in r]
    assert len(cov) == 1 and f"only {a['percent_covered']:.1f} % of the design was surveyed" in cov[0]
    assert "outside the survey grid" in cov[0]
    assert not any("surveyed" in w or "survey grid" in w for w in s["warnings"])
    assert s["verdict"] == "inconclusive"
    page = (Path(s["report_dir"]) / "report.html").read_text()
    assert (
        f"{a['percent_uncovered']:.1f} %" in page
        and "of the design" in page
        and "% of the surveyed area" not in page
    )


def test_one_word_per_idea_in_the_page_and_the_docs(tmp_path):
    from inspect_cli.report.html import TEMPLATE

    docs = (Path(__file__).resolve().parents[1] / "docs" / "report.md").read_text()
    for text in (TEMPLATE, docs):
        low = text.lower()
        assert "over-cut" not in low and "overcut" not in low and "remaining cut" not in low
        assert "% of the surveyed area" not in low and "design on the survey grid" not in low
    assert "cut remaining" in TEMPLATE and "over-dug" in TEMPLATE and "not surveyed" in TEMPLATE


@pytest.mark.slow
def test_verdict_on_the_terminal_and_fail_on(sample_survey_dir, tiny_report, tmp_path):
    from inspect_cli.report import verdict_lines

    lines = verdict_lines(tiny_report)
    assert lines[0] == "verdict: INCONCLUSIVE"
    assert lines[1].startswith("  - only ") and "of the design was surveyed" in lines[1]
    text = "\n".join(lines)
    assert "cut remaining" in text and "over-dug" in text and "not surveyed" in text and "report.html" in text
    assert verdict_lines(tiny_report.summary) == lines  # the summary.json content works as well
    args = ["report", str(sample_survey_dir), "--design", str(SAMPLE / "design" / "design.xml")]
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "a")])
    assert (
        r.exit_code == 0
        and "verdict: INCONCLUSIVE" in r.stderr
        and lines[1].strip() in " ".join(r.stderr.split())
    )
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "b"), "--fail-on", "fail"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "c"), "--fail-on", "inconclusive", "--json"])
    assert r.exit_code == 3 and json.loads(r.stdout)["verdict"] == "inconclusive"
    assert (tmp_path / "c" / "report.html").is_file()  # the report is written whatever the exit code
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "d"), "--fail-on", "maybe"])
    assert r.exit_code == 1 and "--fail-on maybe" in r.output and not (tmp_path / "d").exists()
    # -q: only errors; the exit code still follows the verdict
    r = runner.invoke(app, ["-q", *args, "-o", str(tmp_path / "e"), "--fail-on", "inconclusive"])
    assert r.exit_code == 3 and r.stderr == ""


def test_fail_on_fail_exits_3_on_a_failed_job(tmp_path):
    write_dem(tmp_path / "dem.tif", dem_with(lambda x, y: np.full_like(x, 0.06), sigma=0.002))
    args = [
        "report",
        str(tmp_path / "dem.tif"),
        "--design",
        f"plane:0,0,-1,0,{GRADE * 100}",
        "--fail-on",
        "fail",
    ]
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "rep")])
    assert r.exit_code == 3 and "verdict: FAIL" in r.stderr
    assert "100.0 % of the design is out of tolerance" in r.stderr


@pytest.mark.slow
def test_cli_tolerance_units(sample_survey_dir, tmp_path):
    args = ["report", str(sample_survey_dir), "--design", str(SAMPLE / "design" / "design.xml")]
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "rep"), "--tolerance", "3"])
    assert r.exit_code == 1 and "Traceback" not in r.output and not (tmp_path / "rep").exists()
    assert "--tolerance 3: 3 m is not a plausible cut tolerance; did you mean 3cm?" in " ".join(
        r.output.split()
    )
    r = runner.invoke(app, ["-q", *args, "-o", str(tmp_path / "rep"), "--tolerance", "30mm", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert s["parameters"]["tolerance_m"] == [pytest.approx(-0.03), pytest.approx(0.03)]


@pytest.mark.slow
def test_report_names_the_survey_inputs_when_survey_json_records_them(
    sample_survey_dir, tiny_report, tmp_path
):
    # the survey records its inputs (survey.json ``inputs``), and the page names them
    page = (Path(tiny_report.summary["report_dir"]) / "report.html").read_text()
    assert tiny_report.summary["survey"]["rig"]["sha256"] in page
    survey = tmp_path / "survey"
    shutil.copytree(sample_survey_dir, survey)
    rec = json.loads((survey / "survey.json").read_text())
    # a survey.json without them (an older survey): the page says "not recorded"
    old = {k: v for k, v in rec.items() if k != "inputs"}
    (survey / "survey.json").write_text(json.dumps(old))
    res = run(survey, SAMPLE / "design" / "design.xml", tmp_path / "rep0")
    assert res.summary["survey"]["rig"] is None
    assert (tmp_path / "rep0" / "report.html").read_text().count("not recorded") >= 4
    rec["inputs"] = {
        "rig": {"path": "/site/truth/rig.yaml", "sha256": "ab" * 32},
        "prior": {"path": "/site/prior.tif", "sha256": "cd" * 32},
        "site": "Quarry 7, bench 3",
        "surveyed_at": "2026-05-04T07:12:00Z",
    }
    (survey / "survey.json").write_text(json.dumps(rec))
    res = run(survey, SAMPLE / "design" / "design.xml", tmp_path / "rep")
    sv = res.summary["survey"]
    assert sv["site"] == "Quarry 7, bench 3" and sv["surveyed_at"] == "2026-05-04T07:12:00Z"
    assert sv["rig"] == {"path": "/site/truth/rig.yaml", "sha256": "ab" * 32}
    page = (tmp_path / "rep" / "report.html").read_text()
    for text in (
        "Quarry 7, bench 3",
        "2026-05-04T07:12:00Z",
        "/site/truth/rig.yaml",
        "ab" * 32,
        "/site/prior.tif",
        "cd" * 32,
    ):
        assert text in page, text
    assert "Inspection report - Quarry 7, bench 3" in page


def test_maps_show_the_whole_design_north_arrow_and_scale(tmp_path):
    from inspect_cli.report import figures

    design = load_design(tin_file(tmp_path / "d.xml"))  # x -1..9, y -4..4: beyond the 8 m x 6 m grid
    dv, _ = deviation(dem_with(lambda x, y: np.zeros_like(x), sigma=0.002), design=design)
    frame = figures.map_frame(dv, design, None)
    v = frame.view_m
    assert v[0] <= -1 and v[1] >= 9 and v[2] <= -4 and v[3] >= 4
    # the outline is the rectangle's perimeter: 2 * (10 + 8) m
    seg = frame.outline
    assert np.hypot(*(seg[:, 1] - seg[:, 0]).T).sum() == pytest.approx(36.0)
    # the footprint off the grid: the design's 80 m2 less the 48 m2 on the grid
    e = frame.footprint_extent_m
    cell = (e[1] - e[0]) / frame.footprint.shape[1]
    assert np.isfinite(frame.footprint).sum() * cell**2 == pytest.approx(32.0, rel=0.02)
    assert frame.label == "vehicle frame (x forward, y left)" and not frame.north_up
    assert figures.map_frame(dv, design, "EPSG:25832").north_up
    assert [figures._nice(x) for x in (2.5, 0.7, 13.0)] == [2, 0.5, 10]


def _state_plane_case(path: Path, k: float, crs: str) -> tuple[Path, Path, Path]:
    """One survey, design and checkpoints at California zone 5 in the unit of ``k`` metres (1 or US feet).

    The same ground in EPSG:26945 (metres) and EPSG:2229 (US survey feet, the same projection): only the
    unit differs, so the report's figures must agree to rounding."""
    X0, Y0 = 1_950_000.0, 600_000.0
    g = Grid(X0, Y0, 0.05, 160, 120)
    xc, yc = g.centers()
    # a 5 cm high cut remaining 1.5 m across around (X0 + 3, Y0 + 2), over a 10 % design slope
    bump = 0.05 * (np.hypot(xc - X0 - 3.0, yc - Y0 - 2.0) < 0.75)
    z = 0.1 * (xc - X0) + 30.0 + bump
    dem = Dem(Grid(X0 / k, Y0 / k, 0.05 / k, 160, 120), {"elevation": z / k, "sigma": np.full(g.shape, 0.002 / k),
              "count": np.ones(g.shape)}, crs=crs)  # fmt: skip
    write_dem(path / "dem.tif", dem)
    dg = Grid(X0 - 2.0, Y0 - 2.0, 2.0, 7, 6)
    dx, dy = dg.centers()
    pts, faces = grid_mesh(dg, 0.1 * (dx - X0) + 30.0)
    unit = "meter" if k == 1.0 else "USSurveyFoot"
    write_landxml(path / "design.xml", {"cut": (pts / k, faces)}, linear_unit=unit, crs=crs)
    cp = np.array([[X0 + 1.0, Y0 + 1.0], [X0 + 3.0, Y0 + 2.0], [X0 + 6.0, Y0 + 4.0]])
    cz = 0.1 * (cp[:, 0] - X0) + 30.0 + np.array([0.01, 0.05, -0.01])
    with open(path / "cp.csv", "w") as f:
        f.write(
            "name,x,y,z\n"
            + "".join(
                f"p{i},{x / k:.4f},{y / k:.4f},{zz / k:.5f}\n"
                for i, (x, y), zz in zip(range(3), cp, cz, strict=True)
            )
        )
    return path / "dem.tif", path / "design.xml", path / "cp.csv"


def test_a_dem_in_us_feet_is_reported_in_metres_with_positions_in_feet(tmp_path):
    ft = 1200.0 / 3937.0  # metres per US survey foot
    (tmp_path / "m").mkdir()
    (tmp_path / "ft").mkdir()
    dm, des_m, cp_m = _state_plane_case(tmp_path / "m", 1.0, "EPSG:26945")
    df, des_f, cp_f = _state_plane_case(tmp_path / "ft", ft, "EPSG:2229")
    cfg = ReportConfig(tolerance_m=(-0.03, 0.03))
    rm = run(dm, des_m, tmp_path / "rep-m", cfg, checkpoints=cp_m)
    rf = run(df, des_f, tmp_path / "rep-ft", cfg, checkpoints=cp_f)
    sm, sf = rm.summary, rf.summary
    assert sm["verdict"] == sf["verdict"]
    # Deviations, areas and volumes in metres whatever the CRS's unit. The files carry the same ground up to
    # their precision: LandXML vertices at 1e-4 ft (+-1.5e-5 m), float32 heights (~2e-6 m at 100 ft), so
    # deviations agree to 5e-5 m, volumes to that over the 48 m2 grid, the design's area (12 m x 10 m) to
    # 1e-5 of itself; no cell lies near a class boundary.
    tol = {"statistics": 5e-5, "areas": 1e-6, "volumes": 5e-5 * 48}
    for block in ("statistics", "areas", "volumes"):
        for key, v in sm[block].items():
            if isinstance(v, float):
                assert sf[block][key] == pytest.approx(v, rel=1e-5, abs=tol[block]), (block, key)
    assert sm["statistics"]["max_m"] == pytest.approx(0.05, abs=1e-6)
    # the hotspot: found in both, its area in m2 and its position in each CRS's own unit
    hm, hf = sm["hotspots"]["list"], sf["hotspots"]["list"]
    assert len(hm) == len(hf) == 1
    assert hf[0]["area_m2"] == pytest.approx(hm[0]["area_m2"], rel=1e-6)
    assert hf[0]["centroid_x_m"] * ft == pytest.approx(hm[0]["centroid_x_m"], abs=1e-3)
    assert hf[0]["centroid_y_m"] * ft == pytest.approx(hm[0]["centroid_y_m"], abs=1e-3)
    assert hm[0]["centroid_x_m"] == pytest.approx(1_950_003.0, abs=0.05)
    # checkpoints read in feet: residuals in metres, positions back in feet
    cm_, cf = sm["checkpoints"], sf["checkpoints"]
    assert cf["rmse_m"] == pytest.approx(cm_["rmse_m"], abs=5e-5)
    assert cf["residuals"][1]["x_m"] * ft == pytest.approx(cm_["residuals"][1]["x_m"], abs=1e-3)
    # deviation.tif lies on the as-built's own grid, in feet, with deviations in metres
    dev_f, dem_f = read_dem(tmp_path / "rep-ft" / "deviation.tif"), read_dem(df)
    assert dev_f.grid == dem_f.grid and dev_f.crs == "EPSG:2229"
    np.testing.assert_allclose(
        read_dem(tmp_path / "rep-m" / "deviation.tif").bands["deviation"],
        dev_f.bands["deviation"],
        atol=5e-5,
        equal_nan=True,
    )
    assert any("US survey foot" in w and "reported in metres" in w for w in sf["warnings"])
    assert "ftUS" in (tmp_path / "rep-ft" / "report.html").read_text()


def test_checkpoints_that_are_control_points_by_place_or_by_name(tmp_path):
    """report.checks.control_reuse: a checkpoint is a control point when within 1 cm of one, or when both files
    name their points alike; rows without names (numbered 1..N by the readers) are matched by place only."""
    from inspect_cli.report.checks import control_reuse

    pts = [{"name": str(i + 1), "x": 10.0 * i, "y": 0.0} for i in range(3)]
    (tmp_path / "survey.json").write_text(json.dumps({"control": {"points": pts}}))
    dem = tmp_path / "dem.tif"
    far = np.array([5.0, 15.0]), np.array([3.0, 3.0])
    assert control_reuse(dem, ["1", "2"], *far)[0] == []  # unnamed both sides, 10 m away: independent
    hit, _ = control_reuse(dem, ["1", "2"], np.array([10.004, 5.0]), np.array([0.0, 3.0]))
    assert hit == ["1 (control point 2)"]  # the one within 1 cm
    named = [{**p, "name": f"CP{i + 1:02d}"} for i, p in enumerate(pts)]
    (tmp_path / "survey.json").write_text(json.dumps({"control": {"points": named}}))
    assert control_reuse(dem, ["CP03", "K1"], *far)[0] == ["CP03 (control point CP03)"]
