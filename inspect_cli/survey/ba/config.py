"""Settings of the bundle adjustment: :class:`BAConfig`, its step-one backends and robust losses, and
:class:`PointRefineConfig` (step two, one point at a time)."""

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
    workers: int | None = None
    """Threads of step two (triangulation and point refinement); ``None`` takes the machine's cores, at
    most 4 (one below 200 k observations)."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ParameterError(f"BAConfig.backend {self.backend!r} is not one of {', '.join(BACKENDS)}")
        if self.loss not in LOSSES:
            raise ParameterError(f"BAConfig.loss {self.loss!r} is not one of {', '.join(LOSSES)}")
        if self.loss_scale <= 0 or self.outlier_gate <= 0:
            raise ParameterError("BAConfig.loss_scale and BAConfig.outlier_gate must be positive")

    def point_refine(self, iterations: int | None = None) -> PointRefineConfig:
        """The settings of step two (:func:`refine_points`) this configuration implies.

        Parameters
        ----------
        iterations : int, optional
            Gauss-Newton iterations; ``point_iterations`` when omitted (0: one evaluation at the start,
            as the full BA's covariance pass).
        """
        return PointRefineConfig(
            iterations=self.point_iterations if iterations is None else iterations,
            loss=self.loss,
            loss_scale=self.loss_scale,
            outlier_gate=self.outlier_gate,
            tolerance_m=self.point_tolerance_m,
            chunk_observations=self.chunk_observations,
            robust_iterations=self.point_robust_iterations,
            workers=self.workers,
        )


@dataclass(frozen=True)
class PointRefineConfig:
    """Settings of step two, the point-only bundle adjustment (:func:`refine_points`)."""

    iterations: int = 6
    """Gauss-Newton iterations per point."""
    loss: str = "cauchy"
    """Robust loss on the sigma-normalised residual: ``cauchy``, ``huber`` or ``none`` (see :class:`BAConfig`)."""
    loss_scale: float = 2.0
    """Where the robust loss departs from least squares, in units of each measurement's sigma_px."""
    outlier_gate: float = 5.0
    """Final normalised residual above which an observation is an outlier."""
    tolerance_m: float = 1e-5
    """A point stops iterating once its update is below this."""
    chunk_observations: int = 2_000_000
    """Observations processed at once, at most (a chunk holds whole points)."""
    robust_iterations: int = 4
    """Iterations with robust (IRLS) weights before the gated least squares."""
    clean_sigma: float = 3.0
    """Points whose every normalised residual is below this after the first robust pass leave the robust
    phase early (they have no outlier); the rest continue it."""
    workers: int | None = None
    """Threads over the chunks; ``None`` takes the machine's cores, at most 4 (one below 200 k
    observations); 1 runs in the caller's thread."""
    settle_m: float = 2e-3
    """A clean point (see ``clean_sigma``) whose first step is below this has converged and is not
    evaluated again (its covariance comes from the first pass); 0 evaluates every point again after the
    robust phase."""

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ParameterError(f"PointRefineConfig.loss {self.loss!r} is not one of {', '.join(LOSSES)}")
        if self.loss_scale <= 0 or self.outlier_gate <= 0:
            raise ParameterError(
                "PointRefineConfig.loss_scale and PointRefineConfig.outlier_gate must be positive"
            )
        if self.iterations < 0 or self.robust_iterations < 0:
            raise ParameterError(
                "PointRefineConfig.iterations and PointRefineConfig.robust_iterations must be >= 0"
            )
