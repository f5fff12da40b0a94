"""``inspect merge``: station surveys co-registered on their overlaps and fused, against synthetic truth.

Three (or more) station DEMs in EPSG:3006 near E 674,000 N 6,580,000 cut from one analytic terrain (a
22 deg slope with bumps, or flat ground), each a window overlapping its neighbour by 25 %, each seen with
a known rigid error and 3 mm of independent cell noise. The truth of the merge is the correction that
undoes each station's error; the overlaps see only differences between stations (the common motion is
the prior's), so the relative corrections are the sharp test and the absolute ones are checked within
their reported sigma.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from inspect_cli.errors import InputDataError, ParameterError
from inspect_cli.io.dem import Dem, Grid, read_dem, write_dem
from inspect_cli.merge import MergeConfig, run
from inspect_cli.merge import correction as merge_correction
from inspect_cli.merge.correction import apply

CRS = "EPSG:3006"
E0, N0, H0 = 674_000.0, 6_580_000.0, 100.0
CELL_M = 0.05
NOISE_M = 0.003
"""Independent noise of every cell, and the cells' stated sigma."""
SLOPE_DEG = 22.0
WINDOW_M = (8.0, 6.0)
STEP_M = 6.0
"""Stations stand every 6 m along the cut: each 8 m window overlaps its neighbour by 2 m (25 %)."""
PRIOR = {"horizontal_m": 0.02, "vertical_m": 0.03, "heading_deg": 0.1}
TRUE_CORRECTIONS = np.array(
    [  # dx, dy, dz (m), dyaw (deg, counter-clockwise): the correction that undoes each station's error
        [0.012, -0.018, 0.021, 0.10],
        [-0.025, 0.010, -0.015, -0.10],
        [0.020, 0.025, 0.010, 0.08],
        [-0.010, -0.022, 0.028, -0.06],
        [0.015, 0.012, -0.020, 0.10],
        [-0.018, 0.020, 0.012, -0.09],
        [0.024, -0.011, -0.026, 0.05],
        [-0.013, -0.016, 0.017, -0.10],
    ]
)


def _bumps(n_stations: int) -> np.ndarray:
    """(k, 4) bump centres (relative to E0, N0), heights and widths, m: a few on every station's ground."""
    rng = np.random.default_rng(7)
    k = 8 * n_stations + 3
    length = STEP_M * (n_stations - 1) + WINDOW_M[0]
    return np.column_stack(
        [
            rng.uniform(0, length, k),
            rng.uniform(0, WINDOW_M[1], k),
            rng.choice([-1, 1], k) * rng.uniform(0.12, 0.3, k),
            rng.uniform(0.5, 1.0, k),
        ]
    )


def terrain(x: np.ndarray, y: np.ndarray, bumps: np.ndarray | None) -> np.ndarray:
    """The true surface: flat at H0 (``bumps`` None) or a 22 deg slope rising northwards with bumps."""
    if bumps is None:
        return np.full(np.broadcast(x, y).shape, H0)
    dx, dy = np.asarray(x) - E0, np.asarray(y) - N0
    z = H0 + math.tan(math.radians(SLOPE_DEG)) * dy
    for bx, by, a, w in bumps:
        z = z + a * np.exp(-((dx - bx) ** 2 + (dy - by) ** 2) / (2 * w * w))
    return z


def theta_of(row: np.ndarray) -> np.ndarray:
    """A TRUE_CORRECTIONS row in the library's units (site metres, radians)."""
    return np.array([row[0], row[1], row[2], math.radians(row[3])])


def centre_of(k: int) -> np.ndarray:
    """Station k's origin: 3 m downhill of the middle of its window, as an excavator stands before its ROI."""
    return np.array([E0 + STEP_M * k + WINDOW_M[0] / 2, N0 - 3.0])


def observed_surface(q_xy: np.ndarray, theta: np.ndarray, centre: np.ndarray, bumps) -> np.ndarray:
    """What a station with error C^-1 surveys at ``q_xy`` (N, 2): the terrain at C(q), lowered by dz."""
    p = apply(theta, centre, np.column_stack([q_xy, np.zeros(len(q_xy))]))
    return terrain(p[:, 0], p[:, 1], bumps) - theta[2]


def make_station(
    folder: Path,
    k: int,
    bumps,
    rng: np.random.Generator,
    placement: bool = True,
    crs: str | None = CRS,
    x_offset_m: float = 0.0,
    cloud_points: int = 400,
    cloud_crs: bool = True,
    correction: np.ndarray | None = None,
    window_m: tuple[float, float] = WINDOW_M,
) -> Path:
    """Write station k's survey folder (dem.tif, cloud.las, survey.json) and return it.

    ``correction`` (dx, dy, dz m, dyaw deg) replaces station k's row of TRUE_CORRECTIONS.
    """
    import laspy
    import pyproj

    theta = theta_of(TRUE_CORRECTIONS[k] if correction is None else np.asarray(correction, float))
    centre = centre_of(k) + [x_offset_m, 0.0]
    x0 = E0 + STEP_M * k + x_offset_m
    grid = Grid(x0, N0, CELL_M, round(window_m[0] / CELL_M), round(window_m[1] / CELL_M))
    X, Y = grid.centers()
    q = np.column_stack([X.ravel(), Y.ravel()])
    z = observed_surface(q, theta, centre, bumps).reshape(grid.shape) + rng.normal(0, NOISE_M, grid.shape)
    bands = {
        "elevation": z,
        "sigma": np.full(grid.shape, NOISE_M),
        "count": rng.integers(1, 6, grid.shape).astype(float),
    }
    folder.mkdir(parents=True, exist_ok=True)
    write_dem(folder / "dem.tif", Dem(grid, bands, crs))
    u = np.column_stack(
        [rng.uniform(x0, x0 + window_m[0], cloud_points), rng.uniform(N0, N0 + window_m[1], cloud_points)]
    )
    pz = observed_surface(u, theta, centre, bumps) + rng.normal(0, NOISE_M, cloud_points)
    hdr = laspy.LasHeader(point_format=6, version="1.4")
    hdr.scales = np.full(3, 0.001)
    hdr.offsets = np.floor([u[:, 0].min(), u[:, 1].min(), pz.min()])
    if crs is not None and cloud_crs:
        hdr.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = u[:, 0], u[:, 1], pz
    las.intensity = np.full(cloud_points, 100 + k, np.uint16)
    las.write(str(folder / "cloud.las"))
    summary: dict = {"method": "multi-view", "crs": crs, "points": cloud_points}
    if placement:
        summary["placement"] = {
            "source": "gnss",
            "azimuth_deg": 0.0,
            "origin": [float(centre[0]), float(centre[1]), H0],
            "tilt_deg": 0.0,
            "level_assumed": True,
            "sigma": dict(PRIOR),
            "fixes_used": 40,
            "fixes_dropped": {},
            "residual_rms": {},
        }
    (folder / "survey.json").write_text(json.dumps(summary, indent=2))
    return folder


def make_stations(root: Path, n: int, flat: bool = False, seed: int = 0, **kw) -> list[Path]:
    """``n`` station folders ``root/s1..`` along the cut; keyword arguments go to every ``make_station``."""
    rng = np.random.default_rng(seed)
    bumps = None if flat else _bumps(n)
    return [make_station(root / f"s{k + 1}", k, bumps, rng, **kw) for k in range(n)]


def true_report(n: int) -> np.ndarray:
    """TRUE_CORRECTIONS of n stations in merge.json's units: m and the heading's change of grid azimuth."""
    t = TRUE_CORRECTIONS[:n].copy()
    t[:, 3] = -t[:, 3]
    return t


def relative(values: np.ndarray, cov: np.ndarray, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Station i's parameters minus station j's and their sigma, from the joint covariance."""
    a, b = slice(4 * i, 4 * i + 4), slice(4 * j, 4 * j + 4)
    var = np.diag(cov)[a] + np.diag(cov)[b] - 2 * np.diag(cov[a, b])
    return values[i] - values[j], np.sqrt(var)


@pytest.fixture(scope="module")
def slope(tmp_path_factory):
    root = tmp_path_factory.mktemp("slope")
    dirs = make_stations(root, 3)
    return dirs, run(dirs, root / "out")


@pytest.fixture(scope="module")
def flat(tmp_path_factory):
    root = tmp_path_factory.mktemp("flat")
    dirs = make_stations(root, 3, flat=True)
    return dirs, run(dirs, root / "out")


# ------------------------------------------------------------------------------------------------
# The geometry the least squares rests on


def test_correction_round_trip_and_heading_convention():
    rng = np.random.default_rng(1)
    theta = np.array([0.03, -0.02, 0.01, math.radians(0.3)])
    c = np.array([E0, N0])
    p = np.column_stack([E0 + rng.uniform(-9, 9, 50), N0 + rng.uniform(-9, 9, 50), rng.uniform(90, 110, 50)])
    q = apply(theta, c, p)
    u = merge_correction.source_xy(theta, c, q[:, :2])
    assert np.allclose(u, p[:, :2], atol=1e-9)
    assert np.allclose(q[:, 2] - p[:, 2], 0.01)
    # A counter-clockwise turn takes a point due north of the centre westwards: its azimuth decreases.
    north = apply(np.array([0, 0, 0, math.radians(1.0)]), c, np.array([[E0, N0 + 10, 0]]))
    assert north[0, 0] < E0
    assert merge_correction.heading_deg(math.radians(1.0)) == pytest.approx(-1.0)


def test_jacobian_matches_finite_differences():
    """dz'/dtheta of merge/surface.py against central differences of the resampled surface."""
    from inspect_cli.merge.surface import sample, station_surface

    bumps = _bumps(1)
    grid = Grid(E0, N0, CELL_M, 160, 120)
    X, Y = grid.centers()
    dem = Dem(
        grid,
        {
            "elevation": terrain(X, Y, bumps),
            "sigma": np.full(grid.shape, NOISE_M),
            "count": np.ones(grid.shape),
        },
        CRS,
    )
    centre = np.array([E0 + 4, N0 - 3])
    # A small smoothing window: the analytic surface has no noise, and the check is of the formula.
    surf = station_surface(dem, centre, 0.05)
    rng = np.random.default_rng(2)
    q = np.column_stack([E0 + rng.uniform(1, 7, 200), N0 + rng.uniform(1, 5, 200)])
    theta = np.array([0.01, -0.02, 0.005, math.radians(0.1)])
    jac = sample(surf, theta, q).jacobian
    steps = np.array([1e-2, 1e-2, 1e-3, 1e-3])  # m, m, m, rad: across a fair part of a 5 cm cell
    for k in range(4):
        d = np.zeros(4)
        d[k] = steps[k]
        num = (sample(surf, theta + d, q).z - sample(surf, theta - d, q).z) / (2 * steps[k])
        # Bilinear interpolation's slope is the cell's plane, the Jacobian's the central difference of
        # cell values: on bumps 0.5-1 m wide they differ by a few per cent of the slope.
        assert np.median(np.abs(num - jac[:, k])) <= 0.05 * np.median(np.abs(jac[:, k])), k


# ------------------------------------------------------------------------------------------------
# Co-registration against truth


def test_slope_recovers_the_corrections_within_their_sigma(slope):
    _, r = slope
    truth = true_report(3)
    err = r.corrections - truth
    assert np.all(np.abs(err) <= 3 * r.correction_sigma), (err, r.correction_sigma)
    # The overlaps see differences between stations: those are the sharp test.
    for i in range(2):
        d_est, sd = relative(r.corrections, r.covariance, i, i + 1)
        d_true = truth[i] - truth[i + 1]
        assert np.all(np.abs(d_est - d_true) <= 3 * sd), (i, d_est - d_true, sd)
        # Hundreds of independent 3 mm cells in a 12 m2 overlap: the height step is known to better
        # than one cell's noise, the horizontal ones to better than the stated placement.
        assert sd[2] < NOISE_M
        assert np.all(sd[:2] < np.hypot(PRIOR["horizontal_m"], PRIOR["horizontal_m"]))
    # A 22 deg slope with bumps: every station's shifts are observed.
    assert r.observed[:, :3].all()


def test_slope_overlap_residuals_fall_to_the_cell_noise(slope):
    _, r = slope
    for st in r.summary["stations"]:
        before, after = st["residual_before"], st["residual_after"]
        # Each residual is the difference of two cells with 3 mm noise (bilinear sampling only averages it).
        assert after["std_cm"] < math.sqrt(2) * NOISE_M * 100
        assert abs(after["median_cm"]) < NOISE_M * 100 / 6
        assert abs(before["median_cm"]) > 1.0  # the placement errors were plain to see (cm)
        assert st["overlap_m2"] == pytest.approx(12.0 if st["id"] != 2 else 24.0, rel=0.05)
    assert not r.warnings
    m = json.loads((r.out_dir / "merge.json").read_text())
    assert [s["id"] for s in m["stations"]] == [1, 2, 3]
    assert m["coregistration"]["converged"]
    assert len(m["coregistration"]["covariance"]) == 12


def test_slope_fused_dem_sigma_and_bands(slope):
    """Shared cells fuse to a smaller sigma than either station alone; the bands say who and how many."""
    from inspect_cli.merge.fuse import fuse
    from inspect_cli.merge.inputs import read_stations
    from inspect_cli.merge.surface import station_surface

    dirs, r = slope
    dem = read_dem(r.out_dir / "dem.tif")
    assert dem.crs == CRS and list(dem.bands) == ["elevation", "sigma", "count", "station"]
    co = r.coregistration
    surfaces = [
        station_surface(s.dem, s.centre_xy, MergeConfig().gradient_window_m)
        for s in read_stations(dirs, MergeConfig())
    ]
    alone = [
        fuse([s], co.theta[k : k + 1], co.covariance[4 * k : 4 * k + 4, 4 * k : 4 * k + 4], dem.grid, CRS).dem
        for k, s in enumerate(surfaces)
    ]
    sig = dem.bands["sigma"]
    for i in range(2):
        a, b = alone[i].bands["sigma"], alone[i + 1].bands["sigma"]
        shared = np.isfinite(a) & np.isfinite(b)
        assert shared.sum() > 4000
        assert np.all(sig[shared] < np.minimum(a[shared], b[shared]))
        # Each station's own sigma holds its cells' 3 mm and its remaining placement sigma.
        assert np.all(a[shared] > NOISE_M)
        counts = alone[i].bands["count"][shared] + alone[i + 1].bands["count"][shared]
        assert np.array_equal(dem.bands["count"][shared], counts)
        assert set(np.unique(dem.bands["station"][shared])) <= {i + 1, i + 2}
    only1 = np.isfinite(alone[0].bands["sigma"]) & ~np.isfinite(alone[1].bands["sigma"])
    assert np.allclose(sig[only1], alone[0].bands["sigma"][only1], rtol=1e-5)
    assert np.all(dem.bands["station"][only1] == 1)
    # The merged surface is the terrain up to the common motion the prior decides (its sigma) and noise.
    X, Y = dem.grid.centers()
    have = np.isfinite(dem.elevation)
    d = dem.elevation[have] - terrain(X[have], Y[have], _bumps(3))
    assert abs(np.median(d)) < 3 * np.median(sig[have])


def test_slope_merged_cloud(slope):
    """The clouds are corrected as the DEMs are: each lies on the merged DEM within the noise."""
    import laspy

    dirs, r = slope
    las = laspy.read(str(r.out_dir / "cloud.las"))
    assert (las.header.version.major, las.header.version.minor) == (1, 4)
    assert las.header.point_format.id == 6
    assert np.allclose(las.header.scales, 0.001)
    assert las.header.parse_crs().to_epsg() == 3006
    assert r.points == len(las.points) == 1200
    ids = np.asarray(las.point_source_id)
    assert np.bincount(ids).tolist() == [0, 400, 400, 400]
    dem = read_dem(r.out_dir / "dem.tif")
    for k, d in enumerate(dirs):
        mine = ids == k + 1
        x, y, z = np.asarray(las.x)[mine], np.asarray(las.y)[mine], np.asarray(las.z)[mine]
        after = z - dem.grid.sample(dem.elevation, x, y)
        src = laspy.read(str(d / "cloud.las"))
        before = np.asarray(src.z) - dem.grid.sample(dem.elevation, np.asarray(src.x), np.asarray(src.y))
        # The point's noise, the DEM's (averaged over a cell or two) and 1 mm of LAS rounding.
        assert np.nanmedian(np.abs(after)) < 2 * NOISE_M
        assert np.nanmedian(np.abs(before)) > np.nanmedian(np.abs(after))
        assert np.all(np.asarray(las.intensity)[mine] == 100 + k)


def test_flat_ground_horizontal_shifts_unobserved_keep_their_prior(flat):
    _, r = flat
    prior = np.array(
        [PRIOR["horizontal_m"], PRIOR["horizontal_m"], PRIOR["vertical_m"], PRIOR["heading_deg"]]
    )
    for k in range(3):
        assert r.observed[k].tolist() == [False, False, True, False]
        for p in (0, 1, 3):
            # Kept at the prior: unmoved and as uncertain as stated (to the faint slopes noise draws).
            assert r.corrections[k, p] == pytest.approx(0.0, abs=1e-3 * prior[p])
            assert r.correction_sigma[k, p] == pytest.approx(prior[p], rel=1e-3)
        st = r.summary["stations"][k]
        assert st["observed"] == {"dx": False, "dy": False, "dz": True, "heading": False}
    # Height steps are still seen: relative dz within 3 sigma, and sigma below one cell's noise.
    truth = true_report(3)
    for i in range(2):
        d_est, sd = relative(r.corrections, r.covariance, i, i + 1)
        assert abs(d_est[2] - (truth[i, 2] - truth[i + 1, 2])) <= 3 * sd[2]
        assert sd[2] < NOISE_M
    dirs = r.summary["coregistration"]["unobserved_directions"]
    assert any(any(key.endswith(" dx") for key in d["components"]) for d in dirs)
    assert any(any(key.endswith(" heading") for key in d["components"]) for d in dirs)


# ------------------------------------------------------------------------------------------------
# What merge.json warns about


def test_survey_without_placement_takes_the_defaults_and_says_so(tmp_path):
    dirs = make_stations(tmp_path, 2, placement=False)
    r = run(dirs, tmp_path / "out")
    st = r.summary["stations"]
    assert all(s["placement_sigma_source"] == "MergeConfig defaults" for s in st)
    assert all(s["centre_source"] == "dem centroid" for s in st)
    cfg = MergeConfig()
    assert st[0]["placement_sigma"] == {
        "horizontal_m": cfg.default_sigma_horizontal_m,
        "vertical_m": cfg.default_sigma_vertical_m,
        "heading_deg": cfg.default_sigma_heading_deg,
    }
    assert sum("states no placement sigma" in w for w in r.warnings) == 2


def test_a_correction_beyond_three_sigma_is_a_warning(tmp_path):
    rng = np.random.default_rng(3)
    bumps = _bumps(3)
    big = [0.01, 0.0, 0.25, 0.0]  # 25 cm of height: 8 times the stated 3 cm
    dirs = [
        make_station(tmp_path / f"s{k + 1}", k, bumps, rng, correction=big if k == 1 else None)
        for k in range(3)
    ]
    r = run(dirs, tmp_path / "out")
    # The overlaps see station 2 25 cm off its neighbours; the prior splits the common part.
    (w,) = [w for w in r.warnings if "correction dz" in w]
    assert "station 2" in w and "stated placement sigma" in w


def test_stations_that_do_not_overlap_merge_unchecked(tmp_path):
    rng = np.random.default_rng(4)
    bumps = _bumps(2)
    dirs = [
        make_station(tmp_path / "s1", 0, bumps, rng),
        make_station(tmp_path / "s2", 1, bumps, rng, x_offset_m=40),
    ]
    r = run(dirs, tmp_path / "out")
    assert any("do not overlap at all: nothing was checked" in w for w in r.warnings)
    assert np.all(r.corrections == 0)
    prior = [PRIOR["horizontal_m"], PRIOR["horizontal_m"], PRIOR["vertical_m"], PRIOR["heading_deg"]]
    assert np.allclose(r.correction_sigma, prior)
    assert not r.observed.any()
    assert r.summary["overlaps"] == [] and r.summary["shared_cells"] == 0
    assert all(not s["checked"] for s in r.summary["stations"])
    assert (tmp_path / "out" / "dem.tif").is_file() and (tmp_path / "out" / "cloud.las").is_file()


def test_an_overlap_too_small_to_check_a_station_is_a_warning(tmp_path):
    rng = np.random.default_rng(5)
    bumps = _bumps(3)
    # Station 3 moved 1.9 m further along: it overlaps station 2 on a 0.1 m x 6 m strip.
    dirs = [
        make_station(tmp_path / f"s{k + 1}", k, bumps, rng, x_offset_m=1.9 if k == 2 else 0.0)
        for k in range(3)
    ]
    r = run(dirs, tmp_path / "out")
    (w,) = [w for w in r.warnings if "too small to check" in w]
    assert "station 3" in w and "min_overlap_m2" in w
    o = [o for o in r.summary["overlaps"] if o["stations"] == [2, 3]][0]
    assert not o["used"] and o["area_m2"] < MergeConfig().min_overlap_m2
    assert r.summary["stations"][2]["checked"] is False
    assert np.all(r.corrections[2] == 0)


# ------------------------------------------------------------------------------------------------
# Bad input: one clear message each, nothing written


def _nothing_written(out: Path) -> None:
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_stations_in_different_crss_are_refused(tmp_path):
    rng = np.random.default_rng(6)
    bumps = _bumps(2)
    dirs = [
        make_station(tmp_path / "s1", 0, bumps, rng),
        make_station(tmp_path / "s2", 1, bumps, rng, crs="EPSG:3021"),
    ]
    with pytest.raises(InputDataError, match="EPSG:3021.*EPSG:3006.*one site CRS") as e:
        run(dirs, tmp_path / "out")
    assert str(tmp_path / "s2" / "dem.tif") in str(e.value)
    _nothing_written(tmp_path / "out")


def test_a_dem_in_the_vehicle_frame_is_refused_naming_it(tmp_path):
    rng = np.random.default_rng(7)
    dirs = [
        make_station(tmp_path / "s1", 0, None, rng),
        make_station(tmp_path / "s2", 1, None, rng, crs=None),
    ]
    with pytest.raises(InputDataError, match="carries no CRS: it is in the vehicle frame") as e:
        run(dirs, tmp_path / "out")
    assert str(tmp_path / "s2" / "dem.tif") in str(e.value)
    _nothing_written(tmp_path / "out")


def test_a_cloud_in_the_vehicle_frame_is_refused_naming_it(tmp_path):
    rng = np.random.default_rng(8)
    dirs = [make_station(tmp_path / "s1", 0, None, rng, cloud_crs=False)]
    with pytest.raises(InputDataError, match="cloud.las carries no CRS"):
        run(dirs, tmp_path / "out")
    _nothing_written(tmp_path / "out")


def test_an_unreadable_cloud_is_refused_naming_it(tmp_path):
    rng = np.random.default_rng(12)
    d = make_station(tmp_path / "s1", 0, None, rng)
    (d / "cloud.las").write_text("not a LAS file")
    with pytest.raises(InputDataError, match="cloud.las: not a readable LAS file"):
        run([d], tmp_path / "out")
    _nothing_written(tmp_path / "out")


def test_survey_json_disagreeing_with_its_dem_is_refused(tmp_path):
    rng = np.random.default_rng(9)
    (d,) = [make_station(tmp_path / "s1", 0, None, rng)]
    s = json.loads((d / "survey.json").read_text())
    s["crs"] = "EPSG:32633"
    (d / "survey.json").write_text(json.dumps(s))
    with pytest.raises(
        InputDataError, match="survey.json gives crs EPSG:32633 but .*dem.tif carries EPSG:3006"
    ):
        run([d], tmp_path / "out")


@pytest.mark.parametrize("what", ["missing", "file", "empty", "no-dem"])
def test_a_folder_that_is_not_a_survey_is_refused(tmp_path, what):
    rng = np.random.default_rng(10)
    good = make_station(tmp_path / "s1", 0, None, rng)
    bad = tmp_path / "bad"
    if what == "file":
        bad.write_text("x")
    elif what == "empty":
        bad.mkdir()
    elif what == "no-dem":
        make_station(bad, 1, None, rng)
        (bad / "dem.tif").unlink()
    with pytest.raises(InputDataError, match="not a survey folder") as e:
        run([good, bad], tmp_path / "out")
    assert str(bad) in str(e.value)
    if what == "no-dem":
        assert "no dem.tif" in str(e.value)
    _nothing_written(tmp_path / "out")


def test_a_folder_given_twice_and_an_existing_output(tmp_path):
    rng = np.random.default_rng(11)
    d = make_station(tmp_path / "s1", 0, None, rng)
    with pytest.raises(InputDataError, match="given twice"):
        run([d, tmp_path / "." / "s1"], tmp_path / "out")
    (tmp_path / "out").mkdir()
    with pytest.raises(ParameterError, match="output folder exists") as e:
        run([d], tmp_path / "out")
    assert e.value.parameter == "force"
    r = run([d], tmp_path / "out", force=True)
    assert (r.out_dir / "merge.json").is_file()
    assert any("only station: nothing was checked" in w for w in r.warnings)


def test_config_is_checked():
    with pytest.raises(ParameterError, match="iterations"):
        MergeConfig(iterations=0)
    with pytest.raises(ParameterError, match="cell_m"):
        MergeConfig(cell_m=-1.0)


# ------------------------------------------------------------------------------------------------
# The command


def test_cli_merge(tmp_path):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    runner = CliRunner()
    h = runner.invoke(app, ["merge", "--help"])
    assert h.exit_code == 0 and "--out" in h.output and "--force" in h.output
    dirs = make_stations(tmp_path, 2)
    out = tmp_path / "out"
    ok = runner.invoke(app, ["merge", *map(str, dirs), "-o", str(out), "--json"])
    assert ok.exit_code == 0, ok.output
    d = json.loads(ok.stdout.strip().splitlines()[-1])
    assert [s["name"] for s in d["stations"]] == ["station 1", "station 2"]
    assert d["points"] == 800 and d["crs"] == CRS
    again = runner.invoke(app, ["merge", *map(str, dirs), "-o", str(out)])
    assert again.exit_code == 1 and "pass --force to replace it" in again.output
    bad = runner.invoke(app, ["merge", str(dirs[0]), str(tmp_path / "nowhere"), "-o", str(tmp_path / "o2")])
    assert bad.exit_code == 1
    assert "not a survey folder" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "o2").exists()
