"""Camera model: the analytic projection Jacobian and the undistortions against finite differences and
round trips, for all three distortion models."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.camera import Camera

CAMERAS = [
    Camera("c", (900.0, 905.0, 640.0, 360.0), (1280, 720), "radtan", (-0.12, 0.05, 4e-4, -3e-4, 0.01)),
    Camera("c", (400.0, 400.0, 320.0, 240.0), (640, 480), "equidistant", (0.1, -0.02, 0.003, -0.001)),
    Camera("c", (500.0, 500.0, 320.0, 240.0), (640, 480), "none", (0.0, 0.0, 0.0, 0.0, 0.0)),
]


def _points(n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(1)
    return np.c_[rng.uniform(-0.6, 0.6, (n, 2)), np.ones(n)] * rng.uniform(2, 8, (n, 1))


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.distortion_model)
def test_projection_jacobian_and_undistortion(cam):
    p = _points()
    uv, J, front = cam.project_jacobian(p)
    assert front.all()
    assert np.allclose(uv, cam.project(p)[0], atol=1e-10)
    h = 1e-6
    num = np.stack(
        [(cam.project(p + h * e)[0] - cam.project(p - h * e)[0]) / (2 * h) for e in np.eye(3)], axis=2
    )
    assert np.allclose(J, num, rtol=1e-6, atol=1e-4)
    xy = cam.undistort_fast(uv)
    assert np.allclose(xy, p[:, :2] / p[:, 2:], atol=1e-10)


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.distortion_model)
def test_undistort_start_is_close_enough_to_triangulate_from(cam):
    # a start for the triangulation: within 1e-4 in normalised units (under 0.1 px at these focal lengths),
    # which the refinement in pixels then removes
    p = _points()
    uv, _ = cam.project(p)
    assert np.abs(cam.undistort_start(uv) - p[:, :2] / p[:, 2:]).max() < 1e-4
    assert cam.undistort_start(np.zeros((0, 2))).shape == (0, 2)


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.distortion_model)
def test_jacobian_on_the_optical_axis_is_the_pinholes(cam):
    # at the image centre every model's distortion has unit derivative (equidistant: theta ~ r)
    z = np.array([2.0, 5.0])
    p = np.c_[np.zeros((2, 2)), z]
    uv, J, front = cam.project_jacobian(p)
    fu, fv, pu, pv = cam.intrinsics
    assert front.all() and np.allclose(uv, [[pu, pv]] * 2)
    expect = np.zeros((2, 2, 3))
    expect[:, 0, 0], expect[:, 1, 1] = fu / z, fv / z
    assert np.allclose(J, expect, rtol=1e-12, atol=0)


def test_points_behind_the_camera_are_masked():
    cam = CAMERAS[0]
    _, J, front = cam.project_jacobian(np.array([[0.1, 0.2, -1.0], [0.1, 0.2, 0.0], [0.1, 0.2, 1.0]]))
    assert front.tolist() == [False, False, True] and np.isfinite(J).all()
