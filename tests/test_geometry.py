import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from inspect_cli.camera import Camera
from inspect_cli.geometry import from_rotvec, invert, make_T, pose_error, transform_points

vec = st.lists(st.floats(-3, 3), min_size=3, max_size=3)


@settings(max_examples=50, deadline=None)
@given(vec, vec)
def test_inverse_composes_to_identity(r, t):
    T = make_T(from_rotvec(np.array(r)), np.array(t))
    assert np.allclose(T @ invert(T), np.eye(4), atol=1e-12)
    p = np.array([[1.0, 2.0, 3.0]])
    assert np.allclose(transform_points(invert(T), transform_points(T, p)), p)


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.9, 0.9), st.floats(-0.5, 0.5), st.sampled_from(["radtan", "equidistant"]))
def test_project_unproject_round_trip(x, y, model):
    coeffs = (-0.12, 0.05, 4e-4, -3e-4, 0.0) if model == "radtan" else (-0.02, 0.003, 0.0, 0.0)
    cam = Camera("c", (900.0, 905.0, 640.0, 360.0), (1280, 720), model, coeffs)
    uv, front = cam.project(np.array([[x, y, 1.0]]))
    assert front.all()
    back = cam.undistort_normalized(uv)
    assert np.allclose(back, [[x, y]], atol=1e-7)


def test_pose_error_measures_known_offsets():
    T = make_T(from_rotvec(np.array([0, 0, np.radians(2.0)])), [0.1, 0, 0])
    r, t = pose_error(T, np.eye(4))
    assert abs(r - 2.0) < 1e-9 and abs(t - 0.1) < 1e-12
