"""Synthesis of the calibration captures of a simulated site (what `inspect calibrate` reads).

Writes, under ``root/calibration/``:

- ``board.yaml``: the board used (pattern + backing board, see docs/calibration.md);
- ``stereo/<ref>/NNNNNN.png``, ``stereo/<other>/NNNNNN.png``: checkerboard pairs of the rig's stereo pair
  (``left``, ``right`` for the standard rig) at varied distances, positions and tilts;
- ``lidar_camera/`` (a rig with a LiDAR): board poses seen at one instant by both cameras and every LiDAR,
  with ``poses.csv`` (columns ``pose, timestamp_s, swing_deg, boom_deg, stick_deg, bucket_deg,
  image_<ref>, image_<other>, scan_<lidar>...``, e.g. ``image_left, image_right, scan_lidar_boom,
  scan_lidar_cabin``; paths relative to the CSV's folder; joint columns are the encoder / IMU readings),
  images in ``<ref>/``, ``<other>/`` and PCD scans (``x y z intensity ring``, each in its LiDAR's own frame)
  in ``lidar/``;
- ``boom_sweep/`` (a rig with a LiDAR on the boom and one on the cabin): the boom raised in steps through
  40 degrees while both LiDARs scan a static scene (ground, boxes, the board on a stand, the site's
  structures), with ``sweep.csv`` (``step, timestamp_s, swing_deg, boom_deg, stick_deg, bucket_deg,
  scan_<boom lidar>, scan_<cabin lidar>``) and PCDs in ``lidar/``.

Every name follows the rig's sensors; a capture the rig's sensors cannot make is not written (the
stereo-only rig has only ``stereo/``).

and under ``root/truth/``: ``calibration_boards.csv`` (the true ``T_vehicle_board`` of every lidar_camera
pose), ``calibration_sweep.csv`` (true boom angle of every sweep step) and ``calibration_boom.csv``.

Both captures are taken at a site with vertical structure, as a real calibration site has it
(:data:`SITE_STRUCTURES`: a building wall ahead, a container and a box with faces turned 35 and -30 degrees),
which both LiDARs see beyond the board poses: the ground alone fixes only the tilt and height of the
LiDAR-to-LiDAR transform, these faces fix its yaw and horizontal translation. Board poses keep
:data:`STRUCTURE_CLEARANCE_M` from them and are not hidden by them from any sensor.

Images are rendered analytically: each pixel's ray (``Camera.pixel_rays()``, lens distortion included) is
intersected with the board plane and the ground plane (and cast against the structures), on a 3x3
sub-pixel grid (the camera at 3x resolution) averaged down for anti-aliasing, then blurred slightly and
given sensor noise. LiDAR scans
are ray cast by :func:`inspect_cli.simulate.sensors.simulate_scan` (range noise and range offset of the
rig's Lidar spec). During calibration the machine does not swing (swing 0: cabin = vehicle frame).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..calibrate.board import Board, save_board
from ..camera import Camera
from ..geometry import invert, make_T, rot_axis_angle, transform_points
from ..io.pcd import write_pcd
from ..io.tables import write_table
from ..kinematics import Joints, T_vehicle_sensor
from ..rig import Rig
from .poses import POSE_COLUMNS, pose_row
from .sensors import LABEL_BOARD, LABEL_OBJECT, LABEL_TERRAIN, RayScene, box_mesh, simulate_scan

log = logging.getLogger(__name__)

CALIBRATION_BOOM_DEG = 30.0
"""True boom angle held during the stereo and lidar_camera captures: the cameras look 45 degrees down."""
SWEEP_BOOM_DEG = (5.0, 45.0)
"""True boom angles at the two ends of the boom sweep."""
BOOM_IMU_SIGMA_DEG = 0.1

SITE_STRUCTURES = (
    # (centre xyz, half extents, yaw deg) in the vehicle frame: oriented boxes standing on the ground.
    # A building wall across the site 13.5 m ahead (10.5 m from the boom LiDAR), turned 6 degrees: out of
    # the cameras' view, in both LiDARs' (the boom LiDAR scans a vertical fan 45 degrees wide).
    ((13.5, 0.0, 1.75), (0.15, 7.0, 1.75), 6.0),
    # A 20 ft container whose long side faces the machine's centre line at 35 degrees: normals sideways.
    ((10.0, -3.6, 1.295), (3.05, 1.22, 1.295), 35.0),
    # A stack of material, faces turned -30 / 60 degrees.
    ((11.5, 2.2, 0.9), (0.75, 0.6, 0.9), -30.0),
)
"""Vertical structure of the simulated calibration site (both the lidar_camera and the boom_sweep captures)."""
STRUCTURE_CLEARANCE_M = 0.6
"""Least distance of a board pose from any structure: beyond l2c's first-pass crop (0.35 m) plus the CAD
start's error, so that the LiDAR board selection cannot take a wall for the board."""

SIM_BOARDS = {
    # 9x6 inner corners of 80 mm squares on a 1.0 x 0.76 m backing board (calib/board-9x6-80mm-sim.yaml).
    "standard": Board("board-9x6-80mm-sim", 9, 6, 0.08, 1.00, 0.76, (0.18, 0.18), "black"),
    # Fewer, larger squares so a 320x180 camera still resolves them (calib/board-7x4-120mm-sim.yaml).
    "tiny": Board("board-7x4-120mm-sim", 7, 4, 0.12, 1.16, 0.80, (0.22, 0.22), "black"),
}
PRESET_SIZES = {
    "tiny": dict(stereo_pairs=20, lidar_poses=12, sweep_steps=6),
    # 64 lidar_camera poses: the cabin LiDAR sees every board 4-8 m away inside the camera's view cone, ~250
    # points each, so its extrinsic and range offset are noise-limited; 40 poses gave a Cramer-Rao 1-sigma of
    # 0.55 cm / 0.40 cm (translation / offset), 64 give ~0.4 / 0.25 (docs/calibration.md, capture guidance).
    "standard": dict(stereo_pairs=24, lidar_poses=64, sweep_steps=9),
}


def _structure_boxes() -> list[tuple[np.ndarray, np.ndarray]]:
    """``(T_world_box, half_extent_m)`` of every :data:`SITE_STRUCTURES` box."""
    return [
        (make_T(rot_axis_angle(np.array([0, 0, 1.0]), np.radians(yaw)), c), np.asarray(h, float))
        for c, h, yaw in SITE_STRUCTURES
    ]


def structure_meshes() -> list[tuple[np.ndarray, np.ndarray]]:
    """Triangle meshes ``(V, F)`` of the site's structures (:data:`SITE_STRUCTURES`)."""
    return [box_mesh(T, (0, 0, 0), h) for T, h in _structure_boxes()]


def structure_distance_m(points: np.ndarray) -> np.ndarray:
    """Distance of points ``(N, 3)`` (vehicle frame) from the nearest structure (0 inside one)."""
    d = np.full(len(points), np.inf)
    for T, h in _structure_boxes():
        q = np.abs((points - T[:3, 3]) @ T[:3, :3])
        d = np.minimum(d, np.linalg.norm(np.maximum(q - h, 0.0), axis=1))
    return d


def _structure_scene() -> RayScene:
    scene = RayScene()
    for V, F in structure_meshes():
        scene.add(V, F, LABEL_OBJECT)
    return scene


def _hidden_by_structure(scene: RayScene, origin: np.ndarray, targets: np.ndarray) -> bool:
    """Whether a structure lies between ``origin`` and any of ``targets`` (all vehicle frame)."""
    v = targets - origin
    dist = np.linalg.norm(v, axis=1)
    t = scene.cast(origin[None, :], v / dist[:, None])["t"]
    return bool(np.any(t < dist - 1e-3))


def _rotate(d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``d @ R.T`` for ``(N, 3)`` arrays, by columns: a BLAS ``(N,3)@(3,3)`` is 20x slower here when its
    threads compete for the cores."""
    return d[:, :1] * R[:, 0] + d[:, 1:2] * R[:, 1] + d[:, 2:3] * R[:, 2]


def boom_joints(boom_deg: float) -> Joints:
    z = np.zeros(1)
    return Joints(z, np.radians(np.atleast_1d(boom_deg)), z, z)


def _readings(rig_true: Rig, boom_true_deg: float, rng: np.random.Generator) -> list[float]:
    """Encoder / IMU readings of swing, boom, stick, bucket (true = reading + offset)."""
    return [
        float(-rig_true.arm.swing_offset_deg),
        float(boom_true_deg - rig_true.boom_joint.imu_offset_deg + rng.normal(0, BOOM_IMU_SIGMA_DEG)),
        0.0,
        0.0,
    ]


class BoardRenderer:
    """Renders one camera seeing the board and the ground plane, with 3x3 sub-pixel anti-aliasing."""

    SS = 3

    def __init__(self, camera: Camera, board: Board, structures: RayScene | None = None) -> None:
        self.camera = camera
        self.board = board
        self.structures = structures
        # The camera at 3x resolution: its pixel centres are the 3x3 sub-pixel samples of the real one.
        self.rays = camera.scaled(self.SS).pixel_rays().reshape(-1, 3)

    def _albedo_board(self, q: np.ndarray) -> np.ndarray:
        b = self.board
        i = np.floor(q[:, 0] / b.square_m + 1).astype(np.int64)
        j = np.floor(q[:, 1] / b.square_m + 1).astype(np.int64)
        in_pat = (i >= 0) & (i <= b.cols) & (j >= 0) & (j <= b.rows)
        black = ((i + j) % 2 == 0) == (b.first_square == "black")
        return np.where(in_pat & black, 0.07, 0.85)

    @staticmethod
    def _albedo_ground(p: np.ndarray) -> np.ndarray:
        x, y = p[:, 0], p[:, 1]
        return 0.38 + 0.06 * np.sin(1.7 * x + 0.3) * np.cos(2.3 * y) + 0.04 * np.sin(5.1 * x - 3.7 * y)

    @staticmethod
    def _albedo_structure(p: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Painted faces, shaded by their orientation (so that edges show), with a faint texture."""
        shade = 0.45 + 0.25 * (n @ np.array([0.48, 0.6, 0.64]))
        return shade + 0.03 * np.sin(3.1 * p[:, 0] + 2.3 * p[:, 1]) * np.cos(4.3 * p[:, 2])

    def _background(self, T_world_cam: np.ndarray):
        """World rays, ground distances and the ground/sky image of a camera pose (cached: the cameras hold still)."""
        key = T_world_cam.tobytes()
        if getattr(self, "_bg_key", None) != key:
            d = _rotate(self.rays, T_world_cam[:3, :3])
            o = T_world_cam[:3, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                tg = np.where(d[:, 2] < -1e-9, -o[2] / d[:, 2], np.inf)
            val = np.full(d.shape[0], 0.75)  # sky
            hitg = np.isfinite(tg)
            val[hitg] = self._albedo_ground(o + d[hitg] * tg[hitg, None])
            if self.structures is not None:
                # Cast in chunks: the 3x camera has millions of rays.
                for k in range(0, d.shape[0], 1 << 21):
                    h = self.structures.cast(o[None, :], d[k : k + (1 << 21)])
                    sl = np.flatnonzero(h["t"] < tg[k : k + (1 << 21)])
                    tg[k + sl] = h["t"][sl]
                    val[k + sl] = self._albedo_structure(o + d[k + sl] * h["t"][sl, None], h["normal"][sl])
            self._bg_key, self._bg = key, (d, tg, val)
        return self._bg

    def _board_pixels(self, T_world_cam: np.ndarray, T_world_board: np.ndarray) -> np.ndarray:
        """Indices of the sub-pixel rays inside the board's image bounding box (all rays if it reaches behind)."""
        cam3 = self.camera.scaled(self.SS)
        e = np.linspace(0, 1, 9)[:, None]
        ol = self.board.outline_m()
        edge = np.concatenate([ol[k] + e * (ol[(k + 1) % 4] - ol[k]) for k in range(4)])
        p = transform_points(invert(T_world_cam) @ T_world_board, edge)
        if np.any(p[:, 2] < 0.05):
            return np.arange(self.rays.shape[0])
        uv, _ = cam3.project(p)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 4
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 4
        W3, H3 = cam3.width, cam3.height
        u0, u1 = np.clip([u0, u1], 0, W3)
        v0, v1 = np.clip([v0, v1], 0, H3)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        return (vv * W3 + uu).ravel()

    def render(
        self,
        T_world_cam: np.ndarray,
        T_world_board: np.ndarray | None,
        rng: np.random.Generator,
        noise_dn: float,
        blur_px: float = 0.5,
    ) -> np.ndarray:
        """8-bit grey image of the board at ``T_world_board`` (None: ground only) from a camera at ``T_world_cam``."""
        d, tg, bg = self._background(T_world_cam)
        o = T_world_cam[:3, 3]
        val = bg.copy()
        if T_world_board is not None:
            sel = self._board_pixels(T_world_cam, T_world_board)
            ds, tgs = d[sel], tg[sel]
            n = T_world_board[:3, 2]
            p0 = T_world_board[:3, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                tb = ((p0 - o) @ n) / (ds @ n)
            ok = (tb > 0) & (tb < tgs)
            q = _rotate(o + ds[ok] * tb[ok, None] - p0, T_world_board[:3, :3].T)
            ol = self.board.outline_m()
            inside = (
                (q[:, 0] >= ol[0, 0]) & (q[:, 0] <= ol[1, 0]) & (q[:, 1] >= ol[0, 1]) & (q[:, 1] <= ol[2, 1])
            )
            idx = sel[np.flatnonzero(ok)[inside]]
            val[idx] = self._albedo_board(q[inside])
        H, W = self.camera.height, self.camera.width
        img = val.reshape(H, self.SS, W, self.SS).mean(axis=(1, 3)) * 235.0
        img = img.astype(np.float32)
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        if noise_dn > 0:
            img = img + rng.normal(0.0, noise_dn, img.shape).astype(np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


def board_facing(
    T_world_cam: np.ndarray,
    target_cam: np.ndarray,
    board: Board,
    tilt_deg: float,
    tilt_axis_deg: float,
    roll_deg: float,
) -> np.ndarray:
    """``T_world_board`` with the backing board's centre at ``target_cam`` (camera frame), facing the camera,
    then tilted by ``tilt_deg`` about an in-plane axis at ``tilt_axis_deg`` and turned ``roll_deg`` in plane."""
    z = target_cam / np.linalg.norm(target_cam)  # board z points away from the camera
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    a = np.radians(tilt_axis_deg)
    R = rot_axis_angle(R @ np.array([np.cos(a), np.sin(a), 0.0]), np.radians(tilt_deg)) @ R
    R = R @ rot_axis_angle(np.array([0, 0, 1.0]), np.radians(roll_deg))
    c = board.backing_center_m()
    T_cam_board = make_T(R, target_cam - R @ c)
    return T_world_cam @ T_cam_board


def _in_view(cam: Camera, T_cam_board: np.ndarray, pts_board: np.ndarray, margin_px: float) -> bool:
    p = transform_points(T_cam_board, pts_board)
    if np.any(p[:, 2] < 0.3):
        return False
    uv, _ = cam.project(p)
    return bool(
        np.all(
            (uv[:, 0] > margin_px)
            & (uv[:, 0] < cam.width - 1 - margin_px)
            & (uv[:, 1] > margin_px)
            & (uv[:, 1] < cam.height - 1 - margin_px)
        )
    )


def _board_mesh(T_world_board: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    V = transform_points(T_world_board, board.outline_m())
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def _ground_mesh(half_m: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    V = np.array(
        [[-half_m, -half_m, 0.0], [half_m, -half_m, 0.0], [half_m, half_m, 0.0], [-half_m, half_m, 0.0]]
    )
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def _scan(
    scene: RayScene, rig: Rig, sensor: str, T_world_sensor: np.ndarray, rng: np.random.Generator
) -> dict:
    pts = simulate_scan(scene, rig.lidars[sensor], T_world_sensor, rng, dust_fraction=0.0)
    pts.pop("label")
    return pts


def write_calibration_captures(
    root: Path, rig_true: Rig, preset: str, rng: np.random.Generator, noise: bool = True
) -> dict:
    """Write the calibration captures of a simulated site under ``root/calibration`` (see module docstring).

    Parameters
    ----------
    root
        The site folder being written.
    rig_true
        The true rig at the preset's sensor resolution (cameras and LiDAR specs as in the survey).
    preset
        ``tiny`` or ``standard``: sets the board and the number of poses.
    rng
        Random generator (board poses, image and range noise).
    noise
        False renders without image noise and LiDAR range noise (range offsets stay).

    Returns
    -------
    dict
        Counts and the calibration boom angle, for the simulator's summary.
    """
    root = Path(root)
    board = SIM_BOARDS.get(preset, SIM_BOARDS["standard"])
    sizes = PRESET_SIZES.get(preset, PRESET_SIZES["standard"])
    rig_true.needs("the calibration captures", stereo=True)
    ref, other = rig_true.stereo_pair
    lidars = list(rig_true.lidars)
    sweep = _sweep_lidars(rig_true)
    cal = root / "calibration"
    dirs = [f"stereo/{ref}", f"stereo/{other}"]
    if lidars:
        dirs += [f"lidar_camera/{ref}", f"lidar_camera/{other}", "lidar_camera/lidar"]
    if sweep is not None:
        dirs.append("boom_sweep/lidar")
    for d in dirs:
        (cal / d).mkdir(parents=True, exist_ok=True)
    save_board(board, cal / "board.yaml")
    noise_dn = 2.0 if noise else 0.0
    if not noise:
        rig_true = replace(
            rig_true, lidars={n: replace(lid, range_sigma_m=0.0) for n, lid in rig_true.lidars.items()}
        )
    jc = boom_joints(CALIBRATION_BOOM_DEG)
    T_v = {s: T_vehicle_sensor(rig_true, jc, s)[0] for s in (ref, other, *lidars)}
    cams = {n: rig_true.camera(n) for n in (ref, other)}
    structures = _structure_scene()
    renderers = {n: BoardRenderer(c, board, structures) for n, c in cams.items()}
    T_right_left = rig_true.T_frames(other, ref)
    pattern = board.object_points()
    outline = board.outline_m()
    margin = 0.04 * cams[ref].width

    # Stereo pairs: board centres spread over a 4x4 grid of image positions (corners included).
    grid = np.array([(u, v) for v in (0.2, 0.4, 0.6, 0.8) for u in (0.15, 0.38, 0.62, 0.85)])
    order = rng.permutation(len(grid))
    n_st = 0
    tries = 0
    while n_st < sizes["stereo_pairs"] and tries < 4000:
        tries += 1
        gu, gv = grid[order[n_st % len(grid)]] + rng.normal(0, 0.03, 2)
        dist = rng.uniform(1.0, 2.2) * (board.square_m / 0.08) ** 0.5
        xy = cams[ref].undistort_normalized(np.array([[gu * cams[ref].width, gv * cams[ref].height]]))[0]
        target = np.array([xy[0], xy[1], 1.0]) * dist
        T_wb = board_facing(
            T_v[ref], target, board, rng.uniform(10, 45), rng.uniform(0, 360), rng.uniform(-25, 25)
        )
        T_lb = invert(T_v[ref]) @ T_wb
        if np.any(transform_points(T_wb, outline)[:, 2] < 0.05):
            continue
        if not (
            _in_view(cams[ref], T_lb, pattern, margin / 2)
            and _in_view(cams[other], T_right_left @ T_lb, pattern, margin / 2)
        ):
            continue
        for n in (ref, other):
            cv2.imwrite(
                str(cal / "stereo" / n / f"{n_st:06d}.png"), renderers[n].render(T_v[n], T_wb, rng, noise_dn)
            )
        n_st += 1

    # LiDAR-camera poses: the backing board seen by both cameras and every LiDAR, normals well spread.
    ground = _ground_mesh()
    rows, truth_rows = [], []
    n_lc = 0
    tries = 0
    # Squares of at least 10 px so the corners are found: up to 5 m at 1280x720, ~2.7 m at 320x180.
    d_max = min(5.0, cams[ref].intrinsics[0] * board.square_m / 10.0)
    d_min = min(1.5, 0.6 * d_max)
    while lidars and n_lc < sizes["lidar_poses"] and tries < 4000:
        tries += 1
        # Spread over the view and over range: the range offset is only separable from the translation
        # when the board is seen in different directions and at different distances.
        gu, gv = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8)
        xy = cams[ref].undistort_normalized(np.array([[gu * cams[ref].width, gv * cams[ref].height]]))[0]
        target = np.array([xy[0], xy[1], 1.0]) * rng.uniform(d_min, d_max)
        T_wb = board_facing(
            T_v[ref], target, board, rng.uniform(15, 45), rng.uniform(0, 360), rng.uniform(-15, 15)
        )
        T_lb = invert(T_v[ref]) @ T_wb
        if np.any(transform_points(T_wb, outline)[:, 2] < 0.1):
            continue
        if not (
            _in_view(cams[ref], T_lb, outline, 2) and _in_view(cams[other], T_right_left @ T_lb, outline, 2)
        ):
            continue
        # Every sensor on the pattern's side of the board, at an incidence under 65 degrees.
        n_w = -T_wb[:3, 2]
        c_w = transform_points(T_wb, board.backing_center_m()[None])[0]
        facing = [(T_v[s][:3, 3] - c_w) @ n_w / np.linalg.norm(T_v[s][:3, 3] - c_w) for s in T_v]
        if min(facing) < np.cos(np.radians(65)):
            continue
        # Clear of the structures and seen past them by every sensor (the capture guidance's rule).
        u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
        ol_w = transform_points(T_wb, outline)
        face = ol_w[0] + u.reshape(-1, 1) * (ol_w[1] - ol_w[0]) + v.reshape(-1, 1) * (ol_w[3] - ol_w[0])
        if structure_distance_m(face).min() < STRUCTURE_CLEARANCE_M or any(
            _hidden_by_structure(structures, T_v[s][:3, 3], face) for s in T_v
        ):
            continue
        scene = RayScene()
        scene.add(*ground, LABEL_TERRAIN)
        for V, F in structure_meshes():
            scene.add(V, F, LABEL_OBJECT)
        scene.add(*_board_mesh(T_wb, board), LABEL_BOARD)
        scans = {}
        for s in lidars:
            full = simulate_scan(scene, rig_true.lidars[s], T_v[s], rng, dust_fraction=0.0)
            if np.count_nonzero(full.pop("label") == LABEL_BOARD) < 40:
                break
            scans[s] = full
        if len(scans) < len(lidars):
            continue
        rec = {"pose": n_lc, "timestamp_s": 10.0 * n_lc}
        for n in (ref, other):
            name = f"{n}/{n_lc:06d}.png"
            cv2.imwrite(str(cal / "lidar_camera" / name), renderers[n].render(T_v[n], T_wb, rng, noise_dn))
            rec[f"image_{n}"] = name
        for s, pts in scans.items():
            name = f"lidar/{s}_{n_lc:06d}.pcd"
            write_pcd(cal / "lidar_camera" / name, pts)
            rec[f"scan_{s}"] = name
        rd = _readings(rig_true, CALIBRATION_BOOM_DEG, rng)
        rows.append(
            [
                rec["pose"],
                rec["timestamp_s"],
                *rd,
                rec[f"image_{ref}"],
                rec[f"image_{other}"],
                *(rec[f"scan_{s}"] for s in lidars),
            ]
        )
        truth_rows.append([n_lc, *pose_row(T_wb)])
        n_lc += 1
    (root / "truth").mkdir(parents=True, exist_ok=True)
    if lidars:
        if n_lc < sizes["lidar_poses"]:
            log.warning("only %d lidar_camera board poses could be placed", n_lc)
        write_table(
            cal / "lidar_camera" / "poses.csv",
            (
                "pose",
                "timestamp_s",
                "swing_deg",
                "boom_deg",
                "stick_deg",
                "bucket_deg",
                f"image_{ref}",
                f"image_{other}",
                *(f"scan_{s}" for s in lidars),
            ),
            rows,
        )
        write_table(
            root / "truth" / "calibration_boards.csv",
            ("pose", *(f"board_{c}" for c in POSE_COLUMNS)),
            truth_rows,
        )
    counts = {
        "board": str(cal / "board.yaml"),
        "stereo_pairs": n_st,
        "lidar_camera_poses": n_lc,
        "boom_sweep_steps": 0,
        "calibration_boom_deg": CALIBRATION_BOOM_DEG,
    }
    write_table(
        root / "truth" / "calibration_boom.csv",
        ("capture", "boom_true_deg"),
        [["stereo", CALIBRATION_BOOM_DEG], *([["lidar_camera", CALIBRATION_BOOM_DEG]] if lidars else [])],
    )
    if sweep is None:
        log.info(
            "rig '%s': no LiDAR on the boom and one on the cabin, so no boom_sweep capture", rig_true.name
        )
        return counts
    return {**counts, "boom_sweep_steps": _write_boom_sweep(root, cal, rig_true, sweep, board, sizes, rng)}


def _sweep_lidars(rig: Rig) -> tuple[str, str] | None:
    """The rig's boom and cabin LiDARs for the boom sweep, or None (the rig cannot make one)."""
    boom, cabin = rig.lidar_on("boom"), rig.lidar_on("cabin")
    return None if boom is None or cabin is None else (boom, cabin)


def _write_boom_sweep(
    root: Path, cal: Path, rig_true: Rig, lidars: tuple[str, str], board: Board, sizes: dict, rng
) -> int:
    """``boom_sweep/`` and its truth (see the module docstring); the number of steps."""
    ground = _ground_mesh()

    # Boom sweep: static scene with 3D structure; the boom rises in steps.
    scene = RayScene()
    scene.add(*ground, LABEL_TERRAIN)
    for V, F in structure_meshes():
        scene.add(V, F, LABEL_OBJECT)
    boxes = [
        ((6.0, 0.6, 0.5), (0.5, 0.6, 0.5), 25.0),
        ((8.0, -1.3, 0.75), (0.6, 0.4, 0.75), -20.0),
        ((5.2, -1.6, 0.35), (0.4, 0.4, 0.35), 40.0),
        ((10.0, 1.6, 1.0), (0.7, 0.5, 1.0), 10.0),
        ((4.0, 1.8, 0.6), (0.5, 0.3, 0.6), -35.0),
    ]
    for c, h, yaw in boxes:
        Tb = make_T(rot_axis_angle(np.array([0, 0, 1.0]), np.radians(yaw)), c)
        scene.add(*box_mesh(Tb, (0, 0, 0), h), LABEL_OBJECT)
    # The board on a stand, leaning back 40 degrees so that both LiDARs see its face.
    zs = np.array([np.cos(np.radians(40)), 0.0, -np.sin(np.radians(40))])
    xs = np.array([0.0, -1.0, 0.0])
    stand = make_T(
        rot_axis_angle(np.array([0, 0, 1.0]), np.radians(15)) @ np.stack([xs, np.cross(zs, xs), zs], axis=1),
        (7.0, 0.8, 1.2),
    )
    scene.add(*_board_mesh(stand @ make_T(np.eye(3), -board.backing_center_m()), board), LABEL_BOARD)
    sweep_rows = []
    angles = np.linspace(*SWEEP_BOOM_DEG, sizes["sweep_steps"])
    for k, b in enumerate(angles):
        j = boom_joints(b)
        rec = []
        for s in lidars:
            pts = _scan(scene, rig_true, s, T_vehicle_sensor(rig_true, j, s)[0], rng)
            name = f"lidar/{s}_{k:06d}.pcd"
            write_pcd(cal / "boom_sweep" / name, pts)
            rec.append(name)
        sweep_rows.append([k, 5.0 * k, *_readings(rig_true, float(b), rng), *rec])
    write_table(
        cal / "boom_sweep" / "sweep.csv",
        (
            "step",
            "timestamp_s",
            "swing_deg",
            "boom_deg",
            "stick_deg",
            "bucket_deg",
            *(f"scan_{s}" for s in lidars),
        ),
        sweep_rows,
    )
    write_table(
        root / "truth" / "calibration_sweep.csv",
        ("step", "boom_true_deg"),
        [[k, float(b)] for k, b in enumerate(angles)],
    )
    return len(angles)
