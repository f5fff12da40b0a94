"""LandXML TIN surfaces: writing (used by the simulator).

LandXML stores points as "northing easting elevation", i.e. y x z; faces list 1-based point ids.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from .io.atomic import atomic_path

NS_12 = "http://www.landxml.org/schema/LandXML-1.2"


def write_landxml(
    path: str | os.PathLike,
    surfaces: dict[str, tuple[np.ndarray, np.ndarray]],
    linear_unit: str = "meter",
    crs: str | None = None,
) -> Path:
    """Write TIN surfaces ``{name: (points (N, 3) as x y z, faces (M, 3) 0-based)}`` as LandXML 1.2."""
    path = Path(path)
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<LandXML xmlns="{NS_12}" version="1.2">',
        "  <Units>",
        f'    <Metric areaUnit="squareMeter" linearUnit="{linear_unit}" volumeUnit="cubicMeter" '
        'temperatureUnit="celsius" pressureUnit="milliBars" angularUnit="decimal degrees" directionUnit="decimal degrees"/>'
        if linear_unit == "meter"
        else f'    <Imperial areaUnit="squareFoot" linearUnit="{linear_unit}" volumeUnit="cubicFeet" '
        'temperatureUnit="fahrenheit" pressureUnit="inHG" angularUnit="decimal degrees" directionUnit="decimal degrees"/>',
        "  </Units>",
    ]
    if crs:
        out.append(f'  <CoordinateSystem epsgCode="{escape(crs.split(":")[-1])}" name="{escape(crs)}"/>')
    out.append('  <Application name="inspect" desc="inspect simulate"/>')
    out.append("  <Surfaces>")
    for name, (pts, faces) in surfaces.items():
        out.append(f'    <Surface name="{escape(name)}">')
        out.append('      <Definition surfType="TIN">')
        out.append("        <Pnts>")
        # LandXML writes northing (y) before easting (x).
        out.extend(f'          <P id="{i + 1}">{p[1]:.4f} {p[0]:.4f} {p[2]:.4f}</P>' for i, p in enumerate(pts))
        out.append("        </Pnts>")
        out.append("        <Faces>")
        out.extend(f"          <F>{f[0] + 1} {f[1] + 1} {f[2] + 1}</F>" for f in faces)
        out.append("        </Faces>")
        out.append("      </Definition>")
        out.append("    </Surface>")
    out.append("  </Surfaces>")
    out.append("</LandXML>")
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return path
