"""What the mount check reports: its settings, each reference's estimates, and the check of one survey."""

from __future__ import annotations

import math
from dataclasses import dataclass

REFERENCES = ("poses", "prior", "stereo")

COMPONENTS = ("roll_deg", "pitch_deg", "yaw_deg", "x_m", "y_m", "z_m")
"""The mount offset's components: rotations about the cabin axes through the camera's centre, and the
shift of the camera's centre along them."""


@dataclass(frozen=True)
class MountCheckConfig:
    """When an estimated offset counts as a wrong rig."""

    threshold_sigma: float = 3.0
    """An estimate must exceed this many of its sigmas ..."""
    floor_deg: float = 0.2
    """... and this rotation (docs/mount_check.md: a 0.2 deg pitch lifts the far edge of a 6 m wide
    region by 2 cm, and the formal sigmas leave out the prior's spatially correlated errors) ..."""
    floor_m: float = 0.01
    """... or this shift (a third of the tiny sample's 3 cm elevation RMSE with the right rig)."""
    dem_tilt_floor_deg: float = 1.0
    """... or, for the survey's tilt against the prior, this: with the right rig the tiny samples'
    multi-view DEMs lie up to 0.5 deg tilted against their priors (the sweep's placement on the
    readings, the prior's own), beyond their formal sigmas."""
    huber_k: float = 2.0
    """Where the robust fits' Huber loss departs from least squares, in sigmas."""


@dataclass(frozen=True)
class MountEstimate:
    """One component of the offset as one reference saw it."""

    name: str
    """The poses' ``roll_deg``, ``x_m``, ``y_m`` (``COMPONENTS``); the prior's ``dem_tilt_deg``,
    ``dem_tilt_across_deg``, ``dem_offset_m`` (survey minus prior: where a pitch and a vertical shift
    show); the stereo pair's ``stereo_x_deg``, ``stereo_z_deg`` (the right camera turned about the
    left camera's x / z axis)."""
    value: float
    """The estimate, in the unit its name ends with."""
    sigma: float
    """Its 1-sigma from the stated sensor errors (inflated by the fit's scatter when larger)."""
    reference: str
    """Which reference saw it: ``poses``, ``prior`` or ``stereo``."""
    limit: float
    """What the stated errors allow: ``max(threshold_sigma * sigma, floor)``."""

    @property
    def significance(self) -> float:
        """``|value| / sigma``."""
        return abs(self.value) / self.sigma if self.sigma > 0 else math.inf

    @property
    def exceeds(self) -> bool:
        """The estimate lies beyond what the stated sensor errors allow."""
        return abs(self.value) > self.limit

    def describe(self) -> str:
        """``pitch 1.52 deg (+-0.03, 50 sigma)``: centimetres for shifts."""
        label = self.name.rsplit("_", 1)[0]
        if self.name.endswith("_m"):
            return f"{label} {100 * self.value:+.1f} cm (+-{100 * self.sigma:.1f}, {self.significance:.0f} sigma)"
        return f"{label} {self.value:+.2f} deg (+-{self.sigma:.2f}, {self.significance:.0f} sigma)"


@dataclass(frozen=True)
class MountCheck:
    """The mount check of one survey: every estimate, and what no reference could see."""

    estimates: tuple[MountEstimate, ...]
    """Each reference's estimates."""
    unseen: tuple[str, ...]
    """Components no reference of this survey sees (``yaw_deg`` always: a turn about the swing axis is
    the swing encoder's offset, and the prior's heights do not change with it)."""
    rig: str
    """The rig file (or rig name) checked."""
    scatter: dict
    """Reference -> the fit's RMS normalised residual (1 when the stated errors explain the data)."""
    poses_covariance: tuple | None = None
    """(3, 3) covariance of the poses' roll (rad), x and y (m) from their fit alone (the estimates' sigmas
    add the rig's calibration covariance); None without poses (a single pair, under three frames)."""

    @property
    def exceeded(self) -> tuple[MountEstimate, ...]:
        """The estimates beyond what the stated sensor errors allow."""
        return tuple(e for e in self.estimates if e.exceeds)

    def warnings(self) -> list[str]:
        """One line per reference with an estimate beyond the stated errors (none when the rig fits)."""
        out = []
        for ref in REFERENCES:
            bad = [e for e in self.exceeded if e.reference == ref]
            if not bad:
                continue
            what = {
                "poses": "the visual poses against the kinematic ones",
                "prior": "the survey against the LiDAR prior",
                "stereo": "the right camera's tracks against the stereo epipolar lines",
            }[ref]
            tool = "c2c" if ref == "stereo" else "c2c/l2c"
            out.append(
                f"mount check: {what} put the camera off the rig {self.rig}: "
                + ", ".join(e.describe() for e in bad)
                + f"; the stated sensor and calibration errors allow {', '.join(_limit(e) for e in bad)}: recalibrate {tool}"
            )
        return out

    def to_dict(self) -> dict:
        """survey.json's ``mount_check``."""
        return {
            "rig": self.rig,
            "ok": not self.exceeded,
            "estimates": [
                {
                    "name": e.name,
                    "value": e.value,
                    "sigma": e.sigma,
                    "significance": e.significance,
                    "limit": e.limit,
                    "exceeds": e.exceeds,
                    "reference": e.reference,
                }
                for e in self.estimates
            ],
            "unseen": list(self.unseen),
            "scatter": self.scatter,
            "poses_covariance": None
            if self.poses_covariance is None
            else [list(r) for r in self.poses_covariance],
            "warnings": self.warnings(),
        }


def _limit(e: MountEstimate) -> str:
    return f"{100 * e.limit:.1f} cm" if e.name.endswith("_m") else f"{e.limit:.2f} deg"


def make_estimate(
    name: str, value: float, sigma: float, reference: str, config: MountCheckConfig, calib_sigma: float = 0.0
) -> MountEstimate:
    """An estimate with ``sigma`` and the rig's own calibration sigma of the same quantity added, and the
    limit ``config`` allows it (``MountEstimate.limit``)."""
    floor = config.floor_m if name.endswith("_m") else config.floor_deg
    if name.startswith("dem_tilt"):
        floor = config.dem_tilt_floor_deg
    s = math.hypot(sigma, calib_sigma)
    return MountEstimate(name, float(value), float(s), reference, max(config.threshold_sigma * s, floor))
