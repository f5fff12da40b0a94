"""Control points (issue 19): reading the CSV, the placement correction fitted to them, outliers and bad input.

Synthetic DEMs at SWEREF 99 TM-sized coordinates: the true terrain, moved by a known small rigid motion
(the placement error), is the survey's DEM; control points are the true terrain plus 1 cm noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from inspect_cli.control import ControlConfig, fit_control, surface_gradient
from inspect_cli.errors import ControlPointError
from inspect_cli.geometry import make_T
from inspect_cli.io.control_points import ControlPoints, read_control
from inspect_cli.io.dem import Dem, Grid
from inspect_cli.site_frame import resample_dem

E0, N0 = 674_000.0, 6_580_000.0
SIGMA_M = 0.01


def terrain(X, Y, bumpy=True):
    """A 25 deg slope down towards +x with, when ``bumpy``, a mound and a trough (relief that fixes a shift)."""
    x, y = X - E0, Y - N0
    z = 30.0 - np.tan(np.radians(25)) * x
    if bumpy:
        z = (
            z
            + 0.6 * np.exp(-((x - 2) ** 2 + (y - 1.5) ** 2) / 1.0)
            - 0.5 * np.exp(-((x - 4) ** 2 + (y + 2) ** 2) / 1.5)
        )
    return z


def dems(motion: np.ndarray, bumpy=True) -> tuple[Dem, Dem]:
    """The true DEM and the survey's one: the truth moved by ``motion`` (4x4), both on one 5 cm grid."""
    g = Grid.covering(E0, E0 + 6, N0 - 4, N0 + 4, 0.05)
    X, Y = g.centers()
    true = Dem(g, {"elevation": terrain(X, Y, bumpy).astype(np.float32)}, "EPSG:3006")
    # float32 elevations at 30 m are 2 um steps: well below the 1 cm of the points.
    surveyed = resample_dem(true, motion, g, "EPSG:3006")
    return true, surveyed


def motion(t_m=(0, 0, 0), omega_deg=(0, 0, 0), about=(E0 + 3, N0, 0)) -> np.ndarray:
    R = Rotation.from_rotvec(np.radians(omega_deg)).as_matrix()
    c = np.array(about, float)
    c[2] = terrain(np.array([c[0]]), np.array([c[1]]))[0]
    return make_T(R, c + np.asarray(t_m, float) - R @ c)


def points(n: int, seed: int = 0, bumpy=True, xy=None) -> ControlPoints:
    rng = np.random.default_rng(seed)
    if xy is None:
        xy = np.c_[E0 + rng.uniform(0.3, 5.7, n), N0 + rng.uniform(-3.7, 3.7, n)]
    z = terrain(xy[:, 0], xy[:, 1], bumpy) + rng.normal(0, SIGMA_M, len(xy))
    names = tuple(f"CP{i + 1}" for i in range(len(xy)))
    return ControlPoints(None, np.c_[xy, z], names, np.full(len(xy), SIGMA_M), "")


def corrected(dem: Dem, fit) -> Dem:
    return resample_dem(dem, fit.T_correction, dem.grid, dem.crs)


def test_fit_recovers_an_offset_and_a_tilt():
    # Placement error: 4 cm down, 0.15 deg and -0.1 deg of tilt (GNSS-class errors).
    true, dem = dems(motion((0, 0, -0.04), (0.15, -0.1, 0)))
    pts = points(20)
    fit = fit_control(dem, pts)
    assert fit.applied and set(fit.fitted) >= {"t_z", "omega_x", "omega_y"}
    assert fit.status == ("used",) * 20
    err = corrected(dem, fit).elevation - true.elevation
    inner = np.isfinite(err)
    # The corrected DEM is as good as 20 points of 1 cm determine it: the fit's own 1-sigma of the
    # correction is about 1 cm / sqrt(20) = 0.22 cm at the centre and grows towards the edges.
    assert fit.correction_sigma["rms"] < 0.006
    assert np.sqrt(np.mean(err[inner] ** 2)) < 3 * fit.correction_sigma["rms"]
    before = dem.elevation - true.elevation
    assert np.sqrt(np.nanmean(before**2)) > 0.03  # the error put in is 10 times what is left
    # The points' residuals: before about the 4 cm offset, after about their 1 cm noise.
    assert fit.rms_before > 0.03 and fit.rms_predicted < 1.5 * SIGMA_M


def test_planar_slope_holds_the_horizontal_shift_and_the_turn():
    # On a plane a shift along the slope is a vertical offset and a turn is a cross-slope tilt: the
    # fit holds them and still takes out the elevation error they make.
    true, dem = dems(motion((0.03, 0.02, 0.01), (0, 0, 0.3)), bumpy=False)
    fit = fit_control(dem, points(20, bumpy=False))
    assert fit.fitted == ("t_z", "omega_x", "omega_y")
    assert fit.held == ("t_x", "t_y", "omega_z")
    err = corrected(dem, fit).elevation - true.elevation
    assert np.sqrt(np.nanmean(err**2)) < 3 * fit.correction_sigma["rms"]
    assert np.sqrt(np.nanmean((dem.elevation - true.elevation) ** 2)) > 0.02


def test_relief_determines_a_horizontal_shift():
    # With 20 points a mound and a trough of half a metre determine a shift to better than 2 cm.
    true, dem = dems(motion((0.05, -0.04, 0.0)))
    rng = np.random.default_rng(3)
    # Points on the relief (where the gradient differs from the plane's), and a few around it.
    xy = np.r_[
        np.c_[E0 + 2 + rng.normal(0, 0.6, 12), N0 + 1.5 + rng.normal(0, 0.6, 12)],
        np.c_[E0 + 4 + rng.normal(0, 0.7, 12), N0 - 2 + rng.normal(0, 0.7, 12)],
        np.c_[E0 + rng.uniform(0.5, 5.5, 6), N0 + rng.uniform(-3.5, 3.5, 6)],
    ]
    # (The default bound, 5 mm, is set for real surveys' shape errors; this DEM has none.)
    fit = fit_control(dem, points(0, xy=xy), ControlConfig(max_horizontal_sigma_m=0.02))
    assert {"t_x", "t_y"} <= set(fit.fitted)
    sd = np.sqrt(np.diag(fit.cov))
    # The correction undoes the motion: t = -(0.05, -0.04) within 4 of its own sigmas.
    for i, want in ((3, -0.05), (4, 0.04)):
        assert abs(fit.x[i] - want) < 4 * sd[i] + 0.003, (i, fit.x[i], sd[i])


def test_a_point_20_cm_off_is_flagged_not_fitted():
    true, dem = dems(motion((0, 0, -0.03), (0.1, 0, 0)))
    # Twenty random points, and five spread as a surveyor would set them (four corners and the centre:
    # five random ones can leave the bad point with such leverage that another looks worse).
    five = np.c_[E0 + np.array([0.8, 5.2, 0.8, 3.0, 5.2]), N0 + np.array([-3.2, -3.2, 3.2, 0.2, 3.2])]
    for n, xy in ((20, None), (5, five)):
        pts = points(n, seed=5, xy=xy)
        xyz = pts.xyz.copy()
        xyz[2, 2] += 0.20
        bad = ControlPoints(None, xyz, pts.names, pts.sigma_m, "")
        fit = fit_control(dem, bad)
        assert fit.outliers == ("CP3",), n
        assert fit.status[2] == "outlier" and fit.applied
        if n == 20:
            # The others carry the fit: the correction is found as without the outlier.
            ref = fit_control(
                dem,
                ControlPoints(None, np.delete(xyz, 2, 0), pts.names[:2] + pts.names[3:], pts.sigma_m[1:], ""),
            )
            np.testing.assert_allclose(fit.x, ref.x, atol=1e-9)
        else:
            # Four left of a set that had an outlier: one would check the tilts, so the offset alone is fitted,
            # to the points' noise over 2 and the 0.1 deg tilt's share at them (at most 0.1 deg x 3.2 m).
            assert fit.fitted == ("t_z",)
            assert abs(fit.x[0] - 0.03) < 3 * SIGMA_M / 2 + 0.0056
        s = fit.summary()
        assert s["outliers"] == ["CP3"] and s["points"][2]["loo_cm"] > 15


def test_four_points_with_one_off_cannot_name_it():
    _, dem = dems(motion((0, 0, -0.03)))
    four = np.c_[E0 + np.array([0.8, 5.2, 0.8, 5.2]), N0 + np.array([-3.2, -3.2, 3.2, 3.2])]
    pts = points(4, seed=1, xy=four)
    xyz = pts.xyz.copy()
    xyz[0, 2] += 0.2
    with pytest.raises(ControlPointError, match="cannot be told which"):
        fit_control(dem, ControlPoints(None, xyz, pts.names, pts.sigma_m, ""))


def test_bad_geometry_and_area():
    _, dem = dems(motion((0, 0, -0.03)))
    # Collinear points on the slope: the tilt about their line is free.
    line = np.c_[E0 + np.linspace(0.5, 5.5, 6), np.full(6, N0 + 0.3)]
    with pytest.raises(ControlPointError, match="along a line"):
        fit_control(dem, points(0, xy=line))
    # Nearly collinear (2 cm across 5 m): determined on paper, not over the DEM.
    near = line + np.c_[np.zeros(6), [0, 0.02, -0.02, 0.01, 0, 0.02]]
    with pytest.raises(ControlPointError, match="along a line.*cm on the DEM"):
        fit_control(dem, points(0, xy=near))
    # Off the area: named; with three left, the fit goes on without them.
    xy = np.r_[
        np.c_[E0 + np.array([1, 5, 3, 2.5]), N0 + np.array([-3, -2, 3, 0.5])],
        [[E0 + 50, N0], [E0 - 3, N0 + 1]],
    ]
    fit = fit_control(dem, points(0, xy=xy))
    assert fit.off_area == ("CP5", "CP6") and fit.status[:4] == ("used",) * 4
    with pytest.raises(ControlPointError, match=r"2 of 4 points lie on the surveyed area.*CP3, CP4"):
        fit_control(dem, points(0, xy=xy[[0, 1, 4, 5]]))
    assert "swapped" not in str(
        pytest.raises(ControlPointError, fit_control, dem, points(0, xy=xy[[0, 1, 4, 5]])).value
    )
    # A file whose x is the northing: every point is off, and the message says what would put them on.
    with pytest.raises(
        ControlPointError, match=r"0 of 4 points.*With x and y swapped 4 of 4 would lie on it"
    ):
        fit_control(dem, points(0, xy=xy[:4, ::-1]))


def test_no_gain_keeps_the_placement():
    # An exact placement: the points only add their noise, so the correction is not applied.
    true, dem = dems(np.eye(4))
    fit = fit_control(dem, points(6, seed=2), ControlConfig())
    assert not fit.applied and "within the points' noise" in fit.reason
    assert np.allclose(fit.T_correction, np.eye(4)) and fit.summary()["applied"] is False


def test_read_control(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("name,x,y,z,sigma\nA,1,2,3,0.02\nB,2,3,4,\nC,3,1,2,0.01\n")
    c = read_control(p)
    assert c.names == ("A", "B", "C") and np.allclose(c.sigma_m, [0.02, 0.01, 0.01]) and len(c.sha256) == 64
    for text, msg in (
        ("x,y\n1,2\n", "no column for z"),
        ("x,y,z\n1,2,nan\n2,3,4\n5,6,7\n", "empty, NaN"),
        ("x,y,z\n1,2,a\n2,3,4\n5,6,7\n", "must be numeric"),
        ("name,x,y,z\nA,1,2,3\nA,2,3,4\nB,5,6,7\n", "duplicate name.*A"),
        ("x,y,z\n1,2,3\n2,3,4\n", "2 point.*at least 3"),
        ("x,y,z,sigma\n1,2,3,0\n2,3,4,0.01\n5,6,7,0.01\n", "sigma must be a positive"),
    ):
        p.write_text(text)
        with pytest.raises(ControlPointError, match=msg):
            read_control(p)
    with pytest.raises(ControlPointError, match="file not found"):
        read_control(tmp_path / "none.csv")


def test_four_points_whose_tilts_would_not_help_still_take_out_a_clear_offset(caplog):
    # Three points close together and one far: the tilts' leave-one-out predictions fail (the cluster
    # cannot predict the far point's tilt and back), so the full fit is not applied; the 3 cm common
    # offset still stands out of 1 cm points, and the offset alone is applied instead of nothing.
    true, dem = dems(motion((0, 0, -0.03), (0, 0, 0)))
    four = np.c_[E0 + np.array([0.8, 1.1, 5.2, 3.0]), N0 + np.array([-3.2, -2.9, -3.2, 3.2])]
    fit = fit_control(dem, points(0, seed=1, xy=four))
    assert fit.applied and fit.fitted == ("t_z",) and "the vertical offset alone is applied" in caplog.text
    assert abs(fit.x[0] - 0.03) < 3 * SIGMA_M / 2  # four points of 1 cm
    err = corrected(dem, fit).elevation - true.elevation
    assert np.sqrt(np.nanmean(err**2)) < 0.5 * np.sqrt(np.nanmean((dem.elevation - true.elevation) ** 2))


def test_three_points_fit_the_vertical_offset_alone_and_say_why(caplog):
    # Three points for offset and two tilts would fit exactly, with nothing to check the tilts: the
    # points' own 1 cm noise would tilt the DEM. The offset alone keeps two points to spare.
    true, dem = dems(motion((0, 0, -0.05), (0.1, 0.1, 0)))
    three = np.c_[E0 + np.array([0.8, 5.2, 3.0]), N0 + np.array([-3.2, -3.2, 3.2])]
    fit = fit_control(dem, points(0, xy=three))
    assert fit.applied and fit.fitted == ("t_z",)
    assert "no point would check a tilt" in caplog.text
    assert np.all(np.isfinite(fit.residual_loo))
    # The 5 cm offset is taken out to the points' noise over sqrt(3) (and the 0.1 deg tilts' share at
    # the points, which the offset cannot take: at most 0.1 deg x 3.2 m = 0.56 cm); what is left on the
    # DEM is the tilts alone, at most 0.1 deg x 4.5 m across the ROI.
    assert abs(fit.x[0] - 0.05) < 3 * SIGMA_M / np.sqrt(3) + 0.0056
    err = corrected(dem, fit).elevation - true.elevation
    assert np.sqrt(np.nanmean(err**2)) < 0.5 * np.sqrt(np.nanmean((dem.elevation - true.elevation) ** 2))
    # Three points along a line fit the offset too: no tilt is fitted, so none is left undetermined.
    line = np.c_[E0 + np.array([1.0, 3.0, 5.0]), N0 + np.array([0.0, 0.05, 0.0])]
    fit = fit_control(dem, points(0, xy=line))
    assert fit.fitted == ("t_z",) and abs(fit.x[0] - 0.05) < 3 * SIGMA_M / np.sqrt(3) + 0.0056


def test_points_weighed_against_the_placement_beat_keeping_it_and_the_significance_gate():
    # Placements wrong by 1 cm (1-sigma) vertically and as stated (1 cm common, 1 mm varying), five 1 cm
    # points each: the gate without
    # a prior keeps the placement whenever the offset hides in the points' noise, while the points weighed
    # against the stated 1 cm take out ~5/6 of it every time. Expected mean squares over the DEM (cm^2):
    # kept 1.0; gated between 0.2 and 1.0; weighed ~0.2 (the offset's 1/(5 + 1)) plus the tilts' noise.
    rng = np.random.default_rng(7)
    ms = {"kept": [], "gated": [], "weighed": []}
    five = np.c_[E0 + np.array([0.8, 0.8, 5.2, 5.2, 3.0]), N0 + np.array([-3.2, 3.2, -3.2, 3.2, 0.3])]
    for k in range(40):
        true, dem = dems(motion((0, 0, rng.normal(0, 0.01)), (0, 0, 0)))
        pts = points(0, seed=100 + k, xy=five)
        for name, fit in (
            ("gated", fit_control(dem, pts)),
            ("weighed", fit_control(dem, pts, prior_sigma=(0.01, 0.001))),
        ):
            err = corrected(dem, fit).elevation - true.elevation
            ms[name].append(np.nanmean(err**2))
        ms["kept"].append(np.nanmean((dem.elevation - true.elevation) ** 2))
    m = {k: 1e4 * float(np.mean(v)) for k, v in ms.items()}
    print({k: round(v, 3) for k, v in m.items()})
    # 40 draws of a chi-square(1): the kept mean is within +-45 % of 1 cm^2 at 2 sigma.
    assert 0.55 < m["kept"] < 1.45
    assert m["weighed"] < 0.5 * m["kept"] and m["weighed"] < m["gated"]


def test_a_placement_known_better_than_the_points_is_hardly_moved():
    # Stated at 1 mm, the placement is right; five 1 cm points would move it by their own noise
    # (1 cm / sqrt(5) = 4.5 mm) without the prior; with it the offset keeps ~1/21 of that.
    true, dem = dems(motion((0, 0, 0), (0, 0, 0)))
    five = np.c_[E0 + np.array([0.8, 0.8, 5.2, 5.2, 3.0]), N0 + np.array([-3.2, 3.2, -3.2, 3.2, 0.3])]
    fit = fit_control(dem, points(0, seed=3, xy=five), prior_sigma=(0.001, 0.001))
    assert fit.applied and fit.prior["gain"]["t_z"] < 0.1
    err = corrected(dem, fit).elevation - true.elevation
    assert np.sqrt(np.nanmean(err**2)) < 0.002


def test_the_stated_sigma_after_control_is_the_fit_s():
    from inspect_cli.survey.control_points import after_control

    budget = {
        "placement_sigma_cm": 2.9,
        "placement_budget": {"total_cm": 2.9, "links": [], "placement_applicable": True},
    }
    true, dem = dems(motion((0, 0, -0.03), (0, 0, 0)))
    fit = fit_control(dem, points(8, seed=5), prior_sigma=(0.029, 0.005))
    block = fit.summary()
    out = after_control(budget, block)
    assert out["placement_sigma_cm"] == pytest.approx(block["correction_sigma_cm"]["rms"], abs=1e-4)
    # Eight 1 cm points on a 6 x 8 m DEM: the offset to ~0.35 cm, the tilts' share adds a little.
    assert 0.2 < out["placement_sigma_cm"] < 1.0
    assert out["placement_budget"]["control"]["total_cm_before_control"] == 2.9
    assert after_control(budget, {**block, "applied": False}) is budget
    # The report's line beside the verdict says which sigma it is.
    from inspect_cli.report.checks import placement_note

    note = placement_note(out)
    assert note == (
        f"placement sigma {out['placement_sigma_cm']:.2f} cm (corrected to 8 control points; the chain alone: 2.90 cm)"
    )


def test_points_that_contradict_the_stated_sigma_decide_alone():
    # A placement 10 cm low stated at 3 mm (too good), twenty 1 cm points: weighed, the points would
    # move it by 6 cm only and then state 3 mm; the statement is dropped and the points correct it.
    true, dem = dems(motion((0, 0, -0.10), (0, 0, 0)))
    fit = fit_control(dem, points(20, seed=4), prior_sigma=(0.003, 0.003))
    assert fit.prior["conflict"] and fit.prior["conflict"]["chi2"] > fit.prior["conflict"]["bound"]
    assert fit.applied and fit.prior["gain"] == {}
    assert abs(fit.x[0] - 0.10) < 3 * SIGMA_M / np.sqrt(20)
    # A tilt the placement assumed level (0.5 deg; its budget states 1.5 cm common, 0.45 cm varying):
    # the same, the tilts from the points.
    true, dem = dems(motion((0, 0, 0), (0.5, 0, 0)))
    fit = fit_control(dem, points(20, seed=4), prior_sigma=(0.015, 0.0045))
    assert fit.prior["conflict"] and fit.applied
    err = corrected(dem, fit).elevation - true.elevation
    assert np.sqrt(np.nanmean(err**2)) < 0.5 * np.sqrt(np.nanmean((dem.elevation - true.elevation) ** 2))


def test_sample_at_points_bridges_a_hole_on_a_plane_and_nowhere_else():
    """A 5 cm DEM has empty cells inside the surveyed area: a point there takes the plane through the cells
    about it, but not past the DEM's edge, across a wide hole or beside a step."""
    g = Grid.covering(0.0, 3.0, 0.0, 2.0, 0.05)
    X, Y = g.centers()
    plane = 30.0 - 0.47 * X + 0.21 * Y  # tilted both ways: a sign slip of x or y shows
    rng = np.random.default_rng(4)
    # 15 points at least 30 cm (6 cells) apart: their holes do not meet.
    lattice = np.stack(np.meshgrid(np.arange(0.5, 2.6, 0.5), np.arange(0.5, 1.6, 0.5)), -1).reshape(-1, 2)
    xy = lattice + rng.uniform(-0.1, 0.1, lattice.shape)
    row, col, _ = g.index(xy[:, 0], xy[:, 1])
    for size in (1, 3):  # a single empty cell, a 3 x 3 one: bridged, to float64 round-off
        z = plane.copy()
        h = size // 2
        for r, c in zip(row, col, strict=True):  # one hole per point: a handful of points
            z[r - h : r + h + 1, c - h : c + h + 1] = np.nan
        at = g.sample_at_points(z, xy[:, 0], xy[:, 1], np.full_like(z, 0.002), breakline=0.005)
        want = 30.0 - 0.47 * xy[:, 0] + 0.21 * xy[:, 1]
        assert at.bridged.all()
        np.testing.assert_allclose(at.value, want, atol=1e-9)
        np.testing.assert_allclose(at.gradient, np.tile([-0.47, 0.21], (len(xy), 1)), atol=1e-9)
        np.testing.assert_allclose(at.sigma, 0.002, atol=1e-9)  # on a plane the RMS adds nothing
        # The box gradient beside and in the holes is the plane's too (a box mean's differences were not).
        grad = surface_gradient(Dem(g, {"elevation": z}), 0.25)
        np.testing.assert_allclose(grad[row, col], np.tile([-0.47, 0.21], (len(xy), 1)), atol=1e-9)
    one = xy[:1]
    r0, c0 = row[0], col[0]

    def at(z):
        return g.sample_at_points(z, one[:, 0], one[:, 1], breakline=0.005).value[0]

    # A round hole of 3.5 cells' radius: no cell within 3 of the point's; those beyond (3, 2 cells off:
    # 3.6) do not count, though they lie on every side.
    z = plane.copy()
    R, C = np.mgrid[0 : g.ny, 0 : g.nx]
    z[np.hypot(R - r0, C - c0) <= 3.5] = np.nan
    assert np.isnan(at(z))
    # An outer corner of the data (a quadrant about the point empty): not extrapolated.
    z = plane.copy()
    z[: r0 + 1, : c0 + 1] = np.nan  # rows up to the point's (larger y) and columns up to it (smaller x)
    assert np.isnan(at(z))
    # A 30 cm step through the hole: its cells lie on no plane, the point is off the area.
    z = np.where(X > xy[0, 0] + 0.04, plane - 0.3, plane)
    z[r0 - 1 : r0 + 2, c0 - 1 : c0 + 2] = np.nan
    assert np.isnan(at(z))
    assert np.isfinite(g.sample_at_points(z, one[:, 0], one[:, 1]).value[0])  # no breakline: bridged


def test_a_control_point_in_a_hole_of_the_dem_is_fitted():
    """The first control point of a standard uneven-slope survey fell in one empty cell and was left out."""
    _, dem = dems(motion((0, 0, -0.03)))
    g = dem.grid
    z = dem.elevation.astype(np.float64).copy()
    xy = np.c_[E0 + np.array([1.0, 5.0, 3.0, 2.5, 4.2]), N0 + np.array([-3.0, -2.0, 3.0, 0.5, 1.1])]
    row, col, _ = g.index(xy[:, 0], xy[:, 1])
    z[row[0] - 1 : row[0] + 2, col[0] - 1 : col[0] + 2] = np.nan
    z[row[1], col[1]] = np.nan
    holed = Dem(g, {"elevation": z.astype(np.float32)}, dem.crs)
    assert np.isnan(g.sample(z, xy[:2, 0], xy[:2, 1])).all()  # bilinear alone would leave them out
    fit = fit_control(holed, points(0, xy=xy))
    assert fit.off_area == () and fit.status == ("used",) * 5
    # The 3 cm drop comes back within 4 of the fit's own sigma (5 points of 1 cm).
    assert fit.applied and abs(fit.x[0] - 0.03) < 4 * np.sqrt(fit.cov[0, 0])


def test_points_a_datum_or_a_unit_away_are_refused_not_fitted():
    """A rover in ellipsoidal heights (tens of metres off) or in feet would move the survey by that, silently."""
    _, dem = dems(motion((0, 0, -0.03)))
    pts = points(8)
    up = ControlPoints(None, pts.xyz + [0, 0, 32.4], pts.names, pts.sigma_m, "")
    with pytest.raises(ControlPointError, match=r"32\.\d\d m above the survey.*vertical datum mismatch"):
        fit_control(dem, up)
    feet = ControlPoints(None, pts.xyz * [1, 1, 1 / 0.3048], pts.names, pts.sigma_m, "")
    with pytest.raises(ControlPointError, match=r"3\.28\d times the survey's: feet against metres"):
        fit_control(dem, feet)
    # However loosely the placement is stated (1.5 m, no RTK), a geoid's separation is not fitted.
    with pytest.raises(ControlPointError, match="vertical datum mismatch"):
        fit_control(dem, up, prior_sigma=(1.5, 0.01))
    # A placement known to be that far off: the gate raised, the offset fitted.
    assert fit_control(dem, up, ControlConfig(datum_gate_m=50.0)).applied
    # A placement stated loosely (20 cm common) lets a 1 m correction through; 40 cm always passes.
    _, far = dems(motion((0, 0, -1.0)))
    fit = fit_control(far, points(8), prior_sigma=(0.2, 0.01))
    assert fit.applied and abs(fit.x[0] - 1.0) < 4 * np.sqrt(fit.cov[0, 0])
    _, near = dems(motion((0, 0, -0.4)))
    assert fit_control(near, points(8)).applied
    # Heights near 0 (a vehicle frame's ground): an offset is not read as feet against metres.
    low = Dem(dem.grid, {"elevation": (dem.elevation - 30.0).astype(np.float32)}, dem.crs)
    off = ControlPoints(None, pts.xyz + [0, 0, 0.6 - 30.0], pts.names, pts.sigma_m, "")
    with pytest.raises(ControlPointError, match="vertical datum mismatch") as e:
        fit_control(low, off)
    assert "feet" not in str(e.value)
