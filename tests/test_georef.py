"""Site coordinates (georef), gnss.csv and the GNSS placement fit, against independent expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inspect_cli.errors import DegenerateCaptureError, InputDataError, SchemaError
from inspect_cli.geometry import make_T, rot_z
from inspect_cli.georef import (
    T_site_vehicle_from,
    check_rigid,
    geographic_to_site,
    load_crs,
    meridian_convergence_deg,
    same_crs,
    true_to_grid_azimuth_deg,
)
from inspect_cli.io.gnss import GnssFixes, read_gnss, write_gnss
from inspect_cli.placement import fit_placement, site_from_vehicle, vehicle_from_site

SWEREF = "EPSG:3006"  # SWEREF 99 TM: transverse Mercator, central meridian 15 E, scale 0.9996


def test_crs_checks():
    c = load_crs(SWEREF, "site.yaml: crs")
    assert c.horizontal_unit == "metre" and c.metres_per_unit == 1.0
    ft = load_crs("EPSG:2229", "x")  # NAD83 / California zone 5 (ftUS)
    assert ft.metres_per_unit == pytest.approx(1200 / 3937)
    assert "US survey foot" in ft.units_note
    with pytest.raises(SchemaError, match="geographic"):
        load_crs("EPSG:4326", "site.yaml: crs")
    with pytest.raises(SchemaError, match="not a CRS pyproj knows"):
        load_crs("EPSG:999999", "site.yaml: crs")


def test_same_crs_of_texts_and_checked_crss():
    # One test for both forms callers hold: a checked SiteCRS (merge) and a CRS text (survey, report).
    c = load_crs(SWEREF, "x")
    assert same_crs(c, load_crs(c.wkt, "y")) and same_crs(SWEREF, c.wkt) and same_crs(c, SWEREF)
    assert not same_crs(c, load_crs("EPSG:32633", "z"))
    assert not same_crs("EPSG:3006", "not a crs")


def test_meridian_convergence_against_the_series():
    c = load_crs(SWEREF, "x")
    E, N = 674_000.0, 6_580_000.0
    lat, lon = (
        59.32287,
        18.05797,
    )  # geographic position of (E, N), from pyproj and checked by the series below
    e, n, _ = geographic_to_site(lat, lon, 0.0, c, None)
    assert abs(e - E) < 1.0 and abs(n - N) < 1.0
    # Transverse Mercator: gamma = dl sin(phi) (1 + dl^2 cos^2(phi) / 3 (1 + 3 eta^2)) to third order.
    dl, phi = math.radians(lon - 15.0), math.radians(lat)
    eta2 = 0.00673949674228 * math.cos(phi) ** 2  # second eccentricity^2 of GRS 80 times cos^2
    gamma = math.degrees(dl * math.sin(phi) * (1 + dl**2 * math.cos(phi) ** 2 / 3 * (1 + 3 * eta2)))
    assert meridian_convergence_deg(c, E, N)[0] == pytest.approx(gamma, abs=2e-4)
    assert 2.5 < gamma < 2.7  # the "about 2.6 deg at E 674,000"
    # True north has grid azimuth -gamma: a grid azimuth of 0 is a true azimuth of +gamma.
    assert true_to_grid_azimuth_deg(gamma, c, E, N)[0] == pytest.approx(0.0, abs=2e-4)


def test_geoid_separation_and_feet():
    c = load_crs(SWEREF, "x")
    _, _, H = geographic_to_site(59.3, 18.0, 60.0, c, 24.5)
    assert H == pytest.approx(35.5)
    ft = load_crs("EPSG:2229", "x")
    _, _, Hf = geographic_to_site(34.0, -118.0, 100.0, ft, 0.0)
    assert Hf == pytest.approx(100.0 / (1200 / 3937))


def test_T_site_vehicle_from_and_rigid_checks():
    T = T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 90.0)  # x axis towards grid east
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-15)
    T = T_site_vehicle_from(0, 0, 0, 0.0)  # x axis towards grid north
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-15)
    check_rigid(T_site_vehicle_from(1, 2, 3, 30, 2, -3), "x")
    bad = np.eye(4)
    bad[0, 0] = 1.001
    with pytest.raises(SchemaError, match="not a rotation"):
        check_rigid(bad, "site.yaml: T_site_vehicle")
    mirror = np.diag([1.0, -1.0, 1.0, 1.0])
    with pytest.raises(SchemaError, match="not a rotation"):
        check_rigid(mirror, "site.yaml: T_site_vehicle")


def test_site_vehicle_round_trip_at_national_grid_magnitudes():
    T = T_site_vehicle_from(674_123.4567, 6_580_432.1234, 31.25, 37.0, 1.5, -2.0)
    p = np.random.default_rng(0).uniform(-10, 10, (1000, 3))
    q = site_from_vehicle(T, p, None)
    np.testing.assert_allclose(vehicle_from_site(T, q, None), p, atol=1e-9)
    ft = load_crs("EPSG:2229", "x")
    qf = site_from_vehicle(T, p, ft)  # 1 m is 3.28 ft
    np.testing.assert_allclose(np.linalg.norm(qf[1] - qf[0]), np.linalg.norm(p[1] - p[0]) * 3937 / 1200)


def _sweep_fixes(T_sv, T_cabin_gnss, swing_offset_deg, rng, n=120, sig=(0.01, 0.02, 0.05), heading=True):
    t = np.linspace(0.0, 60.0, n)
    swing_true = np.linspace(-30, 30, n)
    th = np.radians(swing_true + swing_offset_deg)
    R = rot_z(th)
    a = np.einsum("nij,j->ni", R, T_cabin_gnss[:3, 3])
    x = np.einsum("nij,j->ni", R, T_cabin_gnss[:3, 0])
    p = a @ T_sv[:3, :3].T + T_sv[:3, 3]
    d = x @ T_sv[:3, :3].T
    az = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    s = np.array([sig[0], sig[0], sig[1]])
    enh = p + rng.normal(0, 1, (n, 3)) * s
    hd = (az + rng.normal(0, sig[2], n)) if heading else np.full(n, np.nan)
    fixes = GnssFixes(
        path=__import__("pathlib").Path("gnss.csv"),
        t_s=t,
        enh=enh,
        heading_deg=hd,
        fix=("rtk_fixed",) * n,
        sigma_enh=np.tile(s, (n, 1)),
        sigma_heading_deg=np.full(n, sig[2] if heading else np.nan),
    )
    return fixes, t, swing_true


def test_fit_placement_recovers_the_truth_within_its_stated_sigma():
    rng = np.random.default_rng(3)
    T_sv = T_site_vehicle_from(674_000.0, 6_580_000.0, 31.0, 212.0)
    T_cg = make_T(
        rot_z(np.radians(5.0)), np.array([-1.2, 0.8, 3.1])
    )  # antenna behind-left, baseline turned 5 deg
    fixes, t, swing = _sweep_fixes(T_sv, T_cg, 0.0, rng)
    p = fit_placement(fixes, t, swing, 0.0, T_cg, None)
    assert p.fixes_used == 120 and p.level_assumed
    # White noise only here: the error is well inside the stated sigma, which has the per-fix sigma as a floor.
    assert np.linalg.norm(p.T_site_vehicle[:2, 3] - T_sv[:2, 3]) < 3 * p.sigma_horizontal_m
    assert abs(p.T_site_vehicle[2, 3] - T_sv[2, 3]) < 3 * p.sigma_vertical_m
    az = math.degrees(math.atan2(p.T_site_vehicle[1, 0], p.T_site_vehicle[0, 0]))
    az_true = math.degrees(math.atan2(T_sv[1, 0], T_sv[0, 0]))
    assert abs(az - az_true) < 3 * p.sigma_heading_deg
    # The formal part alone: 120 fixes of 1 cm put the centre within ~1 mm; check the fit uses them.
    assert np.linalg.norm(p.T_site_vehicle[:2, 3] - T_sv[:2, 3]) < 0.005
    assert p.residual_rms["horizontal_m"] == pytest.approx(0.01 * math.sqrt(2), rel=0.2)


def test_fit_placement_without_headings_uses_the_arc():
    rng = np.random.default_rng(4)
    T_sv = T_site_vehicle_from(500_000.0, 6_000_000.0, 10.0, 75.0)
    T_cg = make_T(np.eye(3), np.array([-1.5, 1.0, 3.0]))
    fixes, t, swing = _sweep_fixes(T_sv, T_cg, 0.0, rng, heading=False)
    p = fit_placement(fixes, t, swing, 0.0, T_cg, None)
    az = math.degrees(math.atan2(p.T_site_vehicle[1, 0], p.T_site_vehicle[0, 0]))
    az_true = math.degrees(math.atan2(T_sv[1, 0], T_sv[0, 0]))
    # 1 cm fixes on a 1.8 m arc over 60 deg: the azimuth to a few tenths of a degree.
    assert abs(az - az_true) < 3 * p.sigma_heading_deg and p.sigma_heading_deg < 0.5


def test_fit_placement_refuses_too_few_or_non_rtk(tmp_path):
    rng = np.random.default_rng(5)
    T_sv = T_site_vehicle_from(0, 0, 0, 0)
    T_cg = make_T(np.eye(3), np.array([-1.0, 1.0, 3.0]))
    fixes, t, swing = _sweep_fixes(T_sv, T_cg, 0.0, rng, n=8)
    single = GnssFixes(
        fixes.path,
        fixes.t_s,
        fixes.enh,
        fixes.heading_deg,
        ("single",) * 8,
        fixes.sigma_enh,
        fixes.sigma_heading_deg,
    )
    with pytest.raises(DegenerateCaptureError, match="0 RTK fixes"):
        fit_placement(single, t, swing, 0.0, T_cg, None)


def test_gnss_csv_round_trip_to_a_tenth_of_a_millimetre(tmp_path):
    rng = np.random.default_rng(6)
    T_sv = T_site_vehicle_from(674_000.0, 6_580_000.0, 31.0, 10.0)
    fixes, _, _ = _sweep_fixes(T_sv, make_T(np.eye(3), np.array([-1.0, 1.0, 3.0])), 0.0, rng, n=20)
    back = read_gnss(write_gnss(tmp_path / "gnss.csv", fixes))
    np.testing.assert_allclose(back.enh, fixes.enh, rtol=0, atol=5e-5)
    np.testing.assert_allclose(back.heading_deg, fixes.heading_deg, atol=5e-7)
    assert back.fix == fixes.fix


def test_gnss_csv_bad_rows(tmp_path):
    head = "timestamp_s,easting,northing,height,heading_deg,fix,sigma_easting,sigma_northing,sigma_height,sigma_heading_deg\n"
    f = tmp_path / "gnss.csv"
    f.write_text(head + "0,1,2,3,,rtk_fixed,0.01,0.01,0.02,\n1,nan,2,3,,rtk_fixed,0.01,0.01,0.02,\n")
    with pytest.raises(InputDataError, match="easting"):
        read_gnss(f)
    f.write_text(head + "0,1,2,3,,moon,0.01,0.01,0.02,\n")
    with pytest.raises(InputDataError, match="fix"):
        read_gnss(f)
    f.write_text(head + "1,1,2,3,,2,0.01,0.01,0.02,\n0,1,2,3,,2,0.01,0.01,0.02,\n")
    with pytest.raises(InputDataError, match="goes back"):
        read_gnss(f)
    f.write_text(head + "0,1,2,3,10,2,0.01,0.01,0.02,\n")
    with pytest.raises(InputDataError, match="sigma_heading_deg"):
        read_gnss(f)
    f.write_text(head + "0,1,2,3,,2,0.01,0.01,0.02,\n")
    assert read_gnss(f).fix == ("gbas",)  # ROS NavSatStatus code 2


def test_placement_of_a_site(tiny_site, tmp_path):
    import shutil

    import yaml

    from inspect_cli.placement import placement_of
    from inspect_cli.rig import load_rig
    from inspect_cli.site import load_site

    root = tmp_path / "site"
    shutil.copytree(tiny_site, root, ignore=shutil.ignore_patterns("calibration"))
    rig = load_rig(root / "truth" / "rig.yaml")
    assert placement_of(load_site(root), rig) is None  # no CRS: the vehicle frame
    meta = yaml.safe_load((root / "site.yaml").read_text())
    meta.pop("T_site_vehicle")
    meta["crs"] = SWEREF
    (root / "site.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(InputDataError, match="nothing places the vehicle"):
        placement_of(load_site(root), rig)
    T = T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 37.0)
    meta.update(T_site_vehicle=T.tolist(), T_site_vehicle_sigma={"horizontal_m": 0.02})
    (root / "site.yaml").write_text(yaml.safe_dump(meta))
    p = placement_of(load_site(root), rig)
    assert p.source == "site.yaml" and p.sigma_horizontal_m == 0.02 and np.isnan(p.sigma_vertical_m)
    np.testing.assert_array_equal(p.T_site_vehicle, T)
    (root / "survey" / "gnss.csv").write_text("timestamp_s\n")
    with pytest.raises(InputDataError, match="T_cabin_gnss"):
        placement_of(load_site(root), rig)
    meta["T_site_vehicle"] = [[1.0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    (root / "site.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(SchemaError, match="not a rotation"):
        load_site(root)


def test_mixed_height_units_and_rounded_matrices():
    with pytest.raises(SchemaError, match="heights in metre but eastings in US survey foot"):
        load_crs("EPSG:2227+5703", "site.yaml: crs")
    T = np.round(T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 37.0), 5)  # typed with 5 decimals
    R = check_rigid(T, "x")[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_fit_placement_with_swing_readings_that_wrap():
    rng = np.random.default_rng(7)
    T_sv = T_site_vehicle_from(674_000.0, 6_580_000.0, 31.0, 212.0)
    T_cg = make_T(rot_z(np.radians(5.0)), np.array([-1.2, 0.8, 3.1]))
    fixes, t, swing = _sweep_fixes(T_sv, T_cg, 0.0, rng)
    a = fit_placement(fixes, t, swing, 0.0, T_cg, None)
    b = fit_placement(fixes, t, np.mod(swing, 360.0), 0.0, T_cg, None)  # -30..30 read as 330..360, 0..30
    np.testing.assert_allclose(b.T_site_vehicle, a.T_site_vehicle, atol=1e-9)


def test_ellipsoidal_gnss_heights_made_orthometric_or_warned(tmp_path, caplog):
    from types import SimpleNamespace

    from inspect_cli.placement import orthometric_fixes

    rng = np.random.default_rng(0)
    fixes, _, _ = _sweep_fixes(
        T_site_vehicle_from(674_000.0, 6_580_000.0, 31.0, 0.0), np.eye(4), 0.0, rng, n=10
    )

    def site(heights, N):
        return SimpleNamespace(
            meta={"gnss": {"heights": heights}},
            geoid_separation_m=N,
            root=tmp_path,
            gnss_csv=tmp_path / "gnss.csv",
        )

    sweref, ftus = load_crs(SWEREF, "t"), load_crs("EPSG:2229", "t")
    f, h = orthometric_fixes(fixes, site("ellipsoidal", 24.5), sweref)
    assert h == "orthometric"
    np.testing.assert_allclose(f.enh[:, 2], fixes.enh[:, 2] - 24.5)
    np.testing.assert_array_equal(f.enh[:, :2], fixes.enh[:, :2])
    # N is metres; heights in US survey feet move by N in feet
    f, _ = orthometric_fixes(fixes, site("ellipsoidal", 24.5), ftus)
    np.testing.assert_allclose(fixes.enh[:, 2] - f.enh[:, 2], 24.5 * 3937 / 1200)
    # already orthometric, or unmarked: as they are, whatever N says
    for marked, word in (("orthometric", "orthometric"), (None, "as given")):
        f, h = orthometric_fixes(fixes, site(marked, 24.5), sweref)
        assert h == word and f is fixes
    with caplog.at_level("WARNING"):
        f, h = orthometric_fixes(fixes, site("ellipsoidal", None), sweref)
    assert h == "ellipsoidal" and f is fixes
    assert "heights are ellipsoidal" in caplog.text and "geoid_separation_m" in caplog.text


@pytest.mark.parametrize("kind", ["step", "spikes"])
def test_a_heading_that_jumps_does_not_turn_the_placement(kind, caplog):
    # A receiver that re-solves its baseline mid-sweep (a 3 deg step) or a few epochs off by 8 deg: fitted
    # as they come, the azimuth takes a share of the jump (about half of a step in the middle); found,
    # the fit keeps its stated sigma.
    import logging
    from dataclasses import replace

    rng = np.random.default_rng(6)
    T_sv = T_site_vehicle_from(674_000.0, 6_580_000.0, 31.0, 212.0)
    T_cg = make_T(rot_z(np.radians(5.0)), np.array([-1.2, 0.8, 3.1]))
    fixes, t, swing = _sweep_fixes(T_sv, T_cg, 0.0, rng)
    h = fixes.heading_deg.copy()
    if kind == "step":
        h[60:] += 3.0
    else:
        h[[20, 21, 80]] += 8.0
    bad = replace(fixes, heading_deg=h)
    az_true = math.degrees(math.atan2(T_sv[1, 0], T_sv[0, 0]))
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        p = fit_placement(bad, t, swing, 0.0, T_cg, None)
    az = math.degrees(math.atan2(p.T_site_vehicle[1, 0], p.T_site_vehicle[0, 0]))
    assert abs(az - az_true) < 3 * p.sigma_heading_deg
    shift = 1.5 if kind == "step" else 8.0 * 3 / 120
    assert abs(az - az_true) < shift / 3  # well inside what the jump would have turned it by
    if kind == "step":
        import re

        size = float(re.search(r"the heading steps by ([+-][0-9.]+) deg", caplog.text).group(1))
        assert size == pytest.approx(3.0, abs=0.2)  # the 0.05 deg noise of the epochs on either side
    else:
        assert "3 heading(s) jump" in caplog.text
