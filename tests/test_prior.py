"""LiDAR elevation prior (inspect_cli/prior/): the filter against surfaces whose answer is known.

Synthetic inputs: a plane or paraboloid seen with Gaussian noise, plus dust above it and points on
the excavator's body. Tolerances come from the noise put in: each cell's posterior sigma is the
sigma/sqrt(n)-like figure of equation (2)'s information sum, so its error must stay within a few of
those sigmas, and the errors divided by their sigmas must have a spread near 1.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from inspect_cli.cli.prior import parse_roi
from inspect_cli.errors import InputDataError, ParameterError, SchemaError
from inspect_cli.io.dem import Grid, read_dem
from inspect_cli.io.pcd import write_pcd
from inspect_cli.io.tables import SCAN_COLUMNS, write_table
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings, link_poses
from inspect_cli.prior import ElevationMap, PriorConfig, body_mask, despike, fill_gaps, fuse, run
from inspect_cli.rig import save_rig
from inspect_cli.simulate.rigs import nominal_rig

SIGMA_M = 0.03


def plane(x, y):
    return 0.08 * x - 0.05 * y + 0.2


def paraboloid(x, y):
    return 0.02 * (x - 6.0) ** 2 + 0.03 * y**2 - 0.1


def _points(rng, n, surface, box=(2.0, 10.0, -4.0, 4.0), sigma=SIGMA_M):
    x = rng.uniform(box[0], box[1], n)
    y = rng.uniform(box[2], box[3], n)
    return np.c_[x, y, surface(x, y) + rng.normal(0, sigma, n)]


def _cell_truth(emap: ElevationMap, surface):
    X, Y = emap.grid.centers()
    return surface(X, Y)


@pytest.mark.parametrize("surface", [plane, paraboloid])
@pytest.mark.parametrize("C", [0.0, 1000.0])
def test_fuse_recovers_surface_within_posterior_sigma(surface, C):
    rng = np.random.default_rng(1)
    grid = Grid.covering(0.0, 12.0, -6.0, 6.0, 0.2)
    p = _points(rng, 200_000, surface)
    t = np.sort(rng.uniform(0, 2.0, len(p)))
    emap, stats = fuse(p, SIGMA_M**2, t, grid, PriorConfig(cell_size_m=0.2, gate=5.0, C_per_m2=C))
    obs = emap.observed
    assert stats.windows == 10
    err = emap.mean_m[obs] - _cell_truth(emap, surface)[obs]
    sig = np.sqrt(emap.var_m2[obs])
    z = err / sig
    # A cell holds ~50 points, so its sigma is about SIGMA/sqrt(50) ~ 4 mm, more with eq. (2)'s factor.
    assert np.median(sig) < (1.2 if C == 0 else 2.5) * SIGMA_M / math.sqrt(50)
    assert np.abs(z).max() < 5.0
    if C == 0:
        # Without the distance term the noise here is exactly the model's: the variance is calibrated.
        assert 0.9 < z.std() < 1.1
    else:
        # Eq. (2) down-weights off-centre points as if the slope could bias them; on a surface this
        # smooth they are as good as central ones, so the variance is conservative, never optimistic.
        assert 0.4 < z.std() < 1.0
    assert stats.points_used + stats.rejected["gate"] == len(p)
    assert stats.rejected["gate"] < 1e-3 * len(p)  # at 5 sigma, noise alone is almost never gated


def test_never_observed_cells_are_nan_and_infinite_variance():
    rng = np.random.default_rng(2)
    grid = Grid.covering(-5.0, 15.0, -10.0, 10.0, 0.25)
    p = _points(rng, 50_000, plane, box=(2.0, 6.0, -2.0, 2.0))
    emap, stats = fuse(p, SIGMA_M**2, 0.0, grid, PriorConfig(cell_size_m=0.25))
    X, Y = grid.centers()
    far = (X < 1.5) | (X > 6.5) | (np.abs(Y) > 2.5)
    assert np.isinf(emap.var_m2[far]).all()
    assert np.isnan(emap.elevation()[far]).all() and np.isnan(emap.sigma()[far]).all()
    dem = emap.to_dem()
    assert set(dem.bands) == {"elevation", "sigma", "count", "filled"}
    assert np.isnan(dem.bands["elevation"][far]).all() and (dem.bands["count"][far] == 0).all()
    assert stats.rejected["roi"] == 0


def test_gate_rejects_dust_and_keeps_the_ground():
    rng = np.random.default_rng(3)
    grid = Grid.covering(0.0, 12.0, -6.0, 6.0, 0.2)
    cfg = PriorConfig(cell_size_m=0.2)
    ground = _points(rng, 150_000, plane)
    t_ground = rng.uniform(0, 3.0, len(ground))
    # Dust and falling soil: returns 0.3 to 2 m above the ground, 2% of the points, at any time
    # (some in the very first window, where only the window's own mean can gate them).
    dust = _points(rng, 3_000, plane, sigma=0.0)
    dust[:, 2] += rng.uniform(0.3, 2.0, len(dust))
    t_dust = rng.uniform(0, 3.0, len(dust))
    p = np.r_[ground, dust]
    t = np.r_[t_ground, t_dust]
    emap, stats = fuse(p, SIGMA_M**2, t, grid, cfg)
    obs = emap.observed
    err = emap.mean_m[obs] - _cell_truth(emap, plane)[obs]
    assert np.abs(err).max() < 6 * np.sqrt(emap.var_m2[obs]).max()
    assert np.abs(err).max() < 0.03  # one accepted 0.3 m dust point in a 40-point cell would show as 7 mm+
    assert stats.rejected["gate"] >= 0.97 * len(dust)
    assert stats.rejected["gate"] < len(dust) + 0.01 * len(ground)


def test_cell_locked_on_dust_reopens_when_ground_is_seen():
    grid = Grid(0.0, 0.0, 0.5, 2, 2)
    cfg = PriorConfig(cell_size_m=0.5)
    rng = np.random.default_rng(4)
    dust = np.array([[0.25, 0.75, 1.5]])  # alone in its window: nothing to gate it against
    ground = np.c_[rng.uniform(0.1, 0.4, 400), rng.uniform(0.6, 0.9, 400), rng.normal(0, SIGMA_M, 400)]
    p = np.r_[dust, ground]
    t = np.r_[0.0, np.linspace(0.2, 4.0, 400)]
    emap, stats = fuse(p, SIGMA_M**2, t, grid, cfg)
    assert abs(emap.mean_m[0, 0]) < 0.02
    assert stats.rejected["gate"] < 40  # reopened within a few windows


def test_process_model_drift_and_bucket_reset():
    grid = Grid(0.0, 0.0, 0.5, 4, 1)
    cfg = PriorConfig(cell_size_m=0.5, Q_w_m2_per_s=1e-4, Q_u_m2=0.04**2, window_s=0.5)
    rng = np.random.default_rng(5)
    xs = rng.uniform(0.0, 2.0, 2000)
    p0 = np.c_[xs, rng.uniform(0, 0.5, 2000), np.full(2000, 1.0)]
    m1, _ = fuse(p0, SIGMA_M**2, 0.0, grid, cfg)
    P1 = m1.var_m2.copy()
    # Ten seconds later one point lands in cell 3 only; the bucket swept cell 1 at z = 0.7 (below 1.0)
    # and cell 2 at z = 1.2 (above the ground: no reset).
    tip = np.array([[0.75, 0.25, 0.7], [1.25, 0.25, 1.2]])
    m2, st = fuse(
        np.array([[1.75, 0.25, 1.0]]), SIGMA_M**2, 10.0, m1, cfg, tip_m=tip, tip_t_s=np.array([9.9, 9.9])
    )
    assert st.cells_reset == 1
    assert m2.mean_m[0, 1] == pytest.approx(0.7) and m2.var_m2[0, 1] == pytest.approx(cfg.Q_u_m2)
    assert m2.count[0, 1] == 0
    dt = 10.5 - m1.t_s  # windows of 0.5 s: the map's clock runs to the end of the last window
    assert m2.var_m2[0, 0] == pytest.approx(P1[0, 0] + cfg.Q_w_m2_per_s * dt, rel=1e-6)
    assert m2.mean_m[0, 2] == pytest.approx(1.0)
    assert m2.var_m2[0, 3] < P1[0, 3] + cfg.Q_w_m2_per_s * dt  # the new point's information came in
    assert m1.mean_m[0, 1] == pytest.approx(1.0)  # fuse is pure: the first map is untouched


def test_fill_is_linear_inside_the_hull_and_flagged():
    g = Grid(0.0, 0.0, 0.1, 80, 60)
    X, Y = g.centers()
    z = 0.3 * X - 0.2 * Y + 1.0
    rng = np.random.default_rng(6)
    obs = ((rng.random(g.shape) < 0.3) | ((X - 4) ** 2 + (Y - 3) ** 2 > 4)) & (X > 0.5)
    m = ElevationMap.empty(g)
    m.mean_m[obs] = z[obs]
    m.var_m2[obs] = 1e-4
    f = fill_gaps(m, PriorConfig())
    assert f.filled.sum() == (~obs & (X > 0.45)).sum()  # every hole inside the hull, nothing outside
    assert np.abs(f.mean_m[f.filled] - z[f.filled]).max() < 1e-9
    assert (f.var_m2[f.filled] > 1e-4).all()
    assert np.isinf(f.var_m2[X < 0.45]).all()
    assert not f.observed[f.filled].any()
    assert fill_gaps(m, PriorConfig(fill="none")) is m


def test_config_and_roi_validation():
    with pytest.raises(ParameterError, match=r"PriorConfig\.cell_size_m: 0\.0 is out of range") as err:
        fuse(np.zeros((1, 3)), 1e-3, 0.0, Grid(0, 0, 1, 1, 1), PriorConfig(cell_size_m=0.0))
    assert err.value.parameter == "cell_size_m"
    with pytest.raises(ParameterError, match="--roi"):
        parse_roi("1,0,0,1")
    with pytest.raises(ParameterError, match=r"PriorConfig\.fill") as err:
        PriorConfig(fill="poisson").validate()
    assert err.value.parameter == "fill"
    with pytest.raises(ParameterError, match="too many") as err:
        PriorConfig(cell_size_m=0.001).validate()
    assert err.value.parameter == "roi"
    assert parse_roi("0,10,-5,5") == (0.0, 10.0, -5.0, 5.0) and parse_roi(None) is None


def test_heap_tuning_never_raises_off_glibc(monkeypatch):
    import ctypes
    import os
    import sys

    from inspect_cli.prior.heap import keep_heap

    def fresh():
        keep_heap.cache_clear()
        return keep_heap()

    monkeypatch.setenv("INSPECT_NO_MALLOPT", "1")
    assert fresh() is False
    monkeypatch.delenv("INSPECT_NO_MALLOPT")
    monkeypatch.setattr(sys, "platform", "darwin")
    assert fresh() is False
    monkeypatch.setattr(sys, "platform", "linux")

    def no_confstr(name):
        raise ValueError(f"unrecognized configuration name {name!r}")  # as on musl

    for confstr in (no_confstr, lambda name: None, lambda name: "musl 1.2"):
        monkeypatch.setattr(os, "confstr", confstr)
        assert fresh() is False
    monkeypatch.setattr(os, "confstr", lambda name: "glibc 2.36")

    def no_libc(*args, **kwargs):
        raise OSError("libc not found")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    assert fresh() is False
    # Whatever happened above, fusion still works (the guard only decides about a speed hint).
    emap, stats = fuse(np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 1.0]]), 1e-4, 0.0, Grid(0, 0, 1, 1, 1))
    assert stats.points_used == 2 and emap.mean_m[0, 0] == pytest.approx(1.0)
    keep_heap.cache_clear()  # later fusions in this process ask glibc again, with the real platform


# --------------------------------------------------------------------------------------------
# A synthetic site: rays of both LiDARs cast analytically onto a plane, body points in the boxes.


def _rays(beams: int, azimuths: int) -> np.ndarray:
    el = np.radians(np.linspace(-22.5, 22.5, beams))
    az = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


def make_plane_site(
    root: Path,
    *,
    scans: int = 6,
    beams: int = 16,
    azimuths: int = 512,
    rate_hz: float = 2.0,
    seed: int = 0,
    body_points: int = 300,
    nan_points: int = 20,
    range_offset_m: float = 0.02,
) -> dict:
    """A site folder whose LiDARs see the plane ``plane(x, y)``; returns what was put in."""
    rng = np.random.default_rng(seed)
    rig = nominal_rig()
    lidars = {
        n: type(lid)(**{**lid.__dict__, "range_offset_m": range_offset_m}) for n, lid in rig.lidars.items()
    }
    rig = type(rig)(**{**rig.__dict__, "lidars": lidars})
    (root / "survey" / "lidar").mkdir(parents=True)
    save_rig(rig, root / "rig.yaml")
    (root / "site.yaml").write_text(
        yaml.safe_dump(
            {
                "schema_version": 1,
                "name": "plane",
                "crs": None,
                "roi_vehicle_m": {"xmin": 2, "xmax": 12, "ymin": -6, "ymax": 6},
            }
        )
    )
    rays = _rays(beams, azimuths)
    rows = []
    n_body = 0
    for k in range(scans):
        t = k / rate_hz
        swing = -20.0 + 40.0 * k / max(1, scans - 1)
        j = joints_from_readings(rig, [swing], [20.0], [10.0], [-100.0])
        links = link_poses(rig, j)
        for sensor in ("lidar_boom", "lidar_cabin"):
            T = T_vehicle_sensor(rig, j, sensor)[0]
            d = rays @ T[:3, :3].T
            o = T[:3, 3]
            a, b = 0.08, -0.05
            denom = d[:, 2] - a * d[:, 0] - b * d[:, 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                rng_m = (plane(o[0], o[1]) - o[2]) / denom
            ok = np.isfinite(rng_m) & (rng_m > 0.5) & (rng_m < 40.0)
            r = rng_m[ok] + rng.normal(0, SIGMA_M, ok.sum()) + range_offset_m
            pts = rays[ok] * r[:, None]
            # Returns from the arm: inside the boom and stick boxes (seen by the boom LiDAR too).
            box = rig.arm.body_boxes[1 + (k % 2)]
            q = (
                np.asarray(box.center_m)
                + rng.uniform(-1, 1, (body_points, 3)) * np.asarray(box.half_extent_m) * 0.95
            )
            T_s_link = np.linalg.inv(T) @ links[box.frame][0]
            body = q @ T_s_link[:3, :3].T + T_s_link[:3, 3]
            n_body += body_points
            nan = np.full((nan_points, 3), np.nan)
            allp = np.r_[pts, body, nan]
            name = f"{sensor}_{k:04d}.pcd"
            write_pcd(
                root / "survey" / "lidar" / name,
                {
                    "x": allp[:, 0],
                    "y": allp[:, 1],
                    "z": allp[:, 2],
                    "intensity": np.ones(len(allp)),
                    "ring": np.zeros(len(allp)),
                },
            )
            rows.append([len(rows), t, sensor, name, swing, 20.0, 10.0, -100.0])
    write_table(root / "survey" / "lidar" / "scans.csv", SCAN_COLUMNS, rows)
    return {"rig": rig, "body": n_body, "nan": nan_points * len(rows), "rows": rows}


@pytest.fixture
def plane_site(tmp_path):
    info = make_plane_site(tmp_path / "site")
    return tmp_path / "site", info


def _in_any_box(p_sensor, T_link_sensor, rig, margin):
    """Reference box test, one box at a time, straight from the definition."""
    hit = np.zeros(len(p_sensor), bool)
    for b in rig.arm.body_boxes:
        T = T_link_sensor[b.frame]
        q = p_sensor @ T[:3, :3].T + T[:3, 3]
        hit |= (np.abs(q - np.asarray(b.center_m)) <= np.asarray(b.half_extent_m) + margin).all(axis=1)
    return hit


@pytest.mark.parametrize("margin", [0.0, 0.2])
@pytest.mark.parametrize("sensor", ["lidar_boom", "lidar_cabin"])
def test_body_mask_matches_boxes(margin, sensor):
    rig = nominal_rig()
    j = joints_from_readings(rig, [10.0], [20.0], [10.0], [-100.0])
    links = link_poses(rig, j)
    T_v_s = T_vehicle_sensor(rig, j, sensor)[0]
    rng = np.random.default_rng(7)
    T_link_sensor = {b.frame: np.linalg.inv(links[b.frame][0]) @ T_v_s for b in rig.arm.body_boxes}
    inside, outside, owner = [], [], []
    for ib, b in enumerate(rig.arm.body_boxes):
        c, h = np.asarray(b.center_m), np.asarray(b.half_extent_m)
        T_s_l = np.linalg.inv(T_link_sensor[b.frame])
        # Just inside the padded box, and just outside each of its six faces (1.05 h + margin along
        # the face's normal, within the face elsewhere): a box twice too big, a centre of the wrong
        # sign or a wrong pose would mask the latter or miss the former.
        q_in = c + rng.uniform(-0.99, 0.99, (100, 3)) * (h + margin)
        q_out = []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                q = c + rng.uniform(-0.95, 0.95, (50, 3)) * h
                q[:, axis] = c[axis] + sign * (1.05 * h[axis] + margin)
                q_out.append(q)
                owner.append(np.full(len(q), 6 * ib + 2 * axis + (sign > 0)))
        q_out = np.concatenate(q_out)
        inside.append(q_in @ T_s_l[:3, :3].T + T_s_l[:3, 3])
        outside.append(q_out @ T_s_l[:3, :3].T + T_s_l[:3, 3])
    p_in = np.concatenate(inside)
    assert body_mask(p_in, T_link_sensor, rig, margin).all()
    p_out, owner = np.concatenate(outside), np.concatenate(owner)
    # The boxes overlap at the joints: a point outside one box may be inside its neighbour (the
    # boom's and stick's end faces lie inside the next link's box), but each box keeps at least four
    # faces mostly clear of the others, so every box is really tested from outside.
    free = ~_in_any_box(p_out, T_link_sensor, rig, margin)
    face_free = np.bincount(owner, free, 6 * len(rig.arm.body_boxes)) / np.bincount(owner)
    assert ((face_free.reshape(-1, 6) > 0.5).sum(axis=1) >= 4).all()
    assert not body_mask(p_out[free], T_link_sensor, rig, margin).any()
    np.testing.assert_array_equal(body_mask(p_out, T_link_sensor, rig, margin), ~free)
    far = rng.uniform(-1, 1, (1000, 3)) * 30.0 + np.array([0, 0, -40.0])  # well below everything
    assert not body_mask(far, T_link_sensor, rig, margin).any()


def test_run_on_synthetic_site(plane_site):
    root, info = plane_site
    from inspect_cli.rig import load_rig

    out = root / "out" / "prior.tif"
    r = run(root, load_rig(root / "rig.yaml"), PriorConfig(body_margin_m=0.0), out)
    assert r.rejected["body"] == info["body"]  # every body point, and no ground point, is in a box
    assert r.rejected["nan"] == info["nan"]
    assert r.frame == "vehicle" and r.roi == (2.0, 12.0, -6.0, 6.0)
    dem = read_dem(out)
    assert list(dem.bands) == ["elevation", "sigma", "count", "filled"]
    npz = read_dem(out.with_suffix(".npz"))
    np.testing.assert_array_equal(np.isnan(npz.bands["elevation"]), np.isnan(dem.bands["elevation"]))
    X, Y = dem.grid.centers()
    obs = dem.bands["count"] > 0
    err = dem.bands["elevation"][obs] - plane(X, Y)[obs]
    sig = dem.bands["sigma"][obs]
    # Range noise SIGMA_M along rays; the range offset is corrected, so no bias is left.
    assert abs(np.median(err)) < 0.005
    assert np.abs(err / sig).max() < 6.0
    assert obs.sum() > 1000
    filled = dem.bands["filled"] > 0
    assert np.isfinite(dem.bands["elevation"][filled]).all() and (dem.bands["count"][filled] == 0).all()
    s = r.summary()
    for k in ("cells", "coverage", "points_used", "points_rejected", "points_per_s", "seconds"):
        assert k in s
    assert set(s["points_rejected"]) == {"body", "gate", "nan", "roi"}
    assert s["points_used"] + sum(s["points_rejected"].values()) == s["points_in"]


def test_run_without_range_offset_correction_is_biased(plane_site):
    root, info = plane_site
    rig = info["rig"]
    no_off = type(rig)(
        **{
            **rig.__dict__,
            "lidars": {n: type(v)(**{**v.__dict__, "range_offset_m": 0.0}) for n, v in rig.lidars.items()},
        }
    )
    a = run(root, rig, PriorConfig(fill="none"), None).map
    b = run(root, no_off, PriorConfig(fill="none"), None).map
    obs = a.observed & b.observed
    X, Y = a.grid.centers()
    ea = np.median(a.mean_m[obs] - plane(X, Y)[obs])
    eb = np.median(b.mean_m[obs] - plane(X, Y)[obs])
    # Left in, the 2 cm offset lengthens every ray: the ground comes out lower by the ray's vertical
    # share of it (rays here descend 10 to 40 degrees: 3 to 13 mm), while corrected it is unbiased.
    assert abs(ea) < 0.002
    assert eb < ea - 0.003


def test_run_bad_inputs(tmp_path):
    root = tmp_path / "s"
    info = make_plane_site(root, scans=2)
    rig = info["rig"]
    (root / "survey" / "lidar" / "lidar_cabin_0001.pcd").unlink()
    with pytest.raises(InputDataError, match="lidar_cabin_0001.pcd"):
        run(root, rig, PriorConfig(), tmp_path / "x.tif")
    assert not (tmp_path / "x.tif").exists()

    root2 = tmp_path / "s2"
    make_plane_site(root2, scans=2)
    with pytest.raises(InputDataError, match=r"PriorConfig\.roi"):
        run(root2, rig, PriorConfig(roi=(100.0, 110.0, 100.0, 110.0)), tmp_path / "y.tif")
    assert not (tmp_path / "y.tif").exists()

    root3 = tmp_path / "s3"
    make_plane_site(root3, scans=2)
    for f in (root3 / "survey" / "lidar").glob("*.pcd"):
        write_pcd(f, {"x": np.zeros(0), "y": np.zeros(0), "z": np.zeros(0)})
    with pytest.raises(InputDataError, match="empty"):
        run(root3, rig, PriorConfig(), None)


@pytest.mark.parametrize("sigma", [0.0, -0.01, float("inf"), float("nan")])
def test_run_rejects_a_rig_without_range_noise(tmp_path, sigma):
    root = tmp_path / "s"
    rig = make_plane_site(root, scans=2)["rig"]
    lidars = dict(rig.lidars)
    lidars["lidar_boom"] = type(lidars["lidar_boom"])(
        **{**lidars["lidar_boom"].__dict__, "range_sigma_m": sigma}
    )
    bad = type(rig)(**{**rig.__dict__, "lidars": lidars})
    out = tmp_path / "p.tif"
    # Zero noise would weigh every point infinitely: an all-NaN map, formerly written with exit 0.
    with pytest.raises(InputDataError, match=r"lidars\.lidar_boom\.range_sigma_m"):
        run(root, bad, PriorConfig(), out)
    assert not out.exists() and not out.with_suffix(".npz").exists()
    # --range-sigma overrides the rig's value, so the same rig then works.
    r = run(root, bad, PriorConfig(range_sigma_m=0.03, fill="none"), None)
    assert np.isfinite(r.map.elevation()).any()
    with pytest.raises(ParameterError, match=r"PriorConfig\.range_sigma_m"):
        run(root, bad, PriorConfig(range_sigma_m=float("inf")), None)


def test_run_never_writes_an_all_nan_map(tmp_path):
    root = tmp_path / "s"
    rig = make_plane_site(root, scans=2)["rig"]
    out = tmp_path / "p.tif"
    # Every cell holds fewer points than min_count, so the clean-up step clears the whole map.
    with pytest.raises(InputDataError, match="no finite elevation"):
        run(root, rig, PriorConfig(min_count=10**9), out)
    assert not out.exists() and not out.with_suffix(".npz").exists()


def test_run_checks_the_output_before_any_work(tmp_path):
    # The scans.csv does not even exist: the -o error must come first, not after the fusion.
    with pytest.raises(ParameterError, match="`out_path` .*must end with .tif or .npz"):
        run(tmp_path / "nothing" / "scans.csv", nominal_rig(), PriorConfig(), tmp_path / "p.png")
    (tmp_path / "d.npz").mkdir()
    with pytest.raises(ParameterError, match="is a folder"):
        run(tmp_path / "nothing" / "scans.csv", nominal_rig(), PriorConfig(), tmp_path / "d.tif")


def test_run_writes_tif_and_npz_together_or_neither(plane_site, tmp_path, monkeypatch):
    import importlib

    # The module, not the function of the same name that inspect_cli.prior exports.
    prior_mod = importlib.import_module("inspect_cli.prior.run")

    root, info = plane_site
    real = prior_mod.write_dem

    def fail_on_npz(path, dem):
        if Path(path).suffix == ".npz":
            raise OSError("disk full")
        return real(path, dem)

    monkeypatch.setattr(prior_mod, "write_dem", fail_on_npz)
    out = tmp_path / "out" / "p.tif"
    with pytest.raises(OSError, match="disk full"):
        run(root, info["rig"], PriorConfig(fill="none"), out)
    assert list(out.parent.iterdir()) == []  # no .tif without its .npz, no temporary left behind
    monkeypatch.setattr(prior_mod, "write_dem", real)
    r = run(root, info["rig"], PriorConfig(fill="none"), out)
    assert r.paths == (out, out.with_suffix(".npz"))
    assert sorted(p.name for p in out.parent.iterdir()) == ["p.npz", "p.tif"]


def test_run_warns_on_empty_scan_and_counts(tmp_path, caplog):
    root = tmp_path / "s"
    info = make_plane_site(root, scans=3)
    write_pcd(
        root / "survey" / "lidar" / "lidar_boom_0001.pcd",
        {"x": np.zeros(0), "y": np.zeros(0), "z": np.zeros(0)},
    )
    with caplog.at_level("WARNING", logger="inspect_cli"):
        r = run(root, info["rig"], PriorConfig(), None)
    assert r.scans_empty == 1
    assert any("empty" in w for w in r.warnings)
    assert any("NaN" in w for w in r.warnings)


def test_cli_prior(plane_site, tmp_path):
    import json

    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    root, info = plane_site
    runner = CliRunner()
    res = runner.invoke(app, ["prior", "--help"])
    assert res.exit_code == 0 and "--cell" in res.output
    out = tmp_path / "p.npz"
    res = runner.invoke(
        app,
        [
            "-q",
            "prior",
            str(root),
            "--rig",
            str(root / "rig.yaml"),
            "-o",
            str(out),
            "--cell",
            "0.2",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    # The default padding may also take ground right beside the cabin (its box ends 0.4 m up).
    assert s["grid"]["cell_m"] == 0.2 and s["points_rejected"]["body"] >= info["body"]
    assert s["coverage"] > 0 and s["points_per_s"] > 0
    assert out.is_file() and not out.with_suffix(".tif").exists()
    (root / "survey" / "lidar" / "lidar_boom_0002.pcd").unlink()
    res = runner.invoke(app, ["prior", str(root), "-o", str(tmp_path / "q.tif")])
    assert res.exit_code == 1
    assert "lidar_boom_0002.pcd" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["prior", str(root), "--roi", "1,2,3"])
    assert res.exit_code == 1 and "--roi" in res.output


def test_cli_prior_has_a_flag_for_every_field_the_library_names():
    """Every PriorConfig field has a flag on `inspect prior` with the config's default, and every
    ``PriorConfig.<name>`` the library's messages mention is a field (so the CLI can name its flag)."""
    import dataclasses
    import re

    import typer.main

    import inspect_cli.prior
    from inspect_cli.cli.main import app
    from inspect_cli.cli.prior import FLAG_OF_FIELD

    cmd = typer.main.get_command(app).commands["prior"]
    params = {opt: p for p in cmd.params for opt in p.opts}
    defaults = {f.name: f.default for f in dataclasses.fields(PriorConfig)}
    assert set(FLAG_OF_FIELD) == set(defaults)
    for name, flag in FLAG_OF_FIELD.items():
        assert flag in params, flag
        default = params[flag].default
        if name == "despike_m":
            default = float(default)
        elif name == "roi":
            default = None  # parsed from text: empty is the config's None
        assert default == defaults[name], flag
    named = set()
    for f in Path(inspect_cli.prior.__file__).parent.glob("*.py"):
        named |= set(re.findall(r"PriorConfig\.(\w+)", f.read_text()))
    assert named and named <= set(defaults), named - set(defaults)


def test_cli_prior_errors_and_warnings_name_flags_not_fields(plane_site, tmp_path):
    import json

    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    root, _ = plane_site
    runner = CliRunner()
    res = runner.invoke(app, ["prior", str(root), "-o", str(tmp_path / "p.png")])
    assert res.exit_code == 1 and "-o " in res.output and "must end with .tif or .npz" in res.output
    assert "out_path" not in res.output
    res = runner.invoke(app, ["prior", str(root), "-o", str(tmp_path / "p.npz"), "--cell", "0"])
    assert res.exit_code == 1 and "--cell: 0.0 is out of range" in res.output
    res = runner.invoke(app, ["prior", str(root), "-o", str(tmp_path / "p.npz"), "--cell", "0.001"])
    assert res.exit_code == 1 and "enlarge --cell or shrink --roi" in res.output
    # No scan reaches this ROI: a warning, then the error, both naming --roi.
    far = ["-o", str(tmp_path / "p.npz"), "--roi", "100,110,100,110"]
    res = runner.invoke(app, ["prior", str(root), *far])
    assert res.exit_code == 1 and "check --roi (100.0, 110.0, 100.0, 110.0)" in res.output
    assert "(see --roi)" in res.output and "PriorConfig" not in res.output and "Traceback" not in res.output
    # A ROI that holds part of the data: the warning reaches the JSON summary in flags too.
    res = runner.invoke(
        app, ["-q", "prior", str(root), "-o", str(tmp_path / "p.npz"), "--roi", "2,4,-6,-5", "--json"]
    )
    assert res.exit_code == 0, res.output
    warnings = json.loads(res.stdout)["warnings"]
    assert any("(see --roi)" in w for w in warnings) and not any("PriorConfig" in w for w in warnings)


def test_cli_prior_filter_options(plane_site, tmp_path):
    import json

    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    root, _ = plane_site
    runner = CliRunner()
    base = ["prior", str(root), "-o", str(tmp_path / "p.npz"), "--cell", "0.2", "--fill", "none"]
    res = runner.invoke(app, ["-q", *base, "--json"])
    assert res.exit_code == 0, res.output
    default = json.loads(res.stdout)
    # min_count 1 and no despike keep every fused cell; min-count 3 clears more than the default 2.
    res = runner.invoke(app, ["-q", *base, "--min-count", "1", "--despike", "none", "--json"])
    assert res.exit_code == 0, res.output
    keep = json.loads(res.stdout)
    assert keep["cleared_cells"] == 0 and keep["observed_cells"] > default["observed_cells"]
    res = runner.invoke(app, ["-q", *base, "--min-count", "3", "--json"])
    assert json.loads(res.stdout)["cleared_cells"] > default["cleared_cells"]
    # A larger minimum range drops more returns as "nan" (the synthetic LiDARs see ground from 0.5 m).
    res = runner.invoke(app, ["-q", *base, "--min-range", "3.0", "--json"])
    assert json.loads(res.stdout)["points_rejected"]["nan"] > default["points_rejected"]["nan"]
    for flag, value in (
        ("--min-count", "0"),
        ("--despike", "high"),
        ("--despike", "0"),
        ("--gate-inflate", "-1"),
        ("--fill-slope", "-0.5"),
        ("--min-range", "-1"),
    ):
        res = runner.invoke(app, [*base, flag, value])
        assert res.exit_code == 1 and flag in res.output and "Traceback" not in res.output, (flag, res.output)


# --------------------------------------------------------------------------------------------
# A tiny simulated site against its truth.


@pytest.mark.slow
def test_tiny_simulated_site_against_truth(tiny_site_no_calibration, tmp_path):
    from inspect_cli.rig import load_rig

    site = tiny_site_no_calibration
    r = run(site, load_rig(site / "truth" / "rig.yaml"), PriorConfig(), tmp_path / "prior.tif")
    truth = read_dem(site / "truth" / "asbuilt.tif")
    dem = read_dem(tmp_path / "prior.tif")
    X, Y = dem.grid.centers()
    zt = truth.grid.sample(truth.elevation, X, Y)
    obs = (dem.bands["count"] > 0) & np.isfinite(zt)
    err = dem.bands["elevation"][obs] - zt[obs]
    # 16-beam LiDARs with 3 cm range noise, 2 degree swing-encoder noise per scan, gravel up to 10 cm:
    # a cell's error is a few cm; the median stays within the range noise.
    assert obs.mean() > 0.3
    assert np.median(np.abs(err)) < 0.03
    assert np.percentile(np.abs(err), 95) < 0.15
    assert r.rejected["body"] > 0 and r.rejected["gate"] > 0  # the arm and the dust were seen and dropped
    filled = dem.bands["filled"] > 0
    assert filled.any() and np.isfinite(dem.bands["elevation"][filled]).all()


def test_run_in_site_crs(tmp_path):
    root = tmp_path / "s"
    info = make_plane_site(root, scans=2)
    meta = yaml.safe_load((root / "site.yaml").read_text())
    T = np.eye(4)
    T[:3, 3] = [350000.0, 4100000.0, 50.0]  # UTM-like offset, no rotation
    meta.update(crs="EPSG:32652", T_site_vehicle=T.tolist())
    (root / "site.yaml").write_text(yaml.safe_dump(meta))
    r = run(root, info["rig"], PriorConfig(fill="none"), tmp_path / "p.tif")
    dem = read_dem(tmp_path / "p.tif")
    assert r.frame == "site" and "32652" in dem.crs
    assert dem.grid.x0_m == pytest.approx(350002.0) and dem.grid.y0_m == pytest.approx(4099994.0)
    X, Y = dem.grid.centers()
    obs = dem.bands["count"] > 0
    err = dem.bands["elevation"][obs] - (plane(X - 350000.0, Y - 4100000.0)[obs] + 50.0)
    assert abs(np.median(err)) < 0.005


def _set_site_roi(root: Path, roi) -> None:
    meta = yaml.safe_load((root / "site.yaml").read_text())
    meta["roi_vehicle_m"] = roi
    (root / "site.yaml").write_text(yaml.safe_dump(meta))


def test_run_site_roi_as_list_or_mapping(tmp_path):
    root = tmp_path / "s"
    rig = make_plane_site(root, scans=2)["rig"]
    cfg = PriorConfig(fill="none")
    _set_site_roi(root, [3, 11, -5, 4])  # formerly ignored: the default +-15 m was used
    r = run(root, rig, cfg, None)
    assert r.roi == (3.0, 11.0, -5.0, 4.0)
    g = r.map.grid
    assert g.x0_m == pytest.approx(3.0) and g.y0_m == pytest.approx(-5.0)
    assert g.nx * g.cell_m == pytest.approx(8.0) and g.ny * g.cell_m == pytest.approx(9.0)
    _set_site_roi(root, {"xmin": 3, "xmax": 11, "ymin": -5, "ymax": 4})
    assert run(root, rig, cfg, None).roi == (3.0, 11.0, -5.0, 4.0)
    _set_site_roi(root, None)
    assert run(root, rig, cfg, None).roi == (-15.0, 15.0, -15.0, 15.0)


@pytest.mark.parametrize(
    "roi",
    [
        [3, 11, -5],
        [3, 11, -5, 4, 0],
        "3,11,-5,4",
        5.0,
        [],
        {"xmin": 3, "xmax": 11},
        {"x": [3, 11], "y": [-5, 4]},
        [3, "eleven", -5, 4],
        [3, float("inf"), -5, 4],
        [11, 3, -5, 4],
        {"xmin": 3, "xmax": 11, "ymin": 4, "ymax": -5},
    ],
)
def test_run_rejects_a_malformed_site_roi(tmp_path, roi):
    root = tmp_path / "s"
    rig = make_plane_site(root, scans=1)["rig"]
    _set_site_roi(root, roi)
    with pytest.raises(SchemaError, match="site.yaml: roi_vehicle_m"):
        run(root, rig, PriorConfig(), tmp_path / "p.tif")
    assert not (tmp_path / "p.tif").exists()


def test_run_scans_csv_with_missing_joint_value(tmp_path):
    root = tmp_path / "s"
    info = make_plane_site(root, scans=2)
    csv = root / "survey" / "lidar" / "scans.csv"
    lines = csv.read_text().splitlines()
    cells = lines[2].split(",")
    cells[4] = ""  # swing_deg of the second scan
    lines[2] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputDataError, match="swing_deg.*line 3"):
        run(root, info["rig"], PriorConfig(), None)


def test_despike_clears_spikes_and_single_point_cells_but_not_a_45_degree_slope():
    g = Grid(0.0, 0.0, 0.1, 40, 30)
    X, Y = g.centers()
    m = ElevationMap.empty(g)
    m.mean_m[:] = 1.0 * X  # 45 degrees
    m.var_m2[:] = 1e-4
    m.count[:] = 10
    m.mean_m[10, 10] += 1.0  # dust seen by several returns
    m.count[20, 20] = 1  # a cell seen by one return only
    out, n = despike(m, PriorConfig())
    assert n == 2
    assert np.isinf(out.var_m2[10, 10]) and np.isinf(out.var_m2[20, 20])
    assert np.isfinite(out.var_m2).sum() == g.nx * g.ny - 2
    m.mean_m[5, 5] -= 1.0  # a hole is not a spike: the LiDAR sees nothing below the surface
    assert despike(m, PriorConfig(min_count=1))[1] == 1


def test_despike_judges_edge_cells_on_a_wider_window_and_clears_lonely_dust():
    """Cells at the map's edge or beside a gap have few 5x5 neighbours: a 9x9 window judges them, and a
    cell with no three observed neighbours even there needs twice ``min_count`` returns to stay."""
    g = Grid(0.0, 0.0, 0.1, 40, 30)
    m = ElevationMap.empty(g)
    m.mean_m[:] = 0.5
    m.var_m2[:] = 1e-4
    m.count[:] = 10

    def unobserve(rows, cols):
        m.var_m2[rows, cols] = np.inf
        m.count[rows, cols] = 0

    # Rows 0-3 unobserved: a dust cell 6 m up on row 0 has one observed cell in its 5x5 window, but its
    # 9x9 window reaches the ground of row 4.
    unobserve(slice(0, 4), slice(None))
    m.var_m2[0, 20], m.count[0, 20], m.mean_m[0, 20] = 1e-4, 2, 6.5
    m.var_m2[1, 21], m.count[1, 21] = 1e-4, 10
    # A gap of rows 18-29, columns 0-12: cells inside it see nothing even in 9x9.
    unobserve(slice(18, 30), slice(0, 13))
    m.var_m2[25, 2], m.count[25, 2] = 1e-4, 3  # three returns alone: too few to verify
    m.var_m2[25, 8], m.count[25, 8] = 1e-4, 8  # eight returns alone: kept
    out, n = despike(m, PriorConfig())
    assert np.isinf(out.var_m2[0, 20]) and np.isinf(out.var_m2[25, 2])
    assert np.isfinite(out.var_m2[25, 8]) and np.isfinite(out.var_m2[1, 21])
    assert n == 2
    # with despiking off, only min_count applies
    assert despike(m, PriorConfig(despike_m=None))[1] == 0


def test_despike_ignores_single_return_neighbours():
    """A layer of single-return dust cells must not carry the median: a two-return dust cell inside it is
    still a spike against the trusted ground around it."""
    g = Grid(0.0, 0.0, 0.1, 20, 20)
    m = ElevationMap.empty(g)
    m.mean_m[:] = 0.2
    m.var_m2[:] = 1e-4
    m.count[:] = 10
    m.mean_m[5:15, 5:15] = 4.5  # dust layer of single returns
    m.count[5:15, 5:15] = 1
    m.count[10, 10] = 2  # one dust cell with two returns inside it
    ring = np.zeros((20, 20), bool)
    ring[3:17, 3:17] = True
    ring[5:15, 5:15] = False
    out, n = despike(m, PriorConfig())
    assert np.isinf(out.var_m2[10, 10])
    assert np.isinf(out.var_m2[5:15, 5:15]).all()
    assert np.isfinite(out.var_m2[ring]).all()


def test_run_in_site_crs_turned_and_tilted(tmp_path):
    """A placement with a heading and a tilt (no longer refused): the map's cells lie on the true surface."""
    from inspect_cli.georef import T_site_vehicle_from
    from inspect_cli.site_frame import apply, invert_similarity

    root = tmp_path / "s"
    info = make_plane_site(root, scans=2)
    meta = yaml.safe_load((root / "site.yaml").read_text())
    T = T_site_vehicle_from(350000.0, 4100000.0, 50.0, 37.0, 1.5, -2.0)
    meta.update(crs="EPSG:32652", T_site_vehicle=T.tolist())
    (root / "site.yaml").write_text(yaml.safe_dump(meta))
    r = run(root, info["rig"], PriorConfig(fill="none"), tmp_path / "p.tif")
    dem = read_dem(tmp_path / "p.tif")
    assert r.frame == "site" and "32652" in dem.crs
    X, Y = dem.grid.centers()
    ok = np.isfinite(dem.elevation)
    assert ok.sum() > 100 and 349_980 < X[ok].min() < 350_020 and 4_099_980 < Y[ok].min() < 4_100_020
    p_v = apply(invert_similarity(T), np.c_[X[ok], Y[ok], dem.elevation[ok].astype(np.float64)])
    err = p_v[:, 2] - plane(p_v[:, 0], p_v[:, 1])
    assert abs(np.median(err)) < 0.005


def test_a_lidar_the_rig_lacks_is_named_with_what_to_add(tmp_path):
    """scans.csv of a LiDAR the rig has no entry for: one message naming the entry and the mount to add.

    Formerly the hint was `PriorConfig.range_sigma_m` (the CLI's --range-sigma), and with the mount missing
    too following it led to a second error (no transform T_..._lidar_...). With rig.yaml v2 a LiDAR is what
    the rig's lidars declare, so the message says what a LiDAR of the rig needs; a missing mount of a
    declared LiDAR is named on its own."""
    from dataclasses import replace

    root = tmp_path / "s"
    rig = make_plane_site(root, scans=2)["rig"]
    sensor = next(iter(rig.lidars))
    no_spec = replace(rig, lidars={n: v for n, v in rig.lidars.items() if n != sensor})
    for cfg in (PriorConfig(), PriorConfig(range_sigma_m=0.03)):
        with pytest.raises(
            InputDataError, match=rf"unknown sensor.*needs its entry lidars\.{sensor} .*mount"
        ) as e:
            run(root, no_spec, cfg, None)
        assert "range_sigma_m)" in str(e.value) and "PriorConfig" not in str(e.value)
    mount = next(n for n in rig.transforms if n.endswith(f"_{sensor}"))
    no_mount = replace(rig, transforms={n: t for n, t in rig.transforms.items() if n != mount})
    with pytest.raises(InputDataError, match=rf"no transform {mount}, but scans.csv has scans of {sensor}"):
        run(root, no_mount, PriorConfig(), None)
