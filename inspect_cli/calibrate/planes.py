"""Planes seen by LiDARs: fitting on range residuals, closed-form transforms from matched planes, and the
joint range-residual refinement of a transform, one plane per patch and the range offsets.

A LiDAR's noise is along its rays, so every fit here works on range residuals (how far along its ray a
point is from where the ray meets the plane), not on point-to-plane distances. Used by l2l's sweep steps,
the scene refinements and board-plane l2l, and by l2c's board point selection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import from_rotvec, make_T


@dataclass(frozen=True)
class Patch:
    """A planar patch of a scan: its plane (sensor frame) and its support."""

    normal: np.ndarray
    """Unit normal, oriented towards the sensor."""
    offset_m: float
    """``normal . p = offset_m`` on the plane."""
    centroid: np.ndarray
    """Mean of the patch's points ``(3,)``."""
    n_points: int
    """Points (voxelised) on the patch."""
    extent_m: float
    """Twice the RMS spread of its points along their second principal axis (about 0.6x its smaller width)."""


def point_cloud(points: np.ndarray):
    """An open3d ``PointCloud`` of points ``(N, 3)`` (float64, contiguous as open3d needs)."""
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))


def apply_left_perturbation(x: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Left perturbation ``exp([w, v]) T0`` (first order in v: ``R = R(w) R0``, ``t = R(w) t0 + v``)."""
    Rw = from_rotvec(x[:3])
    return make_T(Rw @ T0[:3, :3], Rw @ T0[:3, 3] + x[3:6])


def fit_plane_ranges(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Plane ``n . p = d`` through LiDAR points ``(N, 3)`` (sensor frame), by least squares on range.

    A LiDAR's noise is along each ray; an SVD (total least squares) plane treats it as isotropic and tilts
    away from the viewing direction at oblique incidence (0.3-0.4 deg for a 1 m board at 3 cm noise). Here
    the residual is the range error itself: ``|p| - d / (n . u)``. The normal faces the sensor.
    """
    from scipy.optimize import least_squares

    c = points.mean(axis=0)
    n0 = np.linalg.svd(points - c, full_matrices=False)[2][2]
    n0 = -n0 if n0 @ c > 0 else n0
    r = np.linalg.norm(points, axis=1)
    u = points / r[:, None]

    def res(x):
        n = from_rotvec(np.array([x[0], x[1], 0.0])) @ n0
        return r - (x[2] / (u @ n))

    d0 = float(n0 @ c)
    sol = least_squares(res, np.array([0.0, 0.0, d0]), method="lm", x_scale=np.array([1e-3, 1e-3, 1e-2]))
    n = from_rotvec(np.array([sol.x[0], sol.x[1], 0.0])) @ n0
    return n, float(sol.x[2])


def solve_plane_pairs(
    pairs: list[tuple[Patch, Patch]], weights: np.ndarray | None = None, refine: bool = True
) -> tuple[np.ndarray, float]:
    """Closed-form ``T_tgt_src`` from matched planes, and the condition number of the target normals.

    With ``p_t = R p_s + t``: ``n_t = R n_s`` (Kabsch on normals) and ``n_t . t = d_t - d_s`` (least squares).
    """
    ns = np.array([s.normal for s, _ in pairs])
    nt = np.array([t.normal for _, t in pairs])
    ds = np.array([s.offset_m for s, _ in pairs])
    dt = np.array([t.offset_m for _, t in pairs])
    w = np.ones(len(pairs)) if weights is None else np.asarray(weights, float)
    H = (ns * w[:, None]).T @ nt
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ S @ U.T
    sw = np.sqrt(w)
    t, *_ = np.linalg.lstsq(nt * sw[:, None], (dt - ds) * sw, rcond=None)
    sv = np.linalg.svd(nt, compute_uv=False) if len(nt) >= 3 else np.array([1.0, 0.0])
    T = make_T(R, t)
    if refine and len(pairs) >= 3:
        T = _refine_plane_pairs(pairs, T, w)
    return T, float(sv[0] / max(sv[-1], 1e-12))


def _refine_plane_pairs(
    pairs, T0: np.ndarray, w: np.ndarray, sigma_n_rad: float = 0.005, sigma_d_m: float = 0.01
) -> np.ndarray:
    """Least squares on normal alignment and on each patch centroid's distance to the other sensor's plane.

    The closed form's translation uses plane offsets, whose error is the normal's error times the range
    (0.2 deg at 3 m is 1 cm); the distance of a centroid to the other plane only carries the normal's error
    times the in-plane distance between the two centroids.
    """
    from scipy.optimize import least_squares

    ns = np.array([a.normal for a, _ in pairs])
    nt = np.array([b.normal for _, b in pairs])
    cs = np.array([a.centroid for a, _ in pairs])
    ct = np.array([b.centroid for _, b in pairs])
    ds = np.array([a.offset_m for a, _ in pairs])
    dt = np.array([b.offset_m for _, b in pairs])
    sw = np.sqrt(w / w.mean())[:, None]

    def res(x):
        Rw = from_rotvec(x[:3])
        R = Rw @ T0[:3, :3]
        t = Rw @ T0[:3, 3] + x[3:]
        r_n = np.cross(ns @ R.T, nt) / sigma_n_rad
        r_t = (np.einsum("ij,ij->i", nt, cs @ R.T + t) - dt) / sigma_d_m
        r_s = (np.einsum("ij,ij->i", ns, (ct - t) @ R) - ds) / sigma_d_m
        return np.concatenate([(r_n * sw).ravel(), r_t * sw[:, 0], r_s * sw[:, 0]])

    x = least_squares(res, np.zeros(6), method="lm").x
    Rw = from_rotvec(x[:3])
    return make_T(Rw @ T0[:3, :3], Rw @ T0[:3, 3] + x[3:])


def range_planes_problem(points_a, points_b, T0_b_a, estimate_offsets):
    """Residuals and Jacobian of the joint range-residual problem of :func:`refine_planes_joint`.

    Parameters ``x``: left perturbation of ``T0_b_a`` (6), per patch a normal tilt (2) and offset change (1)
    about its plane fitted in frame ``a``, then optionally the two range offset corrections. Returns
    ``(res, jac, unpack, npar)``; ``unpack(x) -> (T, normals, offsets, |m|, range offsets)``.
    """
    K = len(points_a)
    Pa, Pb = np.concatenate(points_a), np.concatenate(points_b)
    ka = np.concatenate([np.full(len(p), k) for k, p in enumerate(points_a)])
    kb = np.concatenate([np.full(len(p), k) for k, p in enumerate(points_b)])
    ra, rb = np.linalg.norm(Pa, axis=1), np.linalg.norm(Pb, axis=1)
    ua, ub = Pa / ra[:, None], Pb / rb[:, None]
    planes = [fit_plane_ranges(p) for p in points_a]
    n0 = np.array([n for n, _ in planes])
    d0 = np.array([d for _, d in planes])
    e1 = np.cross(n0, np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n0, e1)
    Ma, M = len(Pa), len(Pa) + len(Pb)
    no = 2 if estimate_offsets else 0
    npar = 6 + 3 * K + no
    cols_k = 6 + 3 * np.arange(K)

    def unpack(x):
        T = apply_left_perturbation(x[:6], T0_b_a)
        q = x[6 : 6 + 3 * K].reshape(K, 3)
        m = n0 + q[:, :1] * e1 + q[:, 1:2] * e2
        nrm = np.linalg.norm(m, axis=1)
        off = x[6 + 3 * K : 6 + 3 * K + no] if estimate_offsets else np.zeros(2)
        return T, m / nrm[:, None], d0 + q[:, 2], nrm, off

    def res(x):
        T, n, d, _, off = unpack(x)
        ca = np.einsum("ij,ij->i", n[ka], ua)
        nb = n @ T[:3, :3].T
        db = d + nb @ T[:3, 3]
        cb = np.einsum("ij,ij->i", nb[kb], ub)
        return np.concatenate([ra - off[0] - d[ka] / ca, rb - off[1] - db[kb] / cb])

    def jac(x, ncols=None, sparse=False):
        T, n, d, nrm, _ = unpack(x)
        R, t = T[:3, :3], T[:3, 3]
        J = (
            _SparseRows(M, npar if ncols is None else ncols)
            if sparse
            else np.zeros((M, npar if ncols is None else ncols))
        )
        ia, ib = np.arange(Ma), Ma + np.arange(len(Pb))
        dn = [(e - np.einsum("ij,ij->i", e, n)[:, None] * n) / nrm[:, None] for e in (e1, e2)]
        ca = np.einsum("ij,ij->i", n[ka], ua)
        g_a = (d[ka] / ca**2)[:, None] * ua
        for j in range(2):
            J[ia, cols_k[ka] + j] = np.einsum("ij,ij->i", g_a, dn[j][ka])
        J[ia, cols_k[ka] + 2] = -1.0 / ca
        nb = n @ R.T
        db = d + nb @ t
        cb = np.einsum("ij,ij->i", nb[kb], ub)
        g_b = -(R.T @ t)[None, :] / cb[:, None] + (db[kb] / cb**2)[:, None] * (ub @ R)
        for j in range(2):
            J[ib, cols_k[kb] + j] = np.einsum("ij,ij->i", g_b, dn[j][kb])
        J[ib, cols_k[kb] + 2] = -1.0 / cb
        J[ib, :3] = (db[kb] / cb**2)[:, None] * np.cross(nb[kb], ub)
        J[ib, 3:6] = -nb[kb] / cb[:, None]
        if estimate_offsets:
            J[ia, 6 + 3 * K] = -1.0
            J[ib, 7 + 3 * K] = -1.0
        return J.tocsr() if sparse else J

    return res, jac, unpack, npar


class _SparseRows:
    """Collects ``J[rows, cols] = values`` assignments (as the dense Jacobian code makes them) into a sparse
    matrix: each row of the plane problem has at most 10 non-zeros (transform, its plane, its offset)."""

    def __init__(self, n_rows: int, n_cols: int) -> None:
        self.shape = (n_rows, n_cols)
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def __setitem__(self, key, value) -> None:
        rows, cols = key
        rows = np.asarray(rows)
        if isinstance(cols, slice):
            cols = np.arange(*cols.indices(self.shape[1]))
            rr = np.repeat(rows, len(cols))
            cc = np.tile(cols, len(rows))
            vv = np.broadcast_to(value, (len(rows), len(cols))).ravel()
        else:
            rr = rows
            cc = np.broadcast_to(np.asarray(cols), rows.shape)
            vv = np.broadcast_to(value, rows.shape)
        self.parts.append((rr.ravel(), np.asarray(cc).ravel(), np.asarray(vv, float).ravel()))

    def tocsr(self):
        from scipy.sparse import coo_matrix

        r, c, v = (np.concatenate(x) for x in zip(*self.parts, strict=True))
        return coo_matrix((v, (r, c)), shape=self.shape).tocsr()


def _irls_gauss_newton(res, jac_sparse, x0: np.ndarray, f_scale: float, iterations: int = 30) -> np.ndarray:
    """The soft-L1 minimum of ``res`` by iteratively reweighted Gauss-Newton on a sparse Jacobian.

    Same cost as scipy's ``least_squares(loss="soft_l1")`` (weights ``(1 + (r/f)^2)^-1/2`` are its
    ``rho'``), solved through the small dense normal equations ``J^T W J`` (a few hundred unknowns)
    instead of scipy's dense SVD of a 10^5-row Jacobian: ~20x faster on the lidar_camera scene problem.
    A small Levenberg damping keeps the first steps safe; the start is the board-plane solution.
    """
    x = np.array(x0, float)

    def cost(x_):
        r_ = res(x_)
        return float(np.sum(2.0 * f_scale**2 * (np.sqrt(1.0 + (r_ / f_scale) ** 2) - 1.0)))

    c = cost(x)
    lam = 1e-6
    for _ in range(iterations):
        r = res(x)
        w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
        J = jac_sparse(x)
        JW = J.multiply(w[:, None]).tocsr()
        H = (JW.T @ J).toarray()
        g = JW.T @ r
        while True:
            dx = -np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), g)
            c_new = cost(x + dx)
            if c_new <= c or lam > 1e6:
                break
            lam *= 10.0
        if c_new > c:
            break
        x, c, lam = x + dx, c_new, max(lam / 10.0, 1e-9)
        if np.abs(dx[:3]).max() < 1e-9 and np.abs(dx[3:6]).max() < 1e-8:
            break
    return x


def refine_planes_joint(
    points_a: list[np.ndarray],
    points_b: list[np.ndarray],
    T0_b_a: np.ndarray,
    sigma_m: float,
    estimate_offsets: bool = False,
    sparse: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``T_b_a``, one plane per patch and optionally both range offset corrections, jointly.

    The maximum-likelihood problem for range noise (each LiDAR's noise is along its own rays): the
    residual of every point is its range minus where its ray meets its patch's plane, the planes are
    unknowns (in frame ``a``). Point-to-plane ICP instead puts the noisy points in its Jacobian and takes
    the target normals from noisy neighbourhoods (errors in variables).
    With ``estimate_offsets`` each LiDAR's range offset correction (a measured range is ``true + o``;
    added to what was already removed from the points) is estimated too: the patches' planarity at
    different incidences separates it from the plane offsets. That assumes the patches are flat to well
    under the range noise (boxes, boards, paved ground).

    Parameters
    ----------
    points_a, points_b
        Per patch, its points ``(N, 3)`` in LiDAR ``a`` and ``b``.
    T0_b_a
        Starting transform (``p_b = T_b_a p_a``).
    sigma_m
        Range noise (robust loss scale).
    estimate_offsets
        Also estimate the two range offset corrections.
    sparse
        Solve on the sparse Jacobian (:func:`_irls_gauss_newton`; same cost, for 10^5 points and more).

    Returns
    -------
    T_b_a, covariance, offsets_m, offsets_sigma_m
        The transform, its 6x6 left-perturbation covariance ``s^2 (J^T J)^-1`` (marginal over the planes
        and offsets), the offset corrections of ``a`` and ``b`` (zeros when not estimated) and their 1-sigma.
    """
    from scipy.optimize import least_squares

    res, jac, unpack, npar = range_planes_problem(points_a, points_b, T0_b_a, estimate_offsets)
    f_scale = max(2.0 * sigma_m, 1e-4)
    if sparse:
        x = _irls_gauss_newton(res, lambda x_: jac(x_, sparse=True), np.zeros(npar), f_scale)
    else:
        x = least_squares(
            res, np.zeros(npar), jac=jac, loss="soft_l1", f_scale=f_scale, method="trf", x_scale="jac"
        ).x
    T, *_, off = unpack(x)
    J, r = jac(x, sparse=sparse), res(x)
    w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
    s2 = float(np.sum(w * r**2) / max(len(r) - npar, 1))
    H = (J.multiply(w[:, None]).T @ J).toarray() if sparse else (J * w[:, None]).T @ J
    C = np.linalg.pinv(H) * s2
    off_sig = np.sqrt(np.diag(C)[npar - 2 :]) if estimate_offsets else np.zeros(2)
    return T, C[:6, :6], np.asarray(off, float), off_sig
