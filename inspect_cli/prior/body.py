"""The excavator's own body: which LiDAR returns fall inside its boxes (``rig.arm.body_boxes``)."""

from __future__ import annotations

import numpy as np

from ..rig import Rig


def body_mask(
    p_sensor_m: np.ndarray, T_link_sensor: dict[str, np.ndarray], rig: Rig, margin_m: float = 0.0
) -> np.ndarray:
    """True for points ``(N, 3)`` (sensor frame) inside any of ``rig.arm.body_boxes`` grown by ``margin_m``.

    ``T_link_sensor`` maps the sensor frame into each link frame (``cabin``, ``boom``, ...) at this scan.
    """
    return body_mask_3xn(np.asarray(p_sensor_m, float).T, T_link_sensor, rig, margin_m)


def body_mask_3xn(
    xyz: np.ndarray,
    T_link_sensor: dict[str, np.ndarray],
    rig: Rig,
    margin_m: float = 0.0,
    r2: np.ndarray | None = None,
) -> np.ndarray:
    """``body_mask`` for points as rows ``(3, N)``; ``r2`` their squared ranges when already known.

    Two stages: a bounding-sphere test of every box, ``|p - c|^2 <= R^2`` written as
    ``p.c >= (|p|^2 + |c|^2 - R^2) / 2`` (one ``(B, 3) @ (3, N)`` product on the ranges we already
    have), then the exact box test on the few candidates it leaves (points on or near the body).
    """
    boxes = rig.arm.body_boxes
    n = xyz.shape[1]
    if not boxes or n == 0:
        return np.zeros(n, bool)
    R = np.concatenate([T_link_sensor[b.frame][:3, :3] for b in boxes], axis=0)  # (3B, 3)
    t = np.concatenate([T_link_sensor[b.frame][:3, 3] - np.asarray(b.center_m, float) for b in boxes])
    h = np.concatenate([np.asarray(b.half_extent_m, float) for b in boxes]) + margin_m
    B = len(boxes)
    # Box centres in the sensor frame: q = R p + t = 0  <=>  p = -R^T t (per box).
    Rb = R.reshape(B, 3, 3)
    c = -np.einsum("bji,bj->bi", Rb, t.reshape(B, 3))
    rad2 = (h.reshape(B, 3) ** 2).sum(axis=1)
    if r2 is None:
        r2 = np.einsum("in,in->n", xyz, xyz)
    dots = c @ xyz  # (B, N)
    dots -= 0.5 * r2
    near = (dots >= (0.5 * ((c**2).sum(axis=1) - rad2))[:, None]).any(axis=0)
    cand = np.flatnonzero(near)
    out = np.zeros(n, bool)
    if cand.size:
        pc = xyz[:, cand]
        hit = np.zeros(cand.size, bool)
        # One (3, 3) product per box (B is 4): a single (3B, 3) product is ten times slower here, as it
        # takes OpenBLAS's threaded path, which stalls when the cores are busy.
        for b in range(B):
            q = Rb[b] @ pc
            q += t[3 * b : 3 * b + 3, None]
            np.abs(q, out=q)
            hit |= (q <= h[3 * b : 3 * b + 3, None]).all(axis=0)
        out[cand] = hit
    return out
