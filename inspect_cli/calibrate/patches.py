"""Planar patches of LiDAR scans: per scan (extraction, association across two scans), and the patches a
static scene shows both LiDARs, with the transform (and range offsets) they give.

Per scan: iterated RANSAC (open3d ``segment_plane``), each plane's inliers split into connected patches
(DBSCAN), 1D clusters (a single ring) and planes through the sensor dropped. Shared scene: the same on
the two scans merged through the current transform, each scan keeping its own points on a patch by
their range error. :func:`refine_scene_planes` solves the transform from the shared patches with
:func:`~inspect_cli.calibrate.planes.refine_planes_joint`.
"""

from __future__ import annotations

import numpy as np

from .l2l_config import L2LConfig
from .planes import Patch, fit_plane_ranges, point_cloud, refine_planes_joint


def extract_patches(points: np.ndarray, cfg: L2LConfig, sigma_m: float) -> list[Patch]:
    """Planes of a scan ``(N, 3)`` (sensor frame), one per RANSAC plane, largest first.

    A RANSAC plane's inliers are split into connected clusters (DBSCAN); clusters that are 1D (a single
    scan ring lies on a cone that is nearly a plane through the sensor) or small are dropped, the rest
    refitted together by SVD. Planes through the sensor (seen edge-on) are dropped too.
    """
    pc = point_cloud(points).voxel_down_sample(cfg.voxel_m)
    rest = np.asarray(pc.points)
    out: list[Patch] = []
    tol = max(2.5 * sigma_m, 0.5 * cfg.voxel_m)
    for _ in range(cfg.max_planes):
        if len(rest) < cfg.min_plane_points:
            break
        plane, inl = point_cloud(rest).segment_plane(tol, 3, 500)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < cfg.min_plane_points:
            break
        pts = rest[inl]
        rest = np.delete(rest, inl, axis=0)
        # Ring spacing grows with range: half a metre still separates the faces of different objects.
        labels = np.asarray(point_cloud(pts).cluster_dbscan(eps=max(4 * cfg.voxel_m, 0.5), min_points=5))
        keep = []
        for lab in np.unique(labels[labels >= 0]):
            q = pts[labels == lab]
            if len(q) < max(10, cfg.min_plane_points // 3):
                continue
            sv = np.linalg.svd(q - q.mean(axis=0), compute_uv=False) / np.sqrt(len(q))
            if sv[1] > 0.06:
                keep.append(q)
        if not keep:
            continue
        q = np.concatenate(keep)
        if len(q) < cfg.min_plane_points:
            continue
        c = q.mean(axis=0)
        sv = np.linalg.svd(q - c, compute_uv=False)
        nrm, off = fit_plane_ranges(q)
        if abs(off) < 0.2:
            continue
        out.append(Patch(nrm, off, c, len(q), float(2 * sv[1] / np.sqrt(len(q)))))
    return sorted(out, key=lambda p: -p.n_points)


def match_patches(
    src: list[Patch], tgt: list[Patch], T_tgt_src: np.ndarray, cfg: L2LConfig
) -> list[tuple[Patch, Patch]]:
    """Pairs (source patch, target patch) agreeing under ``T_tgt_src``; each patch used once."""
    pairs = []
    used = set()
    R, t = T_tgt_src[:3, :3], T_tgt_src[:3, 3]
    for s in src:
        n = R @ s.normal
        c = R @ s.centroid + t
        best, best_cost = None, np.inf
        for j, q in enumerate(tgt):
            if j in used:
                continue
            ang = np.degrees(np.arccos(np.clip(abs(n @ q.normal), -1, 1)))
            dist = abs(q.normal @ c - q.offset_m)
            # Large planes (the ground) are seen in different places by the two sensors: no overlap test.
            big = min(s.extent_m, q.extent_m) > 1.5
            near = big or np.linalg.norm(c - q.centroid) < max(s.extent_m, q.extent_m) + 1.0
            if ang < cfg.match_angle_deg and dist < cfg.match_distance_m and near:
                cost = ang / cfg.match_angle_deg + dist / cfg.match_distance_m
                if cost < best_cost:
                    best, best_cost = j, cost
        if best is not None:
            used.add(best)
            q = tgt[best]
            # Both normals face their own sensor; flip the source's if the two sensors see opposite sides.
            if (R @ s.normal) @ q.normal < 0:
                s = Patch(-s.normal, -s.offset_m, s.centroid, s.n_points, s.extent_m)
            pairs.append((s, q))
    return pairs


def scene_plane_points(
    P_src: np.ndarray, P_tgt: np.ndarray, T_tgt_src: np.ndarray, cfg: L2LConfig, sigma_m: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Planar patches both scans see, with each scan's own points on them.

    Both scans (``(N, 3)`` each, in their own frames, range offsets removed) are merged in the target
    frame through ``T_tgt_src`` and voxelised; iterated RANSAC planes on the voxels, each split into
    connected 2D clusters (DBSCAN), define the patches. Every raw point inherits its voxel's patch, then
    keeps it only if its range error against the patch plane (fitted to that scan's points alone) is
    within 3.5 sigma. Rays meeting a patch at more than ``max_incidence_deg`` are dropped: there the range
    changes by metres for a milliradian of plane tilt, so any non-planarity of the surface (real ground)
    would dominate. Returns per patch (source points in the source frame, target points in the target
    frame), patches seen by only one scan left out.
    """

    Q = P_src @ T_tgt_src[:3, :3].T + T_tgt_src[:3, 3]
    U = np.concatenate([Q, P_tgt])
    key = np.floor(U / cfg.voxel_m).astype(np.int64)
    kv, vox, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    vox = vox.ravel()
    V = np.stack([np.bincount(vox, U[:, k]) for k in range(3)], axis=1) / cnt[:, None]
    label = np.full(len(V), -1)
    free = np.arange(len(V))
    tol = max(2.5 * sigma_m, 0.5 * cfg.voxel_m)
    n_lab = 0
    for _ in range(cfg.scene_max_planes):
        if len(free) < cfg.min_plane_points:
            break
        _, inl = point_cloud(V[free]).segment_plane(tol, 3, 500)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < cfg.min_plane_points:
            break
        idx = free[inl]
        free = np.delete(free, inl)
        lab = np.asarray(point_cloud(V[idx]).cluster_dbscan(eps=max(4 * cfg.voxel_m, 0.5), min_points=5))
        for k in np.unique(lab[lab >= 0]):
            m = idx[lab == k]
            if len(m) < cfg.min_plane_points:
                continue
            sv = np.linalg.svd(V[m] - V[m].mean(axis=0), compute_uv=False) / np.sqrt(len(m))
            if sv[1] > 0.06:  # 2D, not a single ring
                label[m] = n_lab
                n_lab += 1
    if n_lab == 0:
        return []
    # Every patch's plane from the merged voxels (target frame).
    NT = np.zeros((n_lab, 3))
    DT = np.zeros(n_lab)
    for k in range(n_lab):
        m = label == k
        c = V[m].mean(axis=0)
        NT[k] = np.linalg.svd(V[m] - c, full_matrices=False)[2][2]
        DT[k] = NT[k] @ c
    # A point near the plane of another patch in its neighbourhood is ambiguous (the foot of a box face
    # on the ground, the edge between two faces): a voxel there mixes the two surfaces, and its points
    # would be outliers of the patch it was given to. Such points are dropped. Patches of one surface
    # (the ground split into clusters) do not count as others.
    cosang = NT @ NT.T
    same = (np.abs(cosang) > np.cos(np.radians(10.0))) & (np.abs(DT[:, None] - np.sign(cosang) * DT) < 0.2)
    base = kv.min(axis=0) - 1
    dims = kv.max(axis=0) - base + 2
    code = ((kv - base) * np.array([dims[1] * dims[2], dims[2], 1])).sum(axis=1)
    order = np.argsort(code)
    amb = np.zeros(len(V), bool)
    thr = 2.0 * sigma_m + 0.5 * cfg.voxel_m
    own = np.maximum(label, 0)
    for off in np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), axis=-1).reshape(-1, 3):
        c2 = ((kv + off - base) * np.array([dims[1] * dims[2], dims[2], 1])).sum(axis=1)
        pos = np.clip(np.searchsorted(code, c2, sorter=order), 0, len(code) - 1)
        nb = np.where(code[order[pos]] == c2, label[order[pos]], -1)
        other = (nb >= 0) & (label >= 0) & ~same[own, np.maximum(nb, 0)]
        amb |= other & (np.abs(np.einsum("ij,ij->i", V, NT[np.maximum(nb, 0)]) - DT[np.maximum(nb, 0)]) < thr)
    lab_pt = np.where(amb[vox], -1, label[vox])
    lab_s, lab_t = lab_pt[: len(Q)], lab_pt[len(Q) :]
    cos_min = np.cos(np.radians(cfg.max_incidence_deg))
    R, t = T_tgt_src[:3, :3], T_tgt_src[:3, 3]
    out = []
    rng = np.random.default_rng(0)
    for k in range(n_lab):
        # Each scan keeps its points whose range error against the patch's plane is small, then against
        # its own refit (as l2c's board points). A RANSAC slab through a box's corner holds voxels of two
        # faces; their points fail this test except along the edge, and the 2D test below drops such a strip.
        sides = []
        for P, lab_k, n, d in ((P_src, lab_s, R.T @ NT[k], DT[k] - NT[k] @ t), (P_tgt, lab_t, NT[k], DT[k])):
            p = P[lab_k == k]
            r = np.linalg.norm(p, axis=1)
            cu = p @ n / np.maximum(r, 1e-9)
            with np.errstate(divide="ignore", invalid="ignore"):
                keep = (np.abs(cu) > cos_min) & (np.abs(r - d / cu) < 3.5 * sigma_m + cfg.scene_band_m)
            p = p[keep]
            for _ in range(2):
                if len(p) < cfg.scene_min_points:
                    break
                n, d = fit_plane_ranges(p)
                r = np.linalg.norm(p, axis=1)
                p = p[np.abs(r - d / (p @ n / r)) < 3.5 * sigma_m]
            if len(p) < cfg.scene_min_points:
                break
            sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(len(p))
            if sv[1] < 0.06:
                break
            if len(p) > cfg.scene_max_points:  # bounded work per patch; the ground has ~10^5 points
                p = p[rng.choice(len(p), cfg.scene_max_points, replace=False)]
            sides.append(p)
        if len(sides) == 2:
            out.append((sides[0], sides[1]))
    return out


def refine_scene_planes(
    P_src: np.ndarray,
    P_tgt: np.ndarray,
    T0: np.ndarray,
    cfg: L2LConfig,
    sigma_m: float,
    estimate_offsets: bool = False,
) -> tuple[np.ndarray, np.ndarray, int, float, np.ndarray, np.ndarray] | None:
    """``T_tgt_src`` from the shared scene's planar patches (:func:`scene_plane_points`, :func:`refine_planes_joint`).

    Returns (T, 6x6 covariance, patches, condition number of the patch normals, offset corrections of
    source and target, their 1-sigma), or None when fewer than 3 patches are shared or their normals do
    not span 3D (condition number above ``max_condition``).
    """
    T = T0
    off = np.zeros(2)
    for _ in range(2):  # re-segment with the refined transform
        Ps = P_src * (1.0 - off[0] / np.linalg.norm(P_src, axis=1, keepdims=True))
        Pt = P_tgt * (1.0 - off[1] / np.linalg.norm(P_tgt, axis=1, keepdims=True))
        pats = scene_plane_points(Ps, Pt, T, cfg, sigma_m)
        if len(pats) < 3:
            return None
        normals = np.array([fit_plane_ranges(b)[0] for _, b in pats])
        # Each normal weighted by its patch's support, so that a few small faces do not fake a spread;
        # capped, so that the ground's ~10^4 points do not hide a well-supported face either.
        w = np.sqrt([min(len(a), len(b), 1000) for a, b in pats])
        sv = np.linalg.svd(normals * (w / w.max())[:, None], compute_uv=False)
        cond = float(sv[0] / max(sv[-1], 1e-12))
        if cond > cfg.max_condition:
            return None
        T, cov, d_off, off_sig = refine_planes_joint(
            [a for a, _ in pats], [b for _, b in pats], T, sigma_m, estimate_offsets, sparse=True
        )
        off = off + d_off
    return T, cov, len(pats), cond, off, off_sig
