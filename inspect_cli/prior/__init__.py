"""LiDAR elevation prior: the real-time 2.5D landscape estimate of the paper's section V.

A regular grid keeps, per cell, the MAP mean elevation and its variance (infinite = never observed).
LiDAR scans are posed into the map frame with the joint readings, points on the excavator's own body
(boxes around cabin, boom, stick and bucket) are dropped, and the rest are fused per time window:

- process model, equation (1): cells the bucket tip swept below the current ground level reset to the
  tip's elevation with variance ``Q_u``; every other observed cell drifts, variance ``+ Q_w * dt``;
- measurement model, equation (2): a point at horizontal distance ``d`` from its cell centre measures
  the cell's elevation with variance ``(1 + C d^2) v``, ``v`` the LiDAR's range variance;
- the update is the information form of the Kalman/MAP update, summed per cell with ``np.bincount``;
  points far outside the cell's current uncertainty (dust, falling soil) are gated out, and each
  gated point inflates the cell's variance a little so that a real change eventually gets through
  (the "multi-height noise" of ETH's elevation_mapping).

The map frame is the vehicle frame, or the site frame (``site.yaml`` ``T_site_vehicle``) when the site
has a CRS. ``fuse`` is the pure in-memory core; ``run`` reads a site, streams its scans window by window
and writes the DEM (docs/prior.md).

Modules, in the order the data flows: ``config`` (PriorConfig), ``scans`` (poses, cutting edge, one
scan's points), ``body`` (the excavator's own returns), ``elevation_map`` (the map's state),
``fusion`` (the filter and ``fuse``), ``cleanup`` (despike, gap filling), ``run`` and ``result``.
"""

from .body import body_mask
from .cleanup import despike, fill_gaps
from .config import DEFAULT_ROI, PriorConfig
from .elevation_map import ElevationMap
from .fusion import FuseStats, fuse
from .result import REJECT_REASONS, PriorResult
from .run import run
from .scans import SENSORS

__all__ = [
    "DEFAULT_ROI",
    "REJECT_REASONS",
    "SENSORS",
    "ElevationMap",
    "FuseStats",
    "PriorConfig",
    "PriorResult",
    "body_mask",
    "despike",
    "fill_gaps",
    "fuse",
    "run",
]
