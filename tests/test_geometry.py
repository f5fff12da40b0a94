import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from inspect_cli import geometry as g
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


def test_rotations_match_scipy():
    """The closed-form rotation conversions against scipy's Rotation, near zero and near pi included."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.r_[rng.uniform(0, np.pi, 370), [0.0, 1e-12, 1e-9, 1e-6, 1e-5, 1e-4, 2e-4, 1e-3]]
    angles = np.r_[angles, np.pi - np.array([0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 0.01, 0.1, 0.3, 0.5])]
    angles = np.r_[angles, rng.uniform(0, 1e-3, 400 - len(angles))]
    r = axes * angles[:, None]
    R = g.from_rotvec(r)
    R_sp = Rotation.from_rotvec(r).as_matrix()
    assert np.abs(R - R_sp).max() < 1e-14
    assert np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() < 1e-14
    # rotvec: the same rotation back (at pi, r and -r are the same rotation)
    back = g.rotvec(R_sp)
    assert np.abs(g.from_rotvec(back) - R_sp).max() < 1e-13
    not_pi = angles < np.pi - 1e-6
    assert np.abs(back[not_pi] - Rotation.from_matrix(R_sp[not_pi]).as_rotvec()).max() < 1e-12
    q = g.quat_wxyz(R_sp)
    q_sp = Rotation.from_matrix(R_sp).as_quat()[:, [3, 0, 1, 2]]
    # q and -q are one rotation (at pi, w = 0 leaves the sign to either): the nearer of the two
    d = np.minimum(np.abs(q - q_sp).max(axis=1), np.abs(q + q_sp).max(axis=1))
    assert np.all(q[:, 0] >= 0) and d.max() < 1e-14
    assert np.abs(g.rot_axis_angle(axes[0], angles[0]) - R[0]).max() < 1e-14


def test_mean_rotation_matches_scipy_for_nearby_rotations():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    base = Rotation.from_rotvec([0.3, -1.2, 0.5])
    Rs = (Rotation.from_rotvec(rng.normal(scale=0.01, size=(20, 3))) * base).as_matrix()
    M = g.mean_rotation(Rs)
    assert (
        np.abs(M - Rotation.from_matrix(Rs).mean().as_matrix()).max() < 1e-6
    )  # 1e-6: chordal vs quaternion mean
    assert np.abs(M @ M.T - np.eye(3)).max() < 1e-14 and np.linalg.det(M) > 0
    assert np.abs(g.mean_rotation(Rs[:1]) - Rs[0]).max() < 1e-14


@settings(max_examples=50, deadline=None)
@given(vec, vec)
def test_skew_is_the_cross_product(v, u):
    v, u = np.array(v), np.array(u)
    assert np.allclose(g.skew(v) @ u, np.cross(v, u), atol=1e-12)
    assert np.array_equal(g.skew(np.stack([v, u]))[1], g.skew(u))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3), st.floats(0.0, 1.0))
def test_so3_left_jacobian_inv_is_the_derivative_of_the_log(w, scale):
    # d rotvec(exp(dw) exp(w)) / d dw by central differences (w scaled into (0, 3] rad, and near zero)
    w = np.array(w) * scale
    if np.linalg.norm(w) > 3.0:
        w *= 3.0 / np.linalg.norm(w)
    h = 1e-6
    R = from_rotvec(w)
    num = np.stack(
        [(g.rotvec(from_rotvec(h * e) @ R) - g.rotvec(from_rotvec(-h * e) @ R)) / (2 * h) for e in np.eye(3)],
        axis=1,
    )
    # central differences: error ~ h^2 times the third derivative, plus rounding ~ 1e-16 / h
    assert np.allclose(g.so3_left_jacobian_inv(w[None])[0], num, atol=1e-6)
