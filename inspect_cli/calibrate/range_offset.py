"""Whether a LiDAR's range offset is taken from a capture: the MAP estimate with a prior at the spec.

A constant range offset trades against translation along the viewing direction, so a capture whose
board poses or patches do not separate the two gives an offset that moves the extrinsic by its own
error. With 10^4-10^5 points every significance test (F-test, AIC) accepts the offset, because the
residuals barely change either way; what matters is how well the capture pins it. So the offset is the
maximum a posteriori estimate under a Gaussian prior at the spec's value (the rig's ``range_offset_m``,
0 unless it states one) with the spec's 1-sigma: the capture's estimate ``o`` with its 1-sigma ``s``
(pose-clustered / jackknife for l2c, per-step scatter for l2l: the honest ones, not the point-count
formal ``s``) moves the offset from the spec by the weight ``w = s0^2 / (s0^2 + s^2)`` of the way.
A capture that pins the offset (``s << s0``) keeps its estimate; one that does not keeps about the spec.

The spec's 1-sigma is a datasheet figure (range accuracy; 2-3 cm for typical automotive units):
:data:`DEFAULT_PRIOR_SIGMA_M` unless the calibration config sets one per LiDAR. It belongs with the
rig's noise figures (``lidars.<name>``) once the rig schema has a field for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_PRIOR_SIGMA_M = 0.02
"""1-sigma of a LiDAR's range offset about its spec value when nothing states one (typical automotive
datasheet range accuracy, 2-3 cm)."""


@dataclass(frozen=True)
class OffsetPrior:
    """What is known of a LiDAR's range offset before the capture."""

    offset_m: float
    """The spec's value (the rig's ``range_offset_m``)."""
    sigma_m: float
    """Its 1-sigma (datasheet range accuracy)."""


@dataclass(frozen=True)
class OffsetMAP:
    """The range offset kept: the capture's estimate combined with the prior."""

    offset_m: float
    sigma_m: float
    """Posterior 1-sigma."""
    weight: float
    """Share of the way from the prior to the capture's estimate (0: the spec kept, 1: the estimate)."""


def prior_sigma_m(lidar: str, default_m: float, by_lidar: tuple[tuple[str, float], ...]) -> float:
    """The spec's 1-sigma of ``lidar``'s range offset: its entry in ``by_lidar``, else ``default_m``."""
    return float(dict(by_lidar).get(lidar, default_m))


def map_offset(estimate_m: float, sigma_m: float, prior: OffsetPrior) -> OffsetMAP:
    """The MAP range offset from the capture's estimate (Gaussian, 1-sigma ``sigma_m``) and the prior.

    A non-finite or zero ``sigma_m`` is taken as "the capture does not measure it" / "exactly measured".
    """
    s0_2 = prior.sigma_m**2
    s_2 = sigma_m**2 if np.isfinite(sigma_m) else np.inf
    if not np.isfinite(estimate_m) or s_2 == np.inf:
        return OffsetMAP(prior.offset_m, prior.sigma_m, 0.0)
    if s0_2 == 0.0:
        return OffsetMAP(prior.offset_m, 0.0, 0.0)
    w = s0_2 / (s0_2 + s_2)
    return OffsetMAP(
        float(prior.offset_m + w * (estimate_m - prior.offset_m)), float(np.sqrt(w * s_2)), float(w)
    )


def why(kept: OffsetMAP, estimate_m: float, sigma_m: float, prior: OffsetPrior) -> str:
    """One sentence for the report and the log: which offset was kept and why."""
    if kept.weight >= 0.9:
        what = "the capture pins it: the estimate is kept"
    elif kept.weight <= 0.5:
        what = "the capture does not determine it: about the rig's value is kept"
    else:
        what = "the capture measures it only partly: the MAP estimate lies between"
    return (
        f"range offset {100 * estimate_m:.2f} +- {100 * sigma_m:.2f} cm from the capture, the rig's "
        f"{100 * prior.offset_m:.2f} +- {100 * prior.sigma_m:.2f} cm: {what} "
        f"({100 * kept.offset_m:.2f} +- {100 * kept.sigma_m:.2f} cm, {100 * kept.weight:.0f} % of the way "
        "from the rig's value to the estimate)"
    )
