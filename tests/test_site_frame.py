"""site_frame: DEMs and points between the vehicle frame and site coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.georef import T_site_vehicle_from
from inspect_cli.io.dem import Dem, Grid
from inspect_cli.site_frame import apply, grid_covering, invert_similarity, resample_dem, similarity


def _plane_dem(grid: Grid, n: np.ndarray, d: float, crs=None) -> Dem:
    """The plane n . p = d sampled on ``grid`` (z solved per cell centre), sigma 1 cm, count 3."""
    X, Y = grid.centers()
    Z = (d - n[0] * X - n[1] * Y) / n[2]
    return Dem(
        grid,
        {
            "elevation": Z.astype(np.float32),
            "sigma": np.full(grid.shape, 0.01, np.float32),
            "count": np.full(grid.shape, 3.0, np.float32),
        },
        crs,
    )


@pytest.mark.parametrize("roll,pitch,units", [(0.0, 0.0, 1.0), (2.0, -3.0, 1.0), (1.0, 1.0, 3937 / 1200)])
def test_a_plane_resampled_from_site_to_vehicle_is_the_same_plane(roll, pitch, units):
    T = T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 37.0, roll, pitch)
    M_sv = similarity(T, units)
    M_vs = invert_similarity(M_sv)
    np.testing.assert_allclose(M_vs @ M_sv, np.eye(4), atol=1e-9)
    # A 25 deg slope in the vehicle frame: z = 3 - tan(25 deg) (x - 5).
    n_v = np.array([np.tan(np.radians(25)), 0.0, 1.0])
    d_v = 3 + 5 * n_v[0]
    # The same plane in site coordinates: n_s . p_s = d_s with p_s = M p_v.
    A, b = M_sv[:3, :3], M_sv[:3, 3]
    n_s = np.linalg.inv(A).T @ n_v
    d_s = d_v + n_s @ b
    roi = (3.0, 9.0, -6.0, 6.0)
    site_grid = grid_covering((0.0, 12.0, -9.0, 9.0), M_sv, 0.05 * units)
    site_dem = _plane_dem(site_grid, n_s, d_s, "EPSG:3006")
    vgrid = Grid.covering(*roi, 0.05)
    v = resample_dem(site_dem, M_vs, vgrid, None)
    X, Y = vgrid.centers()
    truth = 3 - n_v[0] * (X - 5)
    ok = np.isfinite(v.elevation)
    assert ok.mean() > 0.99
    # float32 bands at 30 m heights: 4 micrometre steps; the iteration converges far below that.
    np.testing.assert_allclose(v.elevation[ok], truth[ok], atol=2e-5 * units + 2e-5)
    # sigma is vertical: site units back to metres (cos(tilt) is within the 1 %); counts carried over.
    np.testing.assert_allclose(v.bands["sigma"][ok], 0.01 / units, rtol=1e-2)
    assert np.all(v.bands["count"][ok] == 3)
    assert v.crs is None


def test_points_round_trip_in_float64():
    T = T_site_vehicle_from(674_123.4567, 6_580_432.1234, 31.25, 37.0, 1.5, -2.0)
    M = similarity(T)
    p = np.random.default_rng(0).uniform(-10, 10, (100, 3))
    np.testing.assert_allclose(apply(invert_similarity(M), apply(M, p)), p, atol=1e-9)
