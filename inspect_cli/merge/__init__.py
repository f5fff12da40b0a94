"""Several stations, one cut: station surveys co-registered on their overlaps and fused (docs/merge.md).

A cut longer than one swing sweep is surveyed from several stations; each station's survey is in the
site CRS with its placement's sigma. Before fusing, every station gets a small rigid correction
(horizontal shift, vertical shift, heading about its centre), estimated jointly for all of them by least
squares on the overlaps with each placement as a prior; what the overlaps cannot observe keeps its prior.
Cells seen by several stations fuse by inverse variance, the placement error they share accounted for.

Modules, in the order the data flows: ``config`` (MergeConfig), ``inputs`` (reading and checking station
surveys), ``correction`` (the rigid correction), ``surface`` (a corrected station sampled at site
points, with its Jacobian), ``overlaps`` (sample points and residuals), ``coregister`` (the joint least
squares and observability), ``fuse`` (the merged DEM), ``cloud`` (the merged LAS), ``run`` and ``result``.
"""

from .config import MergeConfig
from .result import MergeResult
from .run import run

__all__ = ["MergeConfig", "MergeResult", "run"]
