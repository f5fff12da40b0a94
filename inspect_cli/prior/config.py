"""Options of the elevation prior: ``PriorConfig`` and the ROI used when none is given."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ParameterError

DEFAULT_ROI = (-15.0, 15.0, -15.0, 15.0)
"""ROI when neither the config nor site.yaml gives one: the arm's reach (about 10 m) and some margin."""


@dataclass(frozen=True)
class PriorConfig:
    """Options of the elevation prior (defaults and their reasons in docs/prior.md)."""

    cell_size_m: float = 0.10
    """Edge of one square cell. The paper runs 0.40 m for excavation planning; 0.10 m seeds the survey."""
    Q_u_m2: float = 0.0025
    """Q_u of equation (1): variance of a cell reset to the bucket tip's elevation (tip accuracy, teeth)."""
    Q_w_m2_per_s: float = 1e-6
    """Q_w of equation (1), per second: how fast an untouched cell may drift (micro-landslips)."""
    C_per_m2: float = 1000.0
    """C of equation (2): variance growth with horizontal distance from the cell centre. About
    tan(max slope)^2 / v: 1000 /m2 allows a 45 degree slope at 3 cm range noise."""
    window_s: float = 0.2
    """Time window over which points are aggregated before one MAP update (the paper's 5 Hz map)."""
    gate: float = 3.0
    """Reject a point whose residual to the cell mean exceeds this many sigma (cell and point combined)."""
    gate_inflate: float = 1.0
    """A cell's variance grows by this factor for each point gated out *below* its mean, so a cell that locked
    onto dust, or onto ground that has since gone, reopens within a few scans (ETH elevation_mapping's
    multi-height noise idea, made relative). Points gated out above the mean (dust, falling soil) never
    inflate: the LiDAR cannot see through the ground, but it can see through dust."""
    roi: tuple[float, float, float, float] | None = None
    """Region of interest ``(xmin, xmax, ymin, ymax)`` in the vehicle frame; the grid covers it. None: the
    site's ``roi_vehicle_m`` (site.yaml) when it has one, else ``DEFAULT_ROI``."""
    range_sigma_m: float | None = None
    """Override of every LiDAR's 1-sigma range noise (default: ``rig.lidars[...].range_sigma_m``)."""
    fill: str = "linear"
    """Gap filling for seeding: ``linear`` (Delaunay interpolation inside the hull of observed cells) or ``none``."""
    fill_slope: float = 0.5
    """Sigma of a filled cell grows by this many metres per metre of distance to the nearest observed cell."""
    despike_m: float | None = 0.3
    """After fusion, clear cells standing more than this above the median of their observed 5x5
    neighbours: dust in mid-air over ground no ray reached. Only upward: the LiDAR sees no point below
    the surface. 0.3 m passes a 45 degree slope at 0.1 m cells. None: keep every cell."""
    min_count: int = 2
    """After fusion, cells holding fewer points are cleared: a cell seen by one return only cannot gate
    it (in the simulator these are sky returns of dust, metres above unseen ground). They are filled."""
    body_margin_m: float = 0.2
    """Padding added to every body box. Returns from the machine lie on the box faces and the range
    noise scatters half of them outward; 0.2 m is 3 sigma of 3 cm range noise plus a 0.1 degree arm
    IMU error at 9 m, with slack for the boxes being boxes. (Swing errors move LiDARs and boxes alike.)"""
    min_range_m: float = 0.3
    """Returns closer than this to the sensor are invalid (drivers write zeros for no return); counted as ``nan``."""

    def validate(self) -> PriorConfig:
        """Raise ParameterError when a value is out of range; it names the field (``PriorConfig.<field>``)."""
        checks = {
            "cell_size_m": self.cell_size_m > 0,
            "Q_u_m2": self.Q_u_m2 > 0,
            "Q_w_m2_per_s": self.Q_w_m2_per_s >= 0,
            "C_per_m2": self.C_per_m2 >= 0,
            "window_s": self.window_s > 0,
            "gate": self.gate > 0,
            "gate_inflate": self.gate_inflate >= 0,
            "fill_slope": self.fill_slope >= 0,
            "min_range_m": self.min_range_m >= 0,
            "body_margin_m": self.body_margin_m >= 0,
            "min_count": self.min_count >= 1,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not ok or not math.isfinite(float(value)):
                raise _out_of_range(name, f"{value!r} is out of range")
        roi = self.roi if self.roi is not None else DEFAULT_ROI
        if len(roi) != 4 or not (roi[0] < roi[1] and roi[2] < roi[3]):
            raise _out_of_range("roi", f"expected xmin,xmax,ymin,ymax with min < max, got {self.roi!r}")
        if self.range_sigma_m is not None and not (
            math.isfinite(self.range_sigma_m) and self.range_sigma_m > 0
        ):
            raise _out_of_range("range_sigma_m", f"{self.range_sigma_m!r} must be finite and > 0")
        if self.despike_m is not None and not self.despike_m > 0:
            raise _out_of_range("despike_m", f"{self.despike_m!r} must be > 0 (or none)")
        if self.fill not in ("linear", "none"):
            raise _out_of_range("fill", f"{self.fill!r} is not one of linear, none")
        cells = (roi[1] - roi[0]) * (roi[3] - roi[2]) / self.cell_size_m**2
        if cells > 5e7:
            raise ParameterError(
                f"PriorConfig.roi/PriorConfig.cell_size_m: {cells:.3g} cells is too many (at most 5e7); "
                "enlarge PriorConfig.cell_size_m or shrink PriorConfig.roi",
                parameter="roi",
            )
        return self


def _out_of_range(name: str, detail: str) -> ParameterError:
    return ParameterError(f"PriorConfig.{name}: {detail}", parameter=name)
