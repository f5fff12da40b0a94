"""Features and batched affine KLT tracking seeded by the LiDAR prior (paper section VII).

One module per job: :mod:`.features` (FAST corners with grid bucketing, the image-bounds test),
:mod:`.sampling` (image pyramids and the batched bilinear sampling of many patches), :mod:`.affine`
(the batched affine KLT: templates, the inverse-compositional Gauss-Newton and the forward-backward
check), :mod:`.prior_guess` (the prior surface and the initial guess it gives: a feature's ray meets
the prior, its tangent plane gives the predicted affine warp). This package re-exports their public
names as ``klt.NAME``.

Pixel convention: pixel (0, 0) is the centre of the top-left pixel; pyramid level ``l`` maps a
level-0 position ``x`` to ``(x + 0.5) / 2**l - 0.5``.
"""

from __future__ import annotations

from .affine import KltConfig, KltResult, Template, templates, track, track_fb
from .features import bucket, detect_fast, in_image
from .prior_guess import (
    EDGE_PAD_CELLS,
    PriorSurface,
    RefRays,
    TangentPoints,
    predict,
    predict_tangent,
    project_vehicle,
    rays_vehicle,
    ref_rays,
    tangent_points,
)
from .sampling import REMAP_MAX_ROWS, pyramid, sample, to_level

__all__ = [
    "EDGE_PAD_CELLS",
    "REMAP_MAX_ROWS",
    "KltConfig",
    "KltResult",
    "PriorSurface",
    "RefRays",
    "TangentPoints",
    "Template",
    "bucket",
    "detect_fast",
    "in_image",
    "predict",
    "predict_tangent",
    "project_vehicle",
    "pyramid",
    "rays_vehicle",
    "ref_rays",
    "sample",
    "tangent_points",
    "templates",
    "to_level",
    "track",
    "track_fb",
]
