"""The lidar_camera capture for l2c: ``poses.csv``, the camera-LiDAR pairs to calibrate, the board's pose
in every image, the scans, and the rig's starting extrinsic."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputDataError, ParameterError
from ..geometry import invert
from ..io.pcd import read_pcd
from ..io.tables import JOINT_COLUMNS, read_table
from ..progress import track
from ..rig import Rig
from .board import Board, board_pose, detect_corners


@dataclass(frozen=True)
class LidarCameraCapture:
    """A lidar_camera capture read for l2c: ``poses.csv``, the pairs to calibrate, the board and the rig."""

    capture_dir: Path
    columns: dict = field(repr=False)
    """``poses.csv``'s columns (``pose``, ``image_<camera>``, ``scan_<lidar>``, joint readings)."""
    poses: tuple[str, ...]
    """Every row's pose label."""
    pairs: tuple[tuple[str, str], ...]
    """``(camera, lidar)`` pairs to calibrate."""
    board: Board
    rig: Rig
    """Cameras (intrinsics) and the starting extrinsics."""


def read_index(capture_dir: Path) -> dict:
    """Columns of ``poses.csv`` in a lidar_camera capture (see docs/calibration.md)."""
    p = Path(capture_dir) / "poses.csv"
    if not p.is_file():
        raise InputDataError(
            f"{capture_dir}: no poses.csv (columns pose, image_<camera>, scan_<lidar>, joint readings)"
        )
    import csv

    with open(p, newline="") as f:
        head = next(csv.reader(f), [])
    text = tuple(h for h in head if h.startswith(("image_", "scan_")))
    t = read_table(p, ("pose",), text=text + ("pose",))
    return t.columns


def initial_extrinsic(rig: Rig, camera: str, lidar: str, readings: dict) -> np.ndarray:
    """``T_<camera>_<lidar>`` from the rig: stored directly, or through the excavator's kinematics."""
    for name in (f"T_{camera}_{lidar}",):
        try:
            return rig.T(name)
        except Exception:
            pass
    from ..kinematics import T_vehicle_sensor, joints_from_readings

    j = joints_from_readings(rig, *(readings.get(c, 0.0) for c in JOINT_COLUMNS))
    try:
        return invert(T_vehicle_sensor(rig, j, camera)[0]) @ T_vehicle_sensor(rig, j, lidar)[0]
    except Exception as err:
        raise InputDataError(
            f"rig '{rig.name}' gives no starting guess for T_{camera}_{lidar}: add it to rig.yaml transforms (a CAD value is enough)"
        ) from err


def read_capture(
    capture_dir: str | Path, board: Board, rig: Rig, pairs: list[tuple[str, str]] | None = None
) -> LidarCameraCapture:
    """Read ``poses.csv`` and check the pairs against its columns and the rig.

    Parameters
    ----------
    capture_dir
        Folder with ``poses.csv`` (``pose``, ``image_<camera>``, ``scan_<lidar>`` columns, paths relative to it).
    board, rig
        The board and the rig the capture is calibrated with (cameras, LiDARs, starting extrinsics).
    pairs
        ``(camera, lidar)`` pairs; default: the first of the index's cameras the rig has, with every LiDAR of
        the index the rig has (a capture may hold sensors the rig does not calibrate).
    """
    capture_dir = Path(capture_dir)
    cols = read_index(capture_dir)
    cams = [c[6:] for c in cols if c.startswith("image_")]
    lids = [c[5:] for c in cols if c.startswith("scan_")]
    if pairs is None:
        if not cams or not lids:
            raise InputDataError(f"{capture_dir}/poses.csv needs image_<camera> and scan_<lidar> columns")
        own_cams = [c for c in cams if c in rig.cameras] or cams
        own_lids = [lid for lid in lids if lid in rig.lidars] or lids
        pairs = [(own_cams[0], lid) for lid in own_lids]
    for cam, lid in pairs:
        if cam not in cams:
            raise ParameterError(
                f"`camera` {cam}: poses.csv has no image_{cam} column (has: {', '.join(cams)})"
            )
        if lid not in lids:
            raise ParameterError(
                f"`lidar` {lid}: poses.csv has no scan_{lid} column (has: {', '.join(lids)})"
            )
        rig.camera(cam)
        if lid not in rig.lidars:
            raise InputDataError(
                f"rig '{rig.name}' has no lidar '{lid}' (has: {', '.join(rig.lidars) or 'none'})"
            )
    poses = tuple(str(int(p)) if isinstance(p, float) and p.is_integer() else str(p) for p in cols["pose"])
    return LidarCameraCapture(capture_dir, cols, poses, tuple(pairs), board, rig)


def board_poses(capture: LidarCameraCapture, warnings: list[str]) -> dict[str, dict[int, np.ndarray]]:
    """Camera -> row -> ``T_cam_board`` for every image of the pairs' cameras where the board is found."""
    import cv2

    cols, poses, board, rig = capture.columns, capture.poses, capture.board, capture.rig
    obj = board.object_points()
    cam_pose: dict[str, dict[int, np.ndarray]] = {}
    for cam in sorted({c for c, _ in capture.pairs}):
        cam_pose[cam] = {}
        camera = rig.camera(cam)
        for i in track(range(len(poses)), f"l2c: board poses in the {cam} images"):
            f = capture.capture_dir / cols[f"image_{cam}"][i]
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputDataError(f"cannot read image {f} (listed in {capture.capture_dir}/poses.csv)")
            if (img.shape[1], img.shape[0]) != tuple(camera.resolution):
                raise InputDataError(
                    f"{f}: image is {img.shape[1]}x{img.shape[0]} but camera '{cam}' in the rig is {camera.width}x{camera.height}"
                )
            c, _ = detect_corners(img, board)
            if c is None:
                warnings.append(f"pose {poses[i]}: board not found in {f.name} ({cam})")
                continue
            cam_pose[cam][i] = board_pose(camera, obj, c)
        if not cam_pose[cam]:
            raise InputDataError(
                f"{capture.capture_dir}: the {board.cols}x{board.rows} board was not found in any {cam} image (check the board definition, board.yaml)"
            )
    return cam_pose


def read_scans(capture: LidarCameraCapture, lid: str, rows) -> dict[int, np.ndarray]:
    """Row -> the LiDAR's scan ``(N, 3)`` (measured ranges) for the given rows."""
    scans = {}
    for i in rows:
        f = capture.capture_dir / capture.columns[f"scan_{lid}"][i]
        if not f.is_file():
            raise InputDataError(
                f"LiDAR scan missing for pose {capture.poses[i]}: {f} (listed in {capture.capture_dir}/poses.csv column scan_{lid})"
            )
        d = read_pcd(f)
        scans[i] = np.stack([d["x"], d["y"], d["z"]], axis=1)
    return scans
