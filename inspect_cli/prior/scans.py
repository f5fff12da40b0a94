"""The scans of a scans.csv: their poses, the bucket's cutting edge, and one scan's points ready to fuse."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import invert
from ..kinematics import T_vehicle_sensor, joints_from_readings, link_poses
from ..rig import V1_SWEEP_LIDARS, Rig
from .body import body_mask_3xn
from .config import PriorConfig

SENSORS = V1_SWEEP_LIDARS
"""The LiDARs of a version-1 rig (a scans.csv may name any of its rig's LiDARs)."""


@dataclass(frozen=True)
class ScanPlan:
    """Per-row poses of a scans.csv, computed once with the vectorised kinematics."""

    T_map_sensor: np.ndarray
    """``(S, 4, 4)``: each scan's sensor in the map frame."""
    T_link_sensor: dict
    """Link frame (``cabin``, ``boom``, ...) -> ``(S, 4, 4)``: each scan's sensor in that link's frame."""
    tip_m: np.ndarray
    """``(M, 3)`` samples of the bucket's cutting edge in the map frame."""
    tip_t_s: np.ndarray
    """``(M,)`` times of ``tip_m``."""


def plan_scans(rig: Rig, table, T_map_vehicle: np.ndarray, cell_m: float) -> ScanPlan:
    """Poses of every row of a scans.csv (``read_scans`` table) and the bucket's path, ``cell_m`` apart at most."""
    sensors = np.array(table["sensor"])
    j = joints_from_readings(
        rig, table["swing_deg"], table["boom_deg"], table["stick_deg"], table["bucket_deg"]
    )
    links = link_poses(rig, j)
    S = len(sensors)
    T_v_s = np.zeros((S, 4, 4))
    for name in rig.lidars:
        sel = sensors == name
        if sel.any():
            T_v_s[sel] = T_vehicle_sensor(rig, j, name)[sel]
    frames = sorted({b.frame for b in rig.arm.body_boxes})
    # One stacked (S, 4, 4) product per link (bit-identical to the per-scan products, 30x faster).
    T_link_sensor = {fr: invert(links[fr]) @ T_v_s for fr in frames}
    tip_m, tip_t = _cutting_edge(
        rig, links["bucket"], np.asarray(table["timestamp_s"], float), T_map_vehicle, cell_m
    )
    return ScanPlan(T_map_vehicle @ T_v_s, T_link_sensor, tip_m, tip_t)


def _cutting_edge(
    rig: Rig, T_v_bucket: np.ndarray, t_s: np.ndarray, T_map_vehicle: np.ndarray, cell_m: float
):
    """Samples ``(M, 3)`` of the bucket's cutting edge along its path, spaced at most half a cell, and their times."""
    order = np.argsort(t_s, kind="stable")
    t_s, T = t_s[order], T_v_bucket[order]
    keep = np.r_[True, np.diff(t_s) > 0]
    t_s, T = t_s[keep], T[keep]
    tip = T[:, :3, 3] + T[:, :3, 0] * rig.arm.bucket_length_m
    axis = T[:, :3, 1]  # the bucket's joint axis: the cutting edge runs along it
    half_w = max((b.half_extent_m[1] for b in rig.arm.body_boxes if b.frame == "bucket"), default=0.0)
    # Densify each segment between consecutive readings (not across gaps over 1 s: no sweep is known there).
    seg = np.linalg.norm(np.diff(tip, axis=0), axis=1) if len(tip) > 1 else np.zeros(0)
    nsub = (
        np.where(np.diff(t_s) <= 1.0, np.ceil(seg / (0.5 * cell_m)).astype(np.int64), 0) + 1
        if len(tip) > 1
        else np.zeros(0, np.int64)
    )
    i0 = np.repeat(np.arange(len(seg)), nsub)
    a = (np.arange(nsub.sum()) - np.repeat(np.cumsum(nsub) - nsub, nsub)) / np.repeat(nsub, nsub)
    if len(tip):
        i0 = np.r_[i0, len(tip) - 1]
        a = np.r_[a, 0.0]
        i1 = np.minimum(i0 + 1, len(tip) - 1)
        path = tip[i0] * (1 - a)[:, None] + tip[i1] * a[:, None]
        ax = axis[i0]
        tt = t_s[i0] * (1 - a) + t_s[i1] * a
    else:
        return np.zeros((0, 3)), np.zeros(0)
    offs = (
        np.linspace(-half_w, half_w, max(1, int(np.ceil(2 * half_w / (0.5 * cell_m))) + 1))
        if half_w > 0
        else np.zeros(1)
    )
    pts = (path[:, None, :] + ax[:, None, :] * offs[None, :, None]).reshape(-1, 3)
    pts = pts @ T_map_vehicle[:3, :3].T + T_map_vehicle[:3, 3]
    return pts, np.repeat(tt, len(offs))


def prepare_scan(
    cols: dict, T_map_sensor: np.ndarray, T_link_sensor: dict, rig: Rig, offset_m: float, config: PriorConfig
) -> tuple[np.ndarray, dict]:
    """Points ``(3, N)`` of one scan in the map frame with NaNs, short returns and body points removed.

    Coordinates are rows (``(3, N)``) so that every later pass runs over contiguous memory.
    """
    xyz = np.stack([cols["x"], cols["y"], cols["z"]])
    r2 = np.einsum("in,in->n", xyz, xyz)
    ok = r2 >= config.min_range_m**2  # False for NaN too
    n_bad = int(ok.size - np.count_nonzero(ok))
    if n_bad:
        xyz, r2 = xyz[:, ok], r2[ok]
    if offset_m:
        # The sensor adds range_offset_m to every range: take it back off along the ray.
        r = np.sqrt(r2)
        scale = (r - offset_m) / r
        xyz *= scale
        r2 *= scale * scale
    body = body_mask_3xn(xyz, T_link_sensor, rig, config.body_margin_m, r2)
    n_body = int(np.count_nonzero(body))
    if n_body:
        xyz = xyz[:, ~body]
    p = T_map_sensor[:3, :3] @ xyz
    p += T_map_sensor[:3, 3:4]
    return p, {"nan": n_bad, "body": n_body}
