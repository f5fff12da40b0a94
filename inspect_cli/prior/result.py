"""What ``run`` produced: ``PriorResult`` and its JSON summary."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .elevation_map import ElevationMap

REJECT_REASONS = ("body", "gate", "nan", "roi")
"""Why a point was dropped: the keys of ``PriorResult.rejected``."""


@dataclass(frozen=True)
class PriorResult:
    """What ``run`` produced and wrote."""

    map: ElevationMap
    paths: tuple[Path, ...]
    frame: str
    """``vehicle`` or ``site``."""
    crs: str | None
    roi: tuple
    """ROI used ``(xmin, xmax, ymin, ymax)``, vehicle frame."""
    scans: int
    scans_empty: int
    scans_outside_roi: int
    points_in: int
    points_used: int
    rejected: dict = field(default_factory=dict)
    """Points dropped by reason: ``body``, ``gate``, ``nan``, ``roi``."""
    cells_cleared: int = 0
    """Cells fused but then cleared as spikes or for holding fewer than ``min_count`` points."""
    seconds: float = 0.0
    timing_s: dict = field(default_factory=dict)
    """Wall time of ``read``, ``pose``, ``fuse``, ``fill``, ``write``."""
    warnings: tuple[str, ...] = ()

    @property
    def points_per_s(self) -> float:
        """Fusion rate: points entering the filter per second of filter time."""
        t = self.timing_s.get("fuse", 0.0)
        return (
            (self.points_in - self.rejected.get("nan", 0) - self.rejected.get("body", 0)) / t
            if t > 0
            else float("nan")
        )

    def summary(self) -> dict:
        m = self.map
        obs = m.observed
        sig = m.sigma()[obs]
        return {
            "output": [str(p) for p in self.paths],
            "frame": self.frame,
            "crs": self.crs,
            "roi": list(self.roi),
            "grid": m.grid.to_dict(),
            "cells": int(m.grid.nx * m.grid.ny),
            "observed_cells": int(obs.sum()),
            "filled_cells": int(m.filled.sum()),
            "cleared_cells": self.cells_cleared,
            "coverage": float(obs.mean()),
            "sigma_median_m": float(np.median(sig)) if sig.size else None,
            "scans": self.scans,
            "scans_empty": self.scans_empty,
            "scans_outside_roi": self.scans_outside_roi,
            "points_in": self.points_in,
            "points_used": self.points_used,
            "points_rejected": dict(self.rejected),
            "points_per_s": self.points_per_s,
            "end_to_end_points_per_s": self.points_in / self.seconds if self.seconds > 0 else None,
            "seconds": self.seconds,
            "timing_s": dict(self.timing_s),
            "warnings": list(self.warnings),
        }
