"""``MergeConfig``: how station surveys are co-registered and fused (docs/merge.md).

Lengths are in metres; the stages convert them to the CRS's units (``SiteCRS.metres_per_unit``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError


@dataclass(frozen=True)
class MergeConfig:
    """Parameters of ``inspect merge``; the defaults are those of docs/merge.md."""

    cell_m: float | None = None
    """Edge of the merged DEM's cells, m; None: the finest station's cell."""
    default_sigma_horizontal_m: float = 0.02
    """1-sigma of a station's horizontal placement (per axis) when survey.json states none, m."""
    default_sigma_vertical_m: float = 0.03
    """1-sigma of a station's vertical placement when survey.json states none, m."""
    default_sigma_heading_deg: float = 0.1
    """1-sigma of a station's heading when survey.json states none, deg."""
    iterations: int = 10
    """Most Gauss-Newton steps of the co-registration (each resamples with the current corrections)."""
    tolerance: float = 0.01
    """Stop when no correction moves more than this fraction of its prior sigma in a step."""
    min_overlap_m2: float = 1.0
    """Overlaps smaller than this are not used: too small to check a station, m2."""
    max_overlap_samples: int = 20000
    """Most sample points per overlap (a regular subset of its cells beyond that)."""
    correlation_length_m: float = 0.25
    """DEM errors are correlated over patches: residuals closer than this count as one observation, m."""
    gradient_window_m: float = 0.5
    """Box the elevation is smoothed over before its gradient is taken, m (cell noise would fake slopes)."""
    min_information_ratio: float = 1.0
    """A direction is observed when the overlaps give it at least this many times the prior's information."""
    huber_k: float = 3.0
    """Residuals beyond this many robust sigmas are down-weighted (excavation between stations, spikes)."""
    warn_sigmas: float = 3.0
    """A correction beyond this many sigmas of the stated placement is a warning."""
    chunk_points: int = 1_000_000
    """Points read, corrected and written at a time when merging the clouds."""

    def __post_init__(self) -> None:
        positive = {
            "default_sigma_horizontal_m": self.default_sigma_horizontal_m,
            "default_sigma_vertical_m": self.default_sigma_vertical_m,
            "default_sigma_heading_deg": self.default_sigma_heading_deg,
            "correlation_length_m": self.correlation_length_m,
            "gradient_window_m": self.gradient_window_m,
            "huber_k": self.huber_k,
            "warn_sigmas": self.warn_sigmas,
            "tolerance": self.tolerance,
        }
        if self.cell_m is not None:
            positive["cell_m"] = self.cell_m
        for name, v in positive.items():
            if not v > 0:
                raise ParameterError(f"{name} must be > 0, got {v}", name)
        for name, v in (
            ("iterations", self.iterations),
            ("max_overlap_samples", self.max_overlap_samples),
            ("chunk_points", self.chunk_points),
        ):
            if int(v) != v or v < 1:
                raise ParameterError(f"{name} must be a whole number >= 1, got {v}", name)
        if self.min_overlap_m2 < 0 or self.min_information_ratio < 0:
            raise ParameterError("min_overlap_m2 and min_information_ratio must be >= 0", "min_overlap_m2")
