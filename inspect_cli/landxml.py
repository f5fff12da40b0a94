"""LandXML TIN surfaces: writing (used by the simulator) and safe reading (defusedxml).

LandXML stores points as "northing easting elevation", i.e. y x z; faces list 1-based point ids.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from .errors import InputDataError
from .io.atomic import atomic_path

log = logging.getLogger(__name__)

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
        out.extend(
            f'          <P id="{i + 1}">{p[1]:.4f} {p[0]:.4f} {p[2]:.4f}</P>' for i, p in enumerate(pts)
        )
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


# --- reading ------------------------------------------------------------------------------------

#: LandXML schema namespaces we read; the element names we use are the same in all of them.
KNOWN_NAMESPACES = (
    "http://www.landxml.org/schema/LandXML-1.0",
    "http://www.landxml.org/schema/LandXML-1.1",
    NS_12,
)

#: Metres per LandXML ``linearUnit`` (LandXML 1.2 schema enumeration ``linearUnit``).
LINEAR_UNITS_M = {
    "meter": 1.0,
    "millimeter": 1e-3,
    "centimeter": 1e-2,
    "kilometer": 1e3,
    "foot": 0.3048,
    "USSurveyFoot": 1200.0 / 3937.0,
    "inch": 0.0254,
    "mile": 1609.344,
}


def linear_unit_for(metres_per_unit: float) -> str | None:
    """The LandXML ``linearUnit`` of a length unit given in metres (``meter``, ``USSurveyFoot``, ...), or None."""
    for name, m in LINEAR_UNITS_M.items():
        if abs(m - metres_per_unit) <= 1e-12 * m:
            return name
    return None


@dataclass(frozen=True)
class LandXmlSurface:
    """One TIN surface as read from a LandXML file, in the file's own linear unit."""

    name: str
    """The ``Surface name`` attribute (or ``surface<k>`` when it has none)."""
    points: np.ndarray
    """(N, 3) x (easting) y (northing) z, in ``linear_unit`` (swapped from the file's N E Z order)."""
    faces: np.ndarray
    """(M, 3) int64 0-based indices into ``points``; only visible faces (``i="1"`` ones are dropped)."""
    invisible_faces: int
    """How many faces carried ``i="1"`` and were left out."""
    point_ids: np.ndarray
    """(N,) the file's point ids, in the order of ``points``."""


@dataclass(frozen=True)
class LandXmlFile:
    """What ``read_landxml`` returns: the surfaces and the file-level metadata."""

    path: Path
    version: str
    """``version`` attribute of the root (``1.0``, ``1.1``, ``1.2``) or the namespace's version."""
    linear_unit: str
    """``linearUnit`` of ``Units/Metric`` or ``Units/Imperial`` (``meter`` when the file states none)."""
    metres_per_unit: float
    """Factor that converts the file's coordinates to metres."""
    crs: str | None
    """``EPSG:<code>`` from ``CoordinateSystem/@epsgCode``, else its WKT or name; None when absent."""
    surfaces: tuple[LandXmlSurface, ...]


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _children(el, name: str) -> list:
    return [c for c in el if _local(c.tag) == name]


def _first(el, name: str):
    for c in el.iter():
        if _local(c.tag) == name:
            return c
    return None


def _parse_numbers(texts: list[str], per_row: int, what: str, path: Path) -> np.ndarray:
    """(len(texts), per_row) floats; each element must hold exactly ``per_row`` finite numbers.

    The count is checked per element, not in total: ``<P>0 0</P><P>0 10 5 7</P>`` has the right total
    and would otherwise be read as two shifted points.
    """
    tokens = [t.replace(",", " ").split() for t in texts]
    counts = np.array([len(t) for t in tokens])
    bad = np.flatnonzero(counts != per_row)
    if bad.size:
        k = int(bad[0])
        raise InputDataError(
            f"{path}: every {what} entry must hold {per_row} numbers; entry {k + 1} holds {counts[k]} "
            f"('{texts[k].strip()[:60]}')"
        )
    try:
        arr = np.array([v for t in tokens for v in t], dtype=np.float64).reshape(-1, per_row)
    except ValueError as err:
        raise InputDataError(f"{path}: {what} hold a value that is not a number ({err})") from err
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        k = int(bad[0])
        raise InputDataError(
            f"{path}: {what} entry {k + 1} holds a value that is not finite ('{texts[k].strip()[:60]}')"
        )
    return arr


def read_landxml(path: str | os.PathLike) -> LandXmlFile:
    """Read every TIN surface of a LandXML 1.0/1.1/1.2 file, safely.

    Parsed with defusedxml: documents with entity declarations (billion laughs) or external
    references are refused rather than expanded. Points are swapped from the file's
    "northing easting elevation" order to x y z; faces marked ``i="1"`` (invisible) are dropped.
    Coordinates stay in the file's unit (see ``LandXmlFile.metres_per_unit``).

    Raises
    ------
    InputDataError
        File missing, not XML, hostile XML, not LandXML, no surfaces, or faces referring to unknown points.
    """
    import xml.etree.ElementTree as ET

    import defusedxml
    import defusedxml.ElementTree as DET

    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"design file not found: {path}")
    try:
        root = DET.parse(str(path)).getroot()
    except defusedxml.DefusedXmlException as err:
        raise InputDataError(
            f"{path}: refused to parse: the XML declares entities or external references ({type(err).__name__}); "
            "LandXML never needs them, export the file again without a DTD"
        ) from err
    except ET.ParseError as err:
        raise InputDataError(f"{path}: not well-formed XML ({err})") from err
    if _local(root.tag) != "LandXML":
        raise InputDataError(f"{path}: root element is <{_local(root.tag)}>, not <LandXML>")
    ns = root.tag[1:].split("}", 1)[0] if root.tag.startswith("{") else ""
    if ns and ns not in KNOWN_NAMESPACES:
        log.warning("%s: unknown LandXML namespace %s; reading it as LandXML 1.2", path, ns)
    version = root.get("version") or (ns.rsplit("-", 1)[-1] if ns else "unknown")

    linear_unit = "meter"
    units = _first(root, "Units")
    if units is not None:
        for sys_el in units:
            if _local(sys_el.tag) in ("Metric", "Imperial") and sys_el.get("linearUnit"):
                linear_unit = sys_el.get("linearUnit")
                break
    if linear_unit not in LINEAR_UNITS_M:
        raise InputDataError(
            f"{path}: unsupported linearUnit '{linear_unit}' (known: {', '.join(LINEAR_UNITS_M)})"
        )

    crs = None
    cs = _first(root, "CoordinateSystem")
    if cs is not None:
        if cs.get("epsgCode"):
            crs = f"EPSG:{cs.get('epsgCode').strip()}"
        else:
            crs = cs.get("ogcWktCode") or cs.get("horizontalCoordinateSystemName") or cs.get("name") or None

    surfaces = []
    for k, surf in enumerate(el for el in root.iter() if _local(el.tag) == "Surface"):
        name = surf.get("name") or f"surface{k + 1}"
        definition = next(iter(_children(surf, "Definition")), None)
        if definition is None:
            continue
        stype = definition.get("surfType", "TIN")
        if stype.upper() != "TIN":
            log.warning("%s: surface '%s' is of type %s, only TIN is read; skipped", path, name, stype)
            continue
        pnts = next(iter(_children(definition, "Pnts")), None)
        faces_el = next(iter(_children(definition, "Faces")), None)
        p_els = _children(pnts, "P") if pnts is not None else []
        f_els = _children(faces_el, "F") if faces_el is not None else []
        if not p_els or not f_els:
            log.warning("%s: surface '%s' has no points or no faces; skipped", path, name)
            continue
        try:
            ids = np.array([int(p.get("id")) for p in p_els], dtype=np.int64)
        except (TypeError, ValueError) as err:
            raise InputDataError(f"{path}: surface '{name}': every <P> needs an integer id ({err})") from err
        nez = _parse_numbers([p.text or "" for p in p_els], 3, f"surface '{name}' <P>", path)
        # LandXML writes northing before easting.
        pts = nez[:, [1, 0, 2]]
        visible = np.array([f.get("i", "0").strip() != "1" for f in f_els])
        fid = _parse_numbers([f.text or "" for f in f_els], 3, f"surface '{name}' <F>", path).astype(np.int64)
        fid = fid[visible]
        order = np.argsort(ids)
        pos = np.clip(np.searchsorted(ids[order], fid), 0, len(ids) - 1)
        found = ids[order][pos] == fid
        if not found.all():
            raise InputDataError(
                f"{path}: surface '{name}': a face refers to point id {int(fid[~found][0])}, which is not in <Pnts>"
            )
        surfaces.append(LandXmlSurface(name, pts, order[pos], int((~visible).sum()), ids))
    if not surfaces:
        raise InputDataError(f"{path}: the LandXML file holds no TIN surface with points and faces")
    names = [s.name for s in surfaces]
    if len(set(names)) != len(names):
        log.warning("%s: several surfaces share a name (%s); choose by order", path, ", ".join(names))
    return LandXmlFile(path, version, linear_unit, LINEAR_UNITS_M[linear_unit], crs, tuple(surfaces))
