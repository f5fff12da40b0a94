"""The calibration board: a checkerboard pattern mounted on a backing board, and its detection in images.

Board files live in ``calib/*.yaml`` (see docs/calibration.md). Board frame: origin at the first inner
corner, x along the ``inner_corners[0]`` direction, y along ``inner_corners[1]``, z = x cross y (into the
board, away from a camera that sees the pattern). The cameras see the squares; the LiDARs see the backing
board, so its outline (``outline_m``) matters for LiDAR point selection. :func:`board_pose` gives the
board's pose in a calibrated camera from its detected corners (c2c and l2c).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..camera import Camera
from ..errors import CalibrationError, InputDataError, ParameterError, SchemaError
from ..geometry import from_rotvec, make_T

log = logging.getLogger(__name__)

BOARD_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Board:
    """A checkerboard on a rectangular backing board."""

    name: str
    cols: int
    """Inner corners along board x."""
    rows: int
    """Inner corners along board y."""
    square_m: float
    """Edge of one square."""
    backing_width_m: float
    """Backing board edge along board x."""
    backing_height_m: float
    """Backing board edge along board y."""
    pattern_offset_m: tuple[float, float]
    """Position of the first inner corner measured from the backing board's corner, along board x and y."""
    first_square: str = "black"
    """Colour of the outer square diagonal to the first inner corner (``black`` or ``white``)."""

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV ``patternSize`` (columns, rows)."""
        return (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def orientable(self) -> bool:
        """True when a 180-degree turn of the board changes its colours, so corner order can be made canonical."""
        return (self.cols + self.rows) % 2 == 1

    def object_points(self) -> np.ndarray:
        """Inner corners ``(cols*rows, 3)`` in the board frame, row-major as OpenCV returns them."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel() * self.square_m, j.ravel() * self.square_m, np.zeros(i.size)], axis=1)

    def outline_m(self) -> np.ndarray:
        """Backing board corners ``(4, 3)`` in the board frame, in order around the edge."""
        ox, oy = self.pattern_offset_m
        w, h = self.backing_width_m, self.backing_height_m
        return np.array([[-ox, -oy, 0.0], [w - ox, -oy, 0.0], [w - ox, h - oy, 0.0], [-ox, h - oy, 0.0]])

    def backing_center_m(self) -> np.ndarray:
        return self.outline_m().mean(axis=0)

    def to_dict(self) -> dict:
        return {
            "schema_version": BOARD_SCHEMA_VERSION,
            "name": self.name,
            "pattern": "chessboard",
            "inner_corners": [self.cols, self.rows],
            "square_m": float(self.square_m),
            "first_square": self.first_square,
            "backing": {
                "width_m": float(self.backing_width_m),
                "height_m": float(self.backing_height_m),
                "pattern_offset_m": [float(v) for v in self.pattern_offset_m],
            },
        }


def board_from_spec(spec: str, square_m: float) -> Board:
    """A board from ``COLSxROWS`` inner corners and a square size; the backing is the pattern plus one square all round."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", spec)
    if not m:
        raise ParameterError(f"`board` '{spec}': expected COLSxROWS inner corners, e.g. 9x6")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 3 or rows < 3:
        raise ParameterError(f"`board` '{spec}': need at least 3x3 inner corners")
    if not (square_m > 0 and np.isfinite(square_m)):
        raise ParameterError(f"`square_m` {square_m}: must be a positive length in metres")
    return Board(
        name=f"board-{cols}x{rows}-{square_m * 1000:g}mm",
        cols=cols,
        rows=rows,
        square_m=float(square_m),
        backing_width_m=(cols + 3) * square_m,
        backing_height_m=(rows + 3) * square_m,
        pattern_offset_m=(2 * square_m, 2 * square_m),
    )


def board_from_dict(d: dict, source: str = "board.yaml") -> Board:
    if not isinstance(d, dict):
        raise SchemaError(f"{source}: not a YAML mapping")
    if d.get("schema_version") != BOARD_SCHEMA_VERSION:
        raise SchemaError(
            f"{source}: schema_version {d.get('schema_version')!r} is not supported (expected 1)"
        )
    if d.get("pattern", "chessboard") != "chessboard":
        raise SchemaError(f"{source}: pattern '{d.get('pattern')}' is not supported (only chessboard)")
    try:
        cols, rows = (int(v) for v in d["inner_corners"])
        sq = float(d["square_m"])
        b = d["backing"]
        board = Board(
            name=str(d.get("name", Path(source).stem)),
            cols=cols,
            rows=rows,
            square_m=sq,
            backing_width_m=float(b["width_m"]),
            backing_height_m=float(b["height_m"]),
            pattern_offset_m=tuple(float(v) for v in b["pattern_offset_m"]),
            first_square=str(d.get("first_square", "black")),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise SchemaError(
            f"{source}: {err!r} (needs inner_corners [cols, rows], square_m, backing {{width_m, height_m, pattern_offset_m}})"
        ) from err
    if min(cols, rows) < 3 or sq <= 0:
        raise SchemaError(f"{source}: need >= 3x3 inner corners and a positive square_m")
    if board.first_square not in ("black", "white"):
        raise SchemaError(f"{source}: first_square must be black or white")
    ox, oy = board.pattern_offset_m
    if (
        ox < 0
        or oy < 0
        or ox + (cols - 1) * sq > board.backing_width_m
        or oy + (rows - 1) * sq > board.backing_height_m
    ):
        raise SchemaError(
            f"{source}: the pattern does not fit on the backing board (check pattern_offset_m, width_m, height_m)"
        )
    return board


def load_board(path: str | os.PathLike) -> Board:
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"board file not found: {path} (board definitions: calib/*.yaml)")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{path}: not valid YAML ({err})") from err
    return board_from_dict(d, str(path))


def save_board(board: Board, path: str | os.PathLike) -> Path:
    from ..rig import atomic_write_text

    path = Path(path)
    atomic_write_text(
        path,
        "# calibration board, see docs/calibration.md\n" + yaml.safe_dump(board.to_dict(), sort_keys=False),
    )
    return path


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    import cv2

    m = uv.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(
        img.astype(np.float32), m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).ravel()


def canonical_order(corners: np.ndarray, img: np.ndarray, board: Board) -> np.ndarray:
    """Put detected corners ``(N, 2)`` in the board's canonical order (first corner's diagonal square = ``first_square``).

    Detectors may return the grid from either end (a 180-degree turn); the squares' colours tell the two apart
    when ``cols + rows`` is odd. For symmetric boards the order is left as detected.
    """
    if not board.orientable:
        return corners
    g = corners.reshape(board.rows, board.cols, 2)
    c0 = g[0, 0]
    dx = g[0, 1] - c0
    dy = g[1, 0] - c0
    # Centres of the four squares around the first corner: two diagonal ones share a colour.
    diag = _bilinear(img, np.array([c0 - 0.5 * dx - 0.5 * dy, c0 + 0.5 * dx + 0.5 * dy])).mean()
    anti = _bilinear(img, np.array([c0 + 0.5 * dx - 0.5 * dy, c0 - 0.5 * dx + 0.5 * dy])).mean()
    dark = diag < anti
    if dark != (board.first_square == "black"):
        return corners[::-1].copy()
    return corners


def detect_corners(img: np.ndarray, board: Board, detector: str = "sb") -> tuple[np.ndarray | None, str]:
    """Inner corners ``(N, 2)`` (pixels, canonical order) of ``board`` in a gray image, and which detector found them.

    ``findChessboardCornersSB`` first (sub-pixel by design), the classic detector plus ``cornerSubPix`` as the
    fallback. Returns ``(None, '')`` when the board is not found.
    """
    import cv2

    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if detector == "sb":
        # EXHAUSTIVE costs ~15 % more time and found fewer boards on the OpenCV sample.
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
        ok, c = cv2.findChessboardCornersSB(img, board.pattern_size, flags=flags)
        if ok:
            return canonical_order(c.reshape(-1, 2).astype(np.float64), img, board), "sb"
    ok, c = cv2.findChessboardCorners(
        img, board.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not ok:
        return None, ""
    # Search window about a third of the corner spacing so neighbouring corners never pull the refinement.
    sp = np.median(np.linalg.norm(np.diff(c.reshape(board.rows, board.cols, 2), axis=1), axis=-1))
    win = int(np.clip(sp / 3, 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    c = cv2.cornerSubPix(img, c, (win, win), (-1, -1), crit)
    return canonical_order(c.reshape(-1, 2).astype(np.float64), img, board), "classic"


def T_from_rvec(rvec, tvec) -> np.ndarray:
    """4x4 transform from OpenCV's rotation vector and translation (``solvePnP``, ``calibrateCamera``)."""
    return make_T(from_rotvec(np.asarray(rvec, float).ravel()), np.asarray(tvec, float).ravel())


def board_pose(cam: Camera, obj: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``T_cam_board`` from the board's corners in an image.

    PnP on undistorted normalised coordinates (works for both lens models), then refined in pixels.

    Parameters
    ----------
    cam
        The calibrated camera (either lens model).
    obj
        Corners ``(N, 3)`` in the board frame (:meth:`Board.object_points`).
    uv
        The detected corners ``(N, 2)``, pixels, in the same order.
    """
    import cv2

    xy = cam.undistort_normalized(uv)
    ok, r, t = cv2.solvePnP(obj, xy.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError(f"camera '{cam.name}': PnP failed on a board view")
    # Refine in pixel space, where the corner noise is isotropic.
    return refine_pose_px(cam, obj, uv, T_from_rvec(r, t))


def refine_pose_px(cam: Camera, obj: np.ndarray, uv: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Gauss-Newton on pixel reprojection error from an initial ``T_cam_board`` (any lens model)."""
    from scipy.optimize import least_squares

    def res(x):
        T = make_T(from_rotvec(x[:3]) @ T0[:3, :3], T0[:3, 3] + x[3:])
        p = obj @ T[:3, :3].T + T[:3, 3]
        return (cam.project(p)[0] - uv).ravel()

    sol = least_squares(res, np.zeros(6), method="lm", x_scale="jac")
    x = sol.x
    return make_T(from_rotvec(x[:3]) @ T0[:3, :3], T0[:3, 3] + x[3:])
