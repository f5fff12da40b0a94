"""Step-one bundle adjustment through gtsam and through pycolmap (Ceres), on the same problem as ours.

Both take the same observations and priors as the ``numpy`` backend (:mod:`.poses`) and return the
refined ``T_vehicle_left (F, 4, 4)`` and points ``(P, 3)``. What each library can and cannot express:

- gtsam: no distortion model in the projection factors we can use from Python without a slow Python
  callback per factor, so the measurements are undistorted once to normalised coordinates and projected
  with a ``Cal3_S2`` of focal 1; each measurement's sigma is divided by the local scale of the distortion
  (the Jacobian of pixels wrt normalised coordinates), so the weighting is the pixel one to first order.
  The right camera is the left pose composed with ``body_P_sensor = T_left_right``. Pose priors are
  ``PriorFactorPose3`` with our left-perturbation covariance carried to gtsam's right perturbation by the
  adjoint.
- pycolmap: a rig (left reference sensor, right at ``T_right_left``), one frame per stereo pair, COLMAP's
  own OPENCV / FULL_OPENCV / OPENCV_FISHEYE distortion (so residuals are true pixels). Its pose priors are
  *position* priors only: we give each frame's left-camera centre with the centre covariance propagated
  from our 6x6 (the swing's 2 degrees at the boom's reach is the dominant term), and the rotations are left
  to the images. Per-observation sigmas are not supported: the loss scale is ``loss_scale`` times the
  median sigma.
"""

from __future__ import annotations

import numpy as np

from ...errors import ConvergenceError, ParameterError
from ...geometry import invert, skew
from ..types import BAProblem, Observations
from .config import BAConfig


def solve(backend: str, problem: BAProblem, X0: np.ndarray, obs: Observations, cfg: BAConfig):
    if backend == "gtsam":
        return solve_gtsam(problem, X0, obs, cfg)
    if backend == "pycolmap":
        return solve_pycolmap(problem, X0, obs, cfg)
    raise ParameterError(f"unknown BA backend '{backend}'")


def left_to_right_cov(T: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Covariance of gtsam's right perturbation ``T Exp(xi)`` from ours (``[w, rho]`` on the left).

    ``xi = [R^T w, R^T rho - R^T [t]x w]``.
    """
    R = T[:, :3, :3]
    Rt = np.swapaxes(R, 1, 2)
    A = np.zeros((len(T), 6, 6))
    A[:, :3, :3] = Rt
    A[:, 3:, 3:] = Rt
    A[:, 3:, :3] = -Rt @ skew(T[:, :3, 3])
    return A @ cov @ np.swapaxes(A, 1, 2)


def _normalised(problem: BAProblem, obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised measurements ``(M, 2)`` and their sigma in normalised units ``(M,)``."""
    xy = np.empty((len(obs), 2))
    scale = np.empty(len(obs))
    for c, cam in enumerate((problem.left, problem.right)):
        m = obs.camera == c
        if not m.any():
            continue
        xy[m] = cam.undistort_fast(obs.uv_px[m])
        _, J, _ = cam.project_jacobian(np.c_[xy[m], np.ones(m.sum())])
        # pixels per normalised unit: sqrt(|det|) of d uv / d xy, i.e. focal times the distortion's local scale
        scale[m] = np.sqrt(np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]))
    return xy, obs.sigma_px / scale


def solve_gtsam(problem: BAProblem, X0: np.ndarray, obs: Observations, cfg: BAConfig):
    import gtsam
    from gtsam.symbol_shorthand import L, X

    F = len(problem.T_vehicle_left_init)
    xy, sig = _normalised(problem, obs)
    K = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
    body = {0: gtsam.Pose3(), 1: gtsam.Pose3(invert(problem.T_right_left))}
    graph = gtsam.NonlinearFactorGraph()
    models: dict = {}

    def model(s: float):
        key = round(float(s), 12)
        if key not in models:
            base = gtsam.noiseModel.Isotropic.Sigma(2, key)
            if cfg.loss == "none":
                models[key] = base
            else:
                est = (
                    gtsam.noiseModel.mEstimator.Cauchy.Create(cfg.loss_scale)
                    if cfg.loss == "cauchy"
                    else gtsam.noiseModel.mEstimator.Huber.Create(cfg.loss_scale)
                )
                models[key] = gtsam.noiseModel.Robust.Create(est, base)
        return models[key]

    # sigma in normalised units varies smoothly with the distortion: quantise to 0.1 % to share models
    q = np.exp(np.round(np.log(sig) * 1000) / 1000)
    for k in range(len(obs)):  # gtsam's Python API adds factors one at a time
        graph.add(
            gtsam.GenericProjectionFactorCal3_S2(
                xy[k],
                model(q[k]),
                X(int(obs.frame[k])),
                L(int(obs.point[k])),
                K,
                False,
                False,
                body[int(obs.camera[k])],
            )
        )
    cov = left_to_right_cov(problem.T_vehicle_left_init, problem.pose_prior_cov)
    values = gtsam.Values()
    for f in range(F):
        pose = gtsam.Pose3(problem.T_vehicle_left_init[f])
        graph.add(gtsam.PriorFactorPose3(X(f), pose, gtsam.noiseModel.Gaussian.Covariance(cov[f])))
        values.insert(X(f), pose)
    for p in range(len(X0)):
        values.insert(L(p), gtsam.Point3(*X0[p]))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.function_tolerance)
    params.setAbsoluteErrorTol(0.0)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError as err:
        raise ConvergenceError(f"gtsam bundle adjustment failed: {err}") from err
    T = np.stack([result.atPose3(X(f)).matrix() for f in range(F)])
    P = np.stack([result.atPoint3(L(p)) for p in range(len(X0))]) if len(X0) else np.zeros((0, 3))
    return T, P


def _colmap_camera(pycolmap, cam, camera_id: int):
    fu, fv, pu, pv = cam.intrinsics
    # COLMAP puts pixel centres at +0.5 (the top-left pixel's centre is (0.5, 0.5)); ours at 0
    base = [fu, fv, pu + 0.5, pv + 0.5]
    if cam.distortion_model == "equidistant":
        model, params = "OPENCV_FISHEYE", base + list(cam.D)
    elif cam.distortion_model == "none":
        model, params = "PINHOLE", base
    else:
        k1, k2, p1, p2, k3 = cam.D
        if k3 == 0.0:
            model, params = "OPENCV", base + [k1, k2, p1, p2]
        else:
            model, params = "FULL_OPENCV", base + [k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]
    return pycolmap.Camera(
        model=model, width=cam.width, height=cam.height, params=params, camera_id=camera_id
    )


def _rigid(pycolmap, T: np.ndarray):
    return pycolmap.Rigid3d(pycolmap.Rotation3d(T[:3, :3]), T[:3, 3])


def solve_pycolmap(problem: BAProblem, X0: np.ndarray, obs: Observations, cfg: BAConfig):
    import pycolmap

    F = len(problem.T_vehicle_left_init)
    rec = pycolmap.Reconstruction()
    cams = [_colmap_camera(pycolmap, c, i + 1) for i, c in enumerate((problem.left, problem.right))]
    for c in cams:
        rec.add_camera(c)
    rig = pycolmap.Rig()
    rig.rig_id = 1
    rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, 1))
    rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, 2), _rigid(pycolmap, problem.T_right_left))
    rec.add_rig(rig)
    # image id of (frame f, camera c) = 2 f + c + 1; observations sorted per image give the point2D index
    image_of = obs.frame * 2 + obs.camera + 1
    order = np.lexsort((obs.point, image_of))
    counts = np.bincount(image_of, minlength=2 * F + 1)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    idx2d = np.empty(len(obs), dtype=np.int64)
    idx2d[order] = np.arange(len(obs)) - starts[image_of[order]]
    T_left_vehicle = invert(problem.T_vehicle_left_init)
    uv = obs.uv_px + 0.5
    for f in range(F):
        frame = pycolmap.Frame()
        frame.frame_id = f + 1
        frame.rig_id = 1
        frame.rig_from_world = _rigid(pycolmap, T_left_vehicle[f])
        for c in range(2):
            frame.add_data_id(
                pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, c + 1), 2 * f + c + 1)
            )
        rec.add_frame(frame)
        rec.register_frame(f + 1)
        for c in range(2):
            iid = 2 * f + c + 1
            sel = order[starts[iid] : starts[iid] + counts[iid]]
            image = pycolmap.Image(name=f"{f:05d}_{c}", keypoints=uv[sel], camera_id=c + 1, image_id=iid)
            image.frame_id = f + 1
            rec.add_image(image)
    # tracks, one Python call per point (pycolmap has no batched constructor)
    po = np.argsort(obs.point, kind="stable")
    pstart = np.searchsorted(obs.point[po], np.arange(len(X0) + 1))
    ids = np.empty(len(X0), dtype=np.int64)
    for p in range(len(X0)):
        sl = po[pstart[p] : pstart[p + 1]]
        track = pycolmap.Track()
        track.add_elements(
            [pycolmap.TrackElement(int(i), int(j)) for i, j in zip(image_of[sl], idx2d[sl], strict=True)]
        )
        ids[p] = rec.add_point3D(X0[p], track)

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = False
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    opts.refine_sensor_from_rig = False
    opts.print_summary = False
    sigma = float(np.median(obs.sigma_px))
    if cfg.loss != "none":
        opts.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, cfg.loss.upper())
        opts.ceres.loss_function_scale = cfg.loss_scale * sigma
    so = opts.ceres.solver_options
    so.max_num_iterations = cfg.max_iterations
    so.function_tolerance = cfg.function_tolerance
    so.num_threads = -1
    config = pycolmap.BundleAdjustmentConfig()
    for iid in range(1, 2 * F + 1):
        config.add_image(iid)
    # position priors on the left camera centres, covariance of c = t: d c = -[t]x w + rho
    T0 = problem.T_vehicle_left_init
    A = np.concatenate([-skew(T0[:, :3, 3]), np.broadcast_to(np.eye(3), (F, 3, 3))], axis=2)
    cov_c = A @ problem.pose_prior_cov @ np.swapaxes(A, 1, 2)
    priors = []
    for f in range(F):
        pr = pycolmap.PosePrior()
        pr.pose_prior_id = f + 1
        pr.corr_data_id = pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, 1), 2 * f + 1)
        pr.position = T0[f, :3, 3]
        pr.position_covariance = cov_c[f]
        pr.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
        priors.append(pr)
    prior_opts = pycolmap.PosePriorBundleAdjustmentOptions()
    try:
        adjuster = pycolmap.create_pose_prior_bundle_adjuster(opts, prior_opts, config, priors, rec)
        summary = adjuster.solve()
    except (RuntimeError, ValueError) as err:
        raise ConvergenceError(f"pycolmap bundle adjustment failed: {err}") from err
    if summary is not None and hasattr(summary, "is_solution_usable") and not summary.is_solution_usable():
        raise ConvergenceError("pycolmap bundle adjustment: no usable solution")
    T = np.stack(
        [
            invert(
                rec.frame(f + 1).rig_from_world.matrix4x4()
                if hasattr(rec.frame(f + 1).rig_from_world, "matrix4x4")
                else np.r_[rec.frame(f + 1).rig_from_world.matrix(), [[0, 0, 0, 1.0]]]
            )
            for f in range(F)
        ]
    )
    P = np.stack([rec.point3D(int(i)).xyz for i in ids]) if len(ids) else np.zeros((0, 3))
    return T, P
