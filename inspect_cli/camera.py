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
        xd, yd, _ = self._distort(x, y)
        fu, fv, pu, pv = self.intrinsics
        return np.stack([fu * xd + pu, fv * yd + pv], axis=1), front

    def project_jacobian(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``, their Jacobian ``(N, 2, 3)`` wrt the point
        (analytic, through the distortion), and the in-front mask.

        The pixels are :meth:`project`'s to rounding (one reciprocal of the depth, multiplied, where
        :meth:`project` divides).
        """
        p = np.asarray(p_cam, dtype=np.float64)
        front = p[:, 2] > 1e-6
        iz = 1.0 / np.where(front, p[:, 2], 1.0)
        x = p[:, 0] * iz
        y = p[:, 1] * iz
        fu, fv, pu, pv = self.intrinsics
        xd, yd, dxy = self._distort(x, y, jacobian=True)
        uv = np.stack([fu * xd + pu, fv * yd + pv], axis=1)
        # d(x, y)/d p = [[1/z, 0, -x/z], [0, 1/z, -y/z]]
        J = np.empty((p.shape[0], 2, 3))
        a, b, c, d = (np.broadcast_to(v, x.shape) for v in dxy)
        J[:, 0, 0] = fu * a * iz
        J[:, 0, 1] = fu * b * iz
        J[:, 0, 2] = -fu * (a * x + b * y) * iz
        J[:, 1, 0] = fv * c * iz
        J[:, 1, 1] = fv * d * iz
        J[:, 1, 2] = -fv * (c * x + d * y) * iz
        return uv, J, front

    def _distort(
        self, x: np.ndarray, y: np.ndarray, jacobian: bool = False
    ) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """Distorted normalised coordinates ``(xd, yd)`` of ``(x, y)`` and, with ``jacobian``, their
        derivative ``[[a, b], [c, d]] = d(xd, yd) / d(x, y)`` as ``(a, b, c, d)`` (else None)."""
        if self.distortion_model == "none":
            return x, y, ((1.0, 0.0, 0.0, 1.0) if jacobian else None)
        if self.distortion_model == "radtan":
            k1, k2, p1, p2, k3 = self.D
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            if not jacobian:
                return xd, yd, None
            dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            a = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            b = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            d = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            return xd, yd, (a, b, b, d)
        k1, k2, k3, k4 = self.D
        r = np.hypot(x, y)
        th = np.arctan(r)
        th2 = th * th
        thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        # below r ~ 1e-8, arctan(r) and the polynomial round to r and 1: s is exactly 1 there
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        xd, yd = x * s, y * s
        if not jacobian:
            return xd, yd, None
        dthd = 1 + th2 * (3 * k1 + th2 * (5 * k2 + th2 * (7 * k3 + th2 * 9 * k4)))
        ok = r > 1e-9
        rs = np.where(ok, r, 1.0)
        # ds/dr / r, finite as r -> 0 (s is even in r); below 1e-9 the difference would be rounding noise
        dsr = np.where(ok, (dthd / (1 + rs * rs) * rs - thd) / rs**3, 0.0)
        b = x * y * dsr
        return xd, yd, (s + x * x * dsr, b, b, s + y * y * dsr)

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

    def undistort_fast(self, uv: np.ndarray, iterations: int = 8) -> np.ndarray:
        """Normalised coordinates ``(N, 2)`` of pixels ``(N, 2)``: vectorised Newton on :meth:`project_jacobian`.

        Much faster than ``cv2.undistortPoints`` with a tight criterion on millions of points; converges to
        1e-10 in a few steps for lenses of moderate distortion.
        """
        fu, fv, pu, pv = self.intrinsics
        target = np.asarray(uv, dtype=np.float64)
        xy = np.stack([(target[:, 0] - pu) / fu, (target[:, 1] - pv) / fv], axis=1)
        for _ in range(iterations):
            p = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
            u, J, _ = self.project_jacobian(p)
            A = J[:, :, :2]  # at z = 1 the first two columns are d uv / d (x, y)
            e = target - u
            det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
            xy = (
                xy
                + np.stack(
                    [
                        A[:, 1, 1] * e[:, 0] - A[:, 0, 1] * e[:, 1],
                        -A[:, 1, 0] * e[:, 0] + A[:, 0, 0] * e[:, 1],
                    ],
                    axis=1,
                )
                / det[:, None]
            )
        return xy

    def undistort_start(self, uv: np.ndarray) -> np.ndarray:
        """Normalised coordinates ``(N, 2)`` of pixels ``(N, 2)``, good enough to triangulate a start from
        (which a refinement in pixels then corrects).

        radtan: OpenCV's fixed-point iteration, 8 rounds (4x faster than two Newton steps of
        :meth:`undistort_fast` on 1.9 M pixels; 1e-7 px off at the corners of the simulator's lens, more
        on a wide one, which only moves the start). Other models: two steps of :meth:`undistort_fast`.
        """
        if self.distortion_model != "radtan" or len(uv) == 0:
            return self.undistort_fast(uv, iterations=2)
        return self.undistort_normalized(uv, iterations=8)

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
