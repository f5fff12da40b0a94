"""Settings of the bundle adjustment: :class:`BAConfig`, its step-one backends and robust losses."""

from __future__ import annotations

from dataclasses import dataclass

from ...errors import ParameterError

BACKENDS = ("numpy", "gtsam", "pycolmap")
LOSSES = ("huber", "cauchy", "none")


@dataclass(frozen=True)
class BAConfig:
    """Settings of both steps of the bundle adjustment."""

    backend: str = "numpy"
    """Step-one (and full BA) solver: ``numpy`` (Schur-complement LM, default), ``gtsam`` or ``pycolmap``."""
    loss: str = "cauchy"
    """Robust loss on the sigma-normalised residual: ``cauchy``, ``huber`` or ``none``. Cauchy gives gross
    mismatches (tens of sigma) almost no weight, where Huber still lets each pull with ``loss_scale`` sigma."""
    loss_scale: float = 2.0
    """Where the robust loss departs from least squares, in units of each measurement's sigma_px."""
    outlier_gate: float = 5.0
    """An observation whose final normalised residual exceeds this is reported as an outlier (and left out of
    the point covariances); chi-square with 2 DoF exceeds 5^2 with probability 4e-6."""
    max_iterations: int = 15
    """Levenberg-Marquardt iterations of step one / full BA."""
    robust_iterations: int = 5
    """Step-one iterations with robust IRLS weights; after them the observations within ``outlier_gate``
    are kept and solved by plain least squares (quadratic convergence). Step two does the same after
    ``point_robust_iterations`` (:func:`refine_points`)."""
    point_iterations: int = 6
    """Gauss-Newton iterations of step two (point-only)."""
    point_robust_iterations: int = 4
    """Step-two iterations with robust IRLS weights before the gated least squares. Fewer leave points
    with two gross outliers among six views inside the gate (2: 1.6 % of inliers lost and a 12 cm
    elevation standard deviation on the benchmark's dense points; 4: 0.07 % and 4 cm)."""
    pose_points: int = 4000
    """Points sampled for step one of the two-step BA (the paper: thousands suffice)."""
    min_views: int = 3
    """A point needs observations in at least this many frames to be sampled for step one."""
    function_tolerance: float = 1e-5
    """Step one stops when the relative decrease of the cost falls below this."""
    step_tolerance: float = 1e-8
    """... or when the largest pose update is below this (rad / m)."""
    point_tolerance_m: float = 1e-5
    """Step two stops refining a point once its update is below this."""
    chunk_observations: int = 2_000_000
    """Observations processed at once (bounds the memory of the vectorised steps)."""
    seed: int = 0
    """Seed of the step-one point sampling."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ParameterError(f"BAConfig.backend {self.backend!r} is not one of {', '.join(BACKENDS)}")
        if self.loss not in LOSSES:
            raise ParameterError(f"BAConfig.loss {self.loss!r} is not one of {', '.join(LOSSES)}")
        if self.loss_scale <= 0 or self.outlier_gate <= 0:
            raise ParameterError("BAConfig.loss_scale and BAConfig.outlier_gate must be positive")
