"""Sensor models of the simulator: ray-cast camera images and spinning multi-beam LiDAR scans.

Both cast rays with open3d's RaycastingScene (a BVH over the triangle meshes), so images and scans
see exactly the same geometry as the ground truth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..geometry import transform_points
from ..rig import Lidar

LABEL_TERRAIN = 0
LABEL_BODY = 1
LABEL_BOARD = 2
LABEL_OBJECT = 3


def box_mesh(T_world_box: np.ndarray, center_m, half_extent_m) -> tuple[np.ndarray, np.ndarray]:
    """An oriented box as 8 vertices and 12 outward-facing triangles."""
    c = np.asarray(center_m, float)
    h = np.asarray(half_extent_m, float)
    s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    V = transform_points(T_world_box, c + s * h)
    F = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return V, F


class RayScene:
    """Triangle meshes with integer labels, cast against in batches."""

    def __init__(self) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.labels: dict[int, int] = {}

    def add(self, vertices: np.ndarray, triangles: np.ndarray, label: int) -> int:
        o3c = self._o3d.core
        gid = self.scene.add_triangles(
            o3c.Tensor(np.ascontiguousarray(vertices, np.float32)),
            o3c.Tensor(np.ascontiguousarray(triangles, np.uint32)),
        )
        self.labels[int(gid)] = label
        return int(gid)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Distances ``t`` (inf on a miss), unit normals and labels (-1 on a miss) of rays ``(N, 3)``."""
        o3c = self._o3d.core
        rays = np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(o3c.Tensor(rays), nthreads=0)
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        n = ans["primitive_normals"].numpy().astype(np.float64)
        lut = np.full(max(self.labels) + 2, -1, np.int64)
        for g, lab in self.labels.items():
            lut[g] = lab
        hit = np.isfinite(t)
        label = np.where(hit, lut[np.where(hit, gid, len(lut) - 1)], -1)
        return {"t": t, "normal": n, "label": label}


class CompositeScene:
    """Several RayScenes cast as one (nearest hit wins): a static terrain BVH is built once and
    only the moving excavator body is rebuilt per LiDAR revolution."""

    def __init__(self, *scenes: RayScene) -> None:
        self.scenes = scenes

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        hits = [s.cast(origins, dirs) for s in self.scenes]
        best = hits[0]
        for h in hits[1:]:
            closer = h["t"] < best["t"]
            best = {
                "t": np.where(closer, h["t"], best["t"]),
                "normal": np.where(closer[:, None], h["normal"], best["normal"]),
                "label": np.where(closer, h["label"], best["label"]),
            }
        return best


def lidar_ray_directions(lidar: Lidar) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions ``(beams*azimuth_samples, 3)`` in the LiDAR frame (z = spin axis) and each ray's ring."""
    el = np.radians(np.linspace(lidar.vertical_fov_deg[0], lidar.vertical_fov_deg[1], lidar.beams))
    az = np.linspace(0.0, 2 * np.pi, lidar.azimuth_samples, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    ring = np.repeat(np.arange(lidar.beams), lidar.azimuth_samples)
    return d, ring


def simulate_scan(
    scene: RayScene | CompositeScene,
    lidar: Lidar,
    T_world_lidar: np.ndarray,
    rng: np.random.Generator,
    dust_fraction: float = 0.0,
) -> dict[str, np.ndarray]:
    """One revolution of a spinning LiDAR: points in the LiDAR's own frame with range noise and offset.

    Returns columns ``x y z intensity ring label`` (label is ground truth: 0 terrain, 1 own body,
    2 board, 3 object, 4 dust). Dust and falling soil are returns at a random fraction of the true range.
    """
    d_l, ring = lidar_ray_directions(lidar)
    d_w = d_l @ T_world_lidar[:3, :3].T
    hit = scene.cast(T_world_lidar[:3, 3][None, :], d_w)
    t = hit["t"]
    label = hit["label"].copy()
    ok = np.isfinite(t) & (t < lidar.max_range_m) & (t > 0.3)
    dust = rng.random(t.size) < dust_fraction
    t_dust = rng.uniform(0.8, 1.0, t.size) * np.where(
        ok, t * rng.uniform(0.3, 0.95, t.size), rng.uniform(2.0, 15.0, t.size)
    )
    r = np.where(dust, t_dust, t) + rng.normal(0.0, lidar.range_sigma_m, t.size) + lidar.range_offset_m
    keep = ok | dust
    label = np.where(dust, 4, label)
    cos_inc = np.abs(np.einsum("ij,ij->i", hit["normal"], d_w))
    intensity = np.where(dust, 5.0, 40.0 + 60.0 * cos_inc) + rng.normal(0, 2.0, t.size)
    p = d_l[keep] * r[keep, None]
    return {
        "x": p[:, 0],
        "y": p[:, 1],
        "z": p[:, 2],
        "intensity": intensity[keep],
        "ring": ring[keep].astype(np.float64),
        "label": label[keep].astype(np.float64),
    }


@dataclass
class CameraRenderer:
    """Renders one camera: its per-pixel rays (lens distortion included) are computed once."""

    camera: Camera

    def __post_init__(self) -> None:
        self.rays_cam = self.camera.pixel_rays().reshape(-1, 3)

    def render(
        self,
        scene: RayScene,
        T_world_cam: np.ndarray,
        albedo: Callable[[np.ndarray, np.ndarray], np.ndarray],
        sun_dir_world: np.ndarray,
        rng: np.random.Generator,
        gain: float = 1.0,
        noise_dn: float = 2.0,
        blur_px: float = 0.6,
        motion_blur_px: int = 0,
    ) -> np.ndarray:
        """An 8-bit grey image: albedo (points ``(N, 3)``, labels) x Lambertian shading, optics blur, noise."""
        d_w = self.rays_cam @ T_world_cam[:3, :3].T
        o = T_world_cam[:3, 3]
        hit = scene.cast(o[None, :], d_w)
        t = hit["t"]
        ok = np.isfinite(t)
        p = o + d_w * np.where(ok, t, 0.0)[:, None]
        a = np.where(ok, albedo(p, hit["label"]), 0.0)
        n = hit["normal"]
        shade = 0.35 + 0.65 * np.clip(n @ sun_dir_world, 0.0, 1.0)
        img = np.where(ok, 255.0 * gain * a * shade, 180.0)  # misses see a bright overcast sky
        img = img.reshape(self.camera.height, self.camera.width).astype(np.float32)
        if motion_blur_px > 1:
            k = np.full((1, motion_blur_px), 1.0 / motion_blur_px, np.float32)
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        img = img + rng.normal(0.0, noise_dn, img.shape).astype(np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)
