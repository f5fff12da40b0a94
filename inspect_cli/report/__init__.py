"""The report stage: as-built vs design (see docs/report.md).

``run(asbuilt, design, out_dir, ReportConfig(...)) -> ReportResult`` writes report.html, deviation.png,
deviation.tif, summary.json, hotspots.csv and hotspots.geojson; ``verdict_lines(result)`` is the verdict
block for a terminal.
"""

from .config import ReportConfig, ReportResult
from .run import key_figures, load_asbuilt, run
from .terminal import verdict_lines

__all__ = ["ReportConfig", "ReportResult", "key_figures", "load_asbuilt", "run", "verdict_lines"]
