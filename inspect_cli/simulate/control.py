"""truth/control.csv: the control points a site engineer would measure with a rover (issue 19).

Twenty points on the true as-built surface, in the part of the ROI that both cameras of the sweep see
in at least 7 % of its frames (10 of 140), shrunk by 0.5 m all round: where a site engineer would set a rover, inside the
worked area and off the ragged edge of what the cameras saw. Measured on seed 0's standard sites with
the true rig's survey: with the left camera's four views and no inset, 9 of smooth-slope's 20 points
fell outside the survey's DEM (the farthest-apart first rows most); with this mask 20, 20, 18 and 20 of
the 20 (smooth-slope, crater-slope, uneven-slope, flat) are inside. In farthest-point order: the first
is the kept point farthest from their centroid, each next one the farthest from those before, so that
the first 3, 5, ... points are spread as well as that many can be. Each point is a cell of a 0.25 m
lattice with a uniform jitter of +-0.1 m; its height is the true surface's plus 1 cm Gaussian noise
(horizontal position exact). All draws come from their own generator, ``default_rng([seed, CONTROL_STREAM])``, so
the control points change no other draw of the site. In site coordinates when the site has a CRS.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy import ndimage

from ..io.atomic import atomic_path
from ..io.dem import Grid
from ..site_frame import apply

CONTROL_STREAM = 19
"""Second word of the control points' seed: ``default_rng([seed, CONTROL_STREAM])``."""
POINTS = 20
SIGMA_M = 0.01
"""1-sigma of the simulated rover's heights, metres (written as each point's ``sigma``)."""
LATTICE_M = 0.25
MIN_VIEWS, MIN_VIEW_FRACTION = 4, 0.07
"""Both cameras (a stereo survey needs both) must see a point in this fraction of the sweep's frames, and
in at least ``MIN_VIEWS``: 10 of the standard preset's 140, 4 of the tiny one's 12."""
MASK_CELL_M = 0.1
INSET_M = 0.5
"""How far inside the seen area a point must be."""


def seen_by(camera, T_vehicle_cam: np.ndarray, p: np.ndarray, margin_px: float = 10.0) -> np.ndarray:
    """(N,) how many of the poses ``T_vehicle_cam`` (F, 4, 4) see each vehicle-frame point ``p`` (N, 3)."""
    T_cv = np.linalg.inv(T_vehicle_cam)
    pc = np.einsum("fij,nj->fni", T_cv[:, :3, :3], p) + T_cv[:, None, :3, 3]
    uv, front = camera.project(pc.reshape(-1, 3))
    uv = uv.reshape(len(T_cv), len(p), 2)
    front = front.reshape(len(T_cv), len(p))
    inside = (
        front
        & (uv[..., 0] >= margin_px)
        & (uv[..., 0] <= camera.width - margin_px)
        & (uv[..., 1] >= margin_px)
        & (uv[..., 1] <= camera.height - margin_px)
    )
    return inside.sum(axis=0)


def farthest_order(xy: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` of the points ``xy`` (N, 2) in farthest-point order (start: the farthest from the centroid)."""
    first = int(np.argmax(np.sum((xy - xy.mean(0)) ** 2, axis=1)))
    order = [first]
    d = np.sum((xy - xy[first]) ** 2, axis=1)
    for _ in range(min(k, len(xy)) - 1):  # k steps of one vectorised distance update each
        nxt = int(np.argmax(d))
        order.append(nxt)
        d = np.minimum(d, np.sum((xy - xy[nxt]) ** 2, axis=1))
    return np.array(order)


def _lattice(roi: tuple[float, float, float, float], step_m: float):
    """Cell centres ``step_m`` apart over ``roi`` (x0, x1, y0, y1): their x and y, and the (ny, nx) grids."""
    x0, x1, y0, y1 = roi
    gx = np.arange(x0 + step_m / 2, x1, step_m)
    gy = np.arange(y0 + step_m / 2, y1, step_m)
    X, Y = np.meshgrid(gx, gy)
    return gx, gy, X, Y


def seen_mask(
    terrain_grid: Grid,
    asbuilt_m: np.ndarray,
    roi: tuple[float, float, float, float],
    cameras: tuple,
    T_vehicle_cams: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ny, nx) bool: the ROI cells (``MASK_CELL_M``) that every camera sees in enough frames, inset
    by ``INSET_M``; and the cells' x and y centres."""
    gx, gy, X, Y = _lattice(roi, MASK_CELL_M)
    z = terrain_grid.sample(asbuilt_m, X.ravel(), Y.ravel())
    ok = np.isfinite(z)
    p = np.c_[X.ravel(), Y.ravel(), np.where(ok, z, 0.0)]
    views = np.min([seen_by(c, T, p) for c, T in zip(cameras, T_vehicle_cams, strict=True)], axis=0)
    need = max(MIN_VIEWS, round(MIN_VIEW_FRACTION * len(T_vehicle_cams[0])))
    mask = ((views >= need) & ok).reshape(X.shape)
    r = int(round(INSET_M / MASK_CELL_M))
    disk = np.hypot(*np.mgrid[-r : r + 1, -r : r + 1]) <= r
    return ndimage.binary_erosion(mask, structure=disk), gx, gy


def control_points(
    terrain_grid: Grid,
    asbuilt_m: np.ndarray,
    roi: tuple[float, float, float, float],
    cameras: tuple,
    T_vehicle_cams: tuple[np.ndarray, ...],
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(20, 3) vehicle-frame control points with the rover's noise, and (20, 3) the same without it.

    ``cameras`` and ``T_vehicle_cams`` ((F, 4, 4) each): the stereo pair and its poses over the sweep."""
    rng = np.random.default_rng([seed, CONTROL_STREAM])
    _, _, X, Y = _lattice(roi, LATTICE_M)
    xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.1, 0.1, (X.size, 2))
    z = terrain_grid.sample(asbuilt_m, xy[:, 0], xy[:, 1])
    p = np.c_[xy, z]
    p = p[np.isfinite(z)]
    mask, mx, my = seen_mask(terrain_grid, asbuilt_m, roi, cameras, T_vehicle_cams)
    i = np.clip(np.round((p[:, 1] - my[0]) / MASK_CELL_M).astype(int), 0, len(my) - 1)
    j = np.clip(np.round((p[:, 0] - mx[0]) / MASK_CELL_M).astype(int), 0, len(mx) - 1)
    inside = mask[i, j]
    # A sweep too small for 20 points inside the mask (not one of the presets) keeps the whole ROI.
    cand = p[inside] if inside.sum() >= POINTS else p
    true = cand[farthest_order(cand[:, :2], POINTS)]
    noisy = true.copy()
    noisy[:, 2] += rng.normal(0.0, SIGMA_M, len(true))
    return noisy, true


def write_control(path: Path, p_vehicle_m: np.ndarray, M_site_vehicle: np.ndarray | None) -> Path:
    """truth/control.csv (name, x, y, z, sigma): site coordinates when ``M_site_vehicle`` is given, 0.1 mm decimals.

    The noise is added in the vehicle frame, along its z: with a tilted placement that is within
    cos(tilt) of the site's vertical."""
    p = p_vehicle_m if M_site_vehicle is None else apply(M_site_vehicle, p_vehicle_m)
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["name", "x", "y", "z", "sigma"])
            for i, (x, y, z) in enumerate(p.tolist()):
                w.writerow([f"CP{i + 1:02d}", f"{x:.4f}", f"{y:.4f}", f"{z:.4f}", f"{SIGMA_M:g}"])
    return path
