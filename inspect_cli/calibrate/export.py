"""Export the stereo calibration of a rig to other tools' formats.

The pair is the rig's stereo pair (``stereo`` in rig.yaml; ``left``, ``right`` on the simulated rig):
its reference camera first, the other second.

- ``kalibr``: a Kalibr camchain YAML (``cam0`` = reference, ``cam1`` = other with ``T_cn_cnm1`` =
  ``T_<other>_<reference>``, e.g. ``T_right_left``).
- ``opencv``: a cv::FileStorage YAML with K1 D1 K2 D2 R T (stereoCalibrate's outputs) and R1 R2 P1 P2 Q
  of ``stereoRectify``.
- ``ros``: two camera_info YAMLs (``<camera>.yaml`` each, camera_calibration_parsers layout) with
  rectification and projection matrices from ``stereoRectify``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..camera import stereo_rectify
from ..errors import ParameterError
from ..io.atomic import atomic_dir, atomic_path
from ..rig import Rig, atomic_write_text, load_rig

log = logging.getLogger(__name__)

FORMATS = ("kalibr", "opencv", "ros")


@dataclass(frozen=True)
class ExportResult:
    format: str
    paths: tuple[Path, ...]

    def summary(self) -> dict:
        return {"format": self.format, "files": [str(p) for p in self.paths]}


def _pair(rig: Rig) -> tuple[str, str, np.ndarray]:
    """The stereo pair's reference and other camera and ``T_<other>_<reference>``."""
    rig.needs("export", stereo=True)
    ref, other = rig.stereo_pair
    return ref, other, rig.T_frames(other, ref)


def _rectify(rig: Rig):
    ref, other, T = _pair(rig)
    r = stereo_rectify(rig.camera(ref), rig.camera(other), T)
    return r.R1, r.R2, r.P1, r.P2, r.Q


def to_kalibr(rig: Rig) -> dict:
    ref, other, T_other_ref = _pair(rig)
    out = {}
    for i, name in enumerate((ref, other)):
        c = rig.camera(name)
        d = list(c.distortion_coeffs)
        if c.distortion_model == "radtan":
            if len(d) == 5 and abs(d[4]) > 0:
                log.warning(
                    "camera '%s': k3 = %.3g is dropped: Kalibr's radtan has k1 k2 p1 p2 only", name, d[4]
                )
            d = d[:4]
        cam = {
            "camera_model": "pinhole",
            "intrinsics": [float(v) for v in c.intrinsics],
            "distortion_model": c.distortion_model,
            "distortion_coeffs": [float(v) for v in d],
            "resolution": [int(v) for v in c.resolution],
            "rostopic": f"/{name}/image_raw",
        }
        if i == 1:
            cam["T_cn_cnm1"] = [[float(v) for v in row] for row in T_other_ref]
            cam["cam_overlaps"] = [0]
        else:
            cam["cam_overlaps"] = [1]
        out[f"cam{i}"] = cam
    return out


def _write_opencv(rig: Rig, path: Path) -> None:
    import cv2

    ref, other, T = _pair(rig)
    L, Rc = rig.camera(ref), rig.camera(other)
    R1, R2, P1, P2, Q = _rectify(rig)
    with atomic_path(path) as tmp:
        # FileStorage picks the format from the name, so the temporary file keeps the .yaml suffix.
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        fs.write("image_width", L.width)
        fs.write("image_height", L.height)
        fs.write("distortion_model", L.distortion_model)
        for k, v in {
            "K1": L.K,
            "D1": L.D,
            "K2": Rc.K,
            "D2": Rc.D,
            "R": T[:3, :3],
            "T": T[:3, 3].reshape(3, 1),
            "R1": R1,
            "R2": R2,
            "P1": P1,
            "P2": P2,
            "Q": Q,
        }.items():
            fs.write(k, np.asarray(v, np.float64))
        fs.release()


def _ros_info(rig: Rig, name: str, Rr: np.ndarray, P: np.ndarray) -> dict:
    c = rig.camera(name)
    d = [float(v) for v in c.D]

    def m(a):
        a = np.asarray(a, float)
        return {"rows": a.shape[0], "cols": a.shape[1], "data": [float(v) for v in a.ravel()]}

    return {
        "image_width": c.width,
        "image_height": c.height,
        "camera_name": name,
        "camera_matrix": m(c.K),
        "distortion_model": "equidistant" if c.distortion_model == "equidistant" else "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": len(d), "data": d},
        "rectification_matrix": m(Rr),
        "projection_matrix": m(P),
    }


def run(rig_path: str | Path, to: str, out: str | Path | None = None) -> ExportResult:
    """Write the stereo calibration of ``rig_path`` in format ``to`` (kalibr | opencv | ros).

    ``out`` defaults to ``<rig>-camchain.yaml``, ``<rig>-opencv.yaml`` or the folder ``<rig>-ros/``.
    """
    if to not in FORMATS:
        raise ParameterError(f"`to` {to}: choose one of {', '.join(FORMATS)}")
    rig_path = Path(rig_path)
    rig = load_rig(rig_path)
    _pair(rig)
    stem = rig_path.with_suffix("")
    if to == "kalibr":
        p = Path(out) if out else Path(f"{stem}-camchain.yaml")
        atomic_write_text(p, yaml.safe_dump(to_kalibr(rig), sort_keys=False))
        return ExportResult(to, (p,))
    if to == "opencv":
        p = Path(out) if out else Path(f"{stem}-opencv.yaml")
        _write_opencv(rig, p)
        return ExportResult(to, (p,))
    d = Path(out) if out else Path(f"{stem}-ros")
    R1, R2, P1, P2, _ = _rectify(rig)
    ref, other, _ = _pair(rig)
    with atomic_dir(d, force=True) as tmp:
        for name, Rr, P in ((ref, R1, P1), (other, R2, P2)):
            (tmp / f"{name}.yaml").write_text(yaml.safe_dump(_ros_info(rig, name, Rr, P), sort_keys=False))
    return ExportResult(to, (d / f"{ref}.yaml", d / f"{other}.yaml"))


__all__ = ["run", "to_kalibr", "FORMATS", "ExportResult"]
