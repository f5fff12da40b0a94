"""Camera models: pinhole with radtan (k1 k2 p1 p2 k3) or equidistant (fisheye k1..k4) distortion.

Field names follow Kalibr: ``camera_model``, ``intrinsics`` = [fu, fv, pu, pv], ``distortion_model``,
``distortion_coeffs``, ``resolution`` = [width, height]. Camera frame is OpenCV's: x right, y down,
z forward; pixel (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .errors import SchemaError

DISTORTION_MODELS = ("radtan", "equidistant", "none")


@dataclass(frozen=True)
class Camera:
    """One calibrated camera."""

    name: str
    """Sensor name in rig.yaml (``left``, ``right``)."""
    intrinsics: tuple[float, float, float, float]
    """[fu, fv, pu, pv] in pixels."""
    resolution: tuple[int, int]
    """[width, height] in pixels."""
    distortion_model: str = "radtan"
    """``radtan`` (k1 k2 p1 p2 [k3]), ``equidistant`` (k1 k2 k3 k4) or ``none``."""
    distortion_coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Coefficients in the order of the model."""
    camera_model: str = "pinhole"
    """Projection model; only ``pinhole`` is supported."""
    rms_px: float | None = None
    """Reprojection RMS of the calibration that produced it, if any."""
    extra: dict = field(default_factory=dict, compare=False)
    """Fit quality and parameter standard deviations, kept verbatim in rig.yaml."""

    def __post_init__(self) -> None:
        if self.camera_model != "pinhole":
            raise SchemaError(
                f"camera '{self.name}': camera_model '{self.camera_model}' is not supported (use pinhole)"
            )
        if self.distortion_model not in DISTORTION_MODELS:
            raise SchemaError(
                f"camera '{self.name}': distortion_model '{self.distortion_model}' is not one of {DISTORTION_MODELS}"
            )
        n = len(self.distortion_coeffs)
        if self.distortion_model == "radtan" and n not in (4, 5):
            raise SchemaError(f"camera '{self.name}': radtan needs 4 or 5 distortion_coeffs, got {n}")
        if self.distortion_model == "equidistant" and n != 4:
            raise SchemaError(f"camera '{self.name}': equidistant needs 4 distortion_coeffs, got {n}")
        if (
            len(self.intrinsics) != 4
            or not np.all(np.isfinite(self.intrinsics))
            or min(self.intrinsics[:2]) <= 0
        ):
            raise SchemaError(
                f"camera '{self.name}': intrinsics must be 4 finite numbers [fu, fv, pu, pv] with fu, fv > 0"
            )

    @property
    def K(self) -> np.ndarray:
        fu, fv, pu, pv = self.intrinsics
        return np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        """Distortion vector in OpenCV's order (radtan: k1 k2 p1 p2 k3; equidistant: k1..k4)."""
        if self.distortion_model == "none":
            return np.zeros(5)
        d = np.asarray(self.distortion_coeffs, dtype=np.float64)
        if self.distortion_model == "radtan" and d.size == 4:
            d = np.append(d, 0.0)
        return d

    @property
    def width(self) -> int:
        return int(self.resolution[0])

    @property
    def height(self) -> int:
        return int(self.resolution[1])

    def scaled(self, factor: float) -> Camera:
        """The same lens at ``factor`` times the resolution (for low-resolution presets)."""
        fu, fv, pu, pv = self.intrinsics
        # Pixel centres: a pixel at u maps to (u + 0.5) * f - 0.5.
        return replace(
            self,
            intrinsics=(fu * factor, fv * factor, (pu + 0.5) * factor - 0.5, (pv + 0.5) * factor - 0.5),
            resolution=(round(self.width * factor), round(self.height * factor)),
        )

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project points ``(N, 3)`` in the camera frame to pixels ``(N, 2)``; also returns a mask of points in front."""
        p = np.asarray(p_cam, dtype=np.float64)
        front = p[:, 2] > 1e-6
        z = np.where(front, p[:, 2], 1.0)
        x = p[:, 0] / z
        y = p[:, 1] / z
        xd, yd = self._distort(x, y)
        fu, fv, pu, pv = self.intrinsics
        return np.stack([fu * xd + pu, fv * yd + pv], axis=1), front

    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.distortion_model == "none":
            return x, y
        d = self.D
        if self.distortion_model == "radtan":
            k1, k2, p1, p2, k3 = d
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            return xd, yd
        k1, k2, k3, k4 = d
        r = np.hypot(x, y)
        th = np.arctan(r)
        th2 = th * th
        thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        return x * s, y * s

    def undistort_normalized(self, uv: np.ndarray, iterations: int | None = None) -> np.ndarray:
        """Normalised image coordinates ``(N, 2)`` (x/z, y/z) of pixels ``(N, 2)``: the inverse of ``project``.

        ``iterations`` (radtan only): a fixed number of OpenCV's fixed-point rounds instead of
        iterating to 1e-12 -- half the time on millions of pixels, enough for a start value.
        """
        uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(uv, self.K, self.D)
        elif self.distortion_model == "none":
            out = cv2.undistortPoints(uv, self.K, np.zeros(5))
        else:
            # Many iterations: the default 5 leaves ~0.1 px error at the corners of a wide lens.
            crit = (
                (cv2.TERM_CRITERIA_COUNT, iterations, 0.0)
                if iterations
                else (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            )
            out = cv2.undistortPoints(uv, self.K, self.D, R=None, P=None, criteria=crit)
        return out.reshape(-1, 2)

    def pixel_rays(self) -> np.ndarray:
        """Unit ray directions ``(H, W, 3)`` in the camera frame through every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        xy = self.undistort_normalized(np.stack([u.ravel(), v.ravel()], axis=1))
        rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays.reshape(self.height, self.width, 3)

    def to_dict(self) -> dict:
        d = {
            "camera_model": self.camera_model,
            "intrinsics": [float(v) for v in self.intrinsics],
            "distortion_model": self.distortion_model,
            "distortion_coeffs": [float(v) for v in self.distortion_coeffs],
            "resolution": [int(v) for v in self.resolution],
        }
        if self.rms_px is not None:
            d["rms_px"] = float(self.rms_px)
        d.update(self.extra)
        return d

    @staticmethod
    def from_dict(name: str, d: dict) -> Camera:
        if not isinstance(d, dict):
            raise SchemaError(f"camera '{name}' must be a mapping (camera_model, intrinsics, ...), got {d!r}")
        try:
            res = tuple(int(v) for v in d["resolution"])
        except (KeyError, TypeError, ValueError) as err:
            raise SchemaError(f"camera '{name}': resolution must be [width, height] in pixels") from err
        if len(res) != 2 or min(res) <= 0:
            raise SchemaError(
                f"camera '{name}': resolution must be [width, height] in pixels, got {list(res)}"
            )
        try:
            known = {
                "camera_model",
                "intrinsics",
                "distortion_model",
                "distortion_coeffs",
                "resolution",
                "rms_px",
            }
            return Camera(
                name=name,
                camera_model=str(d.get("camera_model", "pinhole")),
                intrinsics=tuple(float(v) for v in d["intrinsics"]),
                distortion_model=str(d.get("distortion_model", "radtan")),
                distortion_coeffs=tuple(float(v) for v in d.get("distortion_coeffs", [0, 0, 0, 0, 0])),
                resolution=res,
                rms_px=None if d.get("rms_px") is None else float(d["rms_px"]),
                extra={k: v for k, v in d.items() if k not in known},
            )
        except (KeyError, TypeError, ValueError) as err:
            raise SchemaError(
                f"camera '{name}': {err!r} (needs intrinsics, resolution, distortion_coeffs)"
            ) from err


@dataclass(frozen=True)
class StereoRectification:
    """``cv2.stereoRectify``'s outputs for a stereo pair (zero disparity at infinity, no black border).

    ``R1`` turns the left camera's frame into the rectified one (``p_rect = R1 @ p_left``), ``P1``/``P2``
    are the rectified projections, ``Q`` maps (u, v, disparity) to rectified left-camera points.
    """

    left: Camera
    right: Camera
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray

    def maps(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """``cv2.remap`` maps (x, y) of the left and the right image into the rectified pair."""
        size = (self.left.width, self.left.height)

        def one(c: Camera, R: np.ndarray, P: np.ndarray):
            if c.distortion_model == "equidistant":
                return cv2.fisheye.initUndistortRectifyMap(c.K, c.D, R, P, size, cv2.CV_32FC1)
            return cv2.initUndistortRectifyMap(c.K, c.D, R, P, size, cv2.CV_32FC1)

        return one(self.left, self.R1, self.P1), one(self.right, self.R2, self.P2)


def stereo_rectify(left: Camera, right: Camera, T_right_left: np.ndarray) -> StereoRectification:
    """Rectify a stereo pair with OpenCV (``cv2.fisheye.stereoRectify`` when the left lens is equidistant).

    ``T_right_left`` (4, 4) maps left-camera points into the right camera, m.
    """
    size = (left.width, left.height)
    R = np.ascontiguousarray(T_right_left[:3, :3], dtype=np.float64)
    t = np.asarray(T_right_left[:3, 3], dtype=np.float64).reshape(3, 1).copy()
    if left.distortion_model == "equidistant":
        R1, R2, P1, P2, Q = cv2.fisheye.stereoRectify(
            left.K,
            left.D,
            right.K,
            right.D,
            size,
            R,
            t,
            flags=cv2.CALIB_ZERO_DISPARITY,
            newImageSize=size,
            balance=0.0,
            fov_scale=1.0,
        )
    else:
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            left.K, left.D, right.K, right.D, size, R, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
        )
    return StereoRectification(left, right, R1, R2, P1, P2, Q)
