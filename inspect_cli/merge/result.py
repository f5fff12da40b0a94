"""What ``merge.run`` produced: ``MergeResult``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.dem import Dem
from .coregister import Coregistration


@dataclass(frozen=True)
class MergeResult:
    """The merged survey written to ``out_dir`` (dem.tif, cloud.las, merge.json)."""

    out_dir: Path
    dem: Dem
    """The merged DEM: bands elevation, sigma (CRS units), count (points), station (1-based id)."""
    corrections: np.ndarray
    """(S, 4) per station dx, dy, dz (m) and heading (deg, grid azimuth: clockwise positive)."""
    correction_sigma: np.ndarray
    """(S, 4) their 1-sigma, same units; the stated placement's where the overlaps see nothing."""
    observed: np.ndarray
    """(S, 4) bool: the overlaps observe the parameter (less than half its prior variance unobserved)."""
    covariance: np.ndarray
    """(4S, 4S) covariance of the corrections in m and deg (station by station, dx dy dz heading)."""
    points: int
    """Points in the merged cloud."""
    coregistration: Coregistration
    """The least squares as solved: corrections and covariance in the CRS's units and radians."""
    summary: dict
    """The content of merge.json."""
    warnings: tuple[str, ...] = ()
    """What a user should look at: unchecked stations, corrections beyond the stated sigmas, defaults used."""

    def key_figures(self) -> dict:
        """merge.json's key figures, per station in cm and deg: what the command prints."""
        s = self.summary

        def cm(d: dict) -> list:
            return [None if d[k] is None else round(d[k] * 100, 2) for k in ("dx_m", "dy_m", "dz_m")]

        def stats(d: dict) -> list:
            return [None if d[k] is None else round(d[k], 2) for k in ("median_cm", "std_cm")]

        return {
            "output": str(self.out_dir),
            "crs": s["crs"],
            "cells": s["cells"],
            "shared_cells": s["shared_cells"],
            "points": s["points"],
            "stations": [
                {
                    "name": st["name"],
                    "correction_cm": cm(st["correction"]),
                    "correction_sigma_cm": cm(st["correction_sigma"]),
                    "heading_deg": [
                        round(st["correction"]["heading_deg"], 3),
                        round(st["correction_sigma"]["heading_deg"], 3),
                    ],
                    "unobserved": [k for k, v in st["observed"].items() if not v],
                    "overlap_m2": round(st["overlap_m2"], 2),
                    "residual_before_cm": stats(st["residual_before"]),
                    "residual_after_cm": stats(st["residual_after"]),
                }
                for st in s["stations"]
            ],
            "warnings": s["warnings"],
            "seconds": s["seconds"],
        }
