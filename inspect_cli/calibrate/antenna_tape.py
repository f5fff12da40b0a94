"""The GNSS antenna's lever arm measured on the machine (tape or total station): antenna_tape.yaml.

A swing cannot see the antenna's height on the cabin, and it goes 1:1 into the survey's elevation
(docs/calibration.md, observability). What the user measures, in metres, in the vehicle's frame
(x forward, y left, z up; origin on the swing axis at the track plane), cabin at swing 0::

    antenna: gnss            # the antenna (rig.yaml gnss), default gnss
    height_m: 3.112          # phase centre above the track plane under the swing axis
    height_sigma_m: 0.01     # 1-sigma of that measurement
    x_m: -1.60               # optional: the horizontal lever arm (a total station gives it)
    y_m: -0.90
    xy_sigma_m: 0.005        # needed with x_m / y_m

``height_m`` is to the antenna's phase centre: the tape reaches its reference point, and the data sheet's
phase-centre offset is added.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..errors import InputDataError

KEYS = ("antenna", "height_m", "height_sigma_m", "x_m", "y_m", "xy_sigma_m")
"""What antenna_tape.yaml may hold."""


@dataclass(frozen=True)
class AntennaTape:
    """The antenna's lever arm components measured on the machine, m."""

    path: Path
    antenna: str
    """The rig's GNSS antenna measured."""
    height_m: float
    """Phase centre above the track plane under the swing axis (``T_cabin_gnss``'s z)."""
    height_sigma_m: float
    """1-sigma of ``height_m``."""
    x_m: float | None = None
    """``T_cabin_gnss``'s x at swing 0, or None (not measured)."""
    y_m: float | None = None
    """``T_cabin_gnss``'s y, or None."""
    xy_sigma_m: float | None = None
    """1-sigma of ``x_m`` and ``y_m`` each."""

    def summary(self) -> dict:
        return {k: (str(v) if k == "path" else v) for k, v in self.__dict__.items()}


def _num(d: dict, key: str, path: Path, positive: bool = False) -> float:
    v = d[key]
    try:
        f = float(v)
    except (TypeError, ValueError) as err:
        raise InputDataError(f"{path}: {key} is {v!r}, not a number in metres") from err
    if not math.isfinite(f) or isinstance(v, bool):
        raise InputDataError(f"{path}: {key} is {v!r}; give a finite number in metres")
    if positive and f <= 0:
        raise InputDataError(f"{path}: {key} must be > 0 (it is {f:g})")
    return f


def read_tape(path: str | Path) -> AntennaTape:
    """antenna_tape.yaml (module docstring); anything missing, unknown, NaN or non-positive sigma is an InputDataError."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"antenna tape file not found: {path}")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise InputDataError(f"{path}: not YAML ({err})") from err
    if not isinstance(d, dict):
        raise InputDataError(f"{path}: expected a mapping with height_m and height_sigma_m")
    unknown = sorted(set(d) - set(KEYS))
    if unknown:
        raise InputDataError(f"{path}: unknown keys {', '.join(unknown)} (known: {', '.join(KEYS)})")
    for k in ("height_m", "height_sigma_m"):
        if k not in d:
            raise InputDataError(f"{path}: {k} is missing (the antenna's taped height and its 1-sigma, m)")
    xy = [k for k in ("x_m", "y_m") if k in d]
    if xy and ("xy_sigma_m" not in d or len(xy) != 2):
        raise InputDataError(f"{path}: x_m and y_m go together, with xy_sigma_m (their 1-sigma, m)")
    return AntennaTape(
        path,
        str(d.get("antenna", "gnss")),
        _num(d, "height_m", path),
        _num(d, "height_sigma_m", path, positive=True),
        _num(d, "x_m", path) if xy else None,
        _num(d, "y_m", path) if xy else None,
        _num(d, "xy_sigma_m", path, positive=True) if xy else None,
    )
