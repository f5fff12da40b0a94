"""Design surfaces: one ``Surface`` type for LandXML TINs, GeoTIFF DEMs, point files, meshes and planes.

Every design is turned into a triangulated surface in metres (x easting / forward, y northing / left,
z up) so that areas, extents and sampling share one code path. The one exception is the parametric
plane, which is unbounded and sampled in closed form.

Accepted design arguments (``load_design`` / ``--design``):

- ``*.xml``, ``*.landxml``: LandXML 1.0/1.1/1.2 TIN surfaces (``--surface NAME`` picks one when the
  file holds several); feet and other linear units are converted to metres with a warning.
- ``*.tif``, ``*.tiff``, ``*.npz``: an elevation raster (band ``elevation`` or the first band); each
  2x2 block of valid cell centres becomes two triangles.
- ``*.csv``, ``*.xyz``, ``*.txt``: points ``x y z`` (a header naming x/y/z or e/n/z columns is
  optional), triangulated with ``scipy.spatial.Delaunay`` over their convex hull.
- ``*.ply``, ``*.obj``, ``*.stl``: a triangle mesh read with open3d (a PLY without faces is triangulated
  like a point file).
- ``plane:Z0`` (level) or ``plane:X0,Y0,Z0,AZIMUTH_DEG,GRADE_PCT``: the plane through (X0, Y0, Z0) rising
  at GRADE_PCT percent towards AZIMUTH_DEG, measured counter-clockwise from +x (vehicle forward, or
  easting in site coordinates) -- ``z = Z0 + GRADE_PCT/100 * ((x-X0) cos A + (y-Y0) sin A)``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputDataError, ParameterError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".ply", ".obj", ".stl")
POINT_SUFFIXES = (".csv", ".xyz", ".txt")
RASTER_SUFFIXES = (".tif", ".tiff", ".npz")
XML_SUFFIXES = (".xml", ".landxml")
#: Largest number of (triangle, point) candidate pairs tested at once while sampling.
_CHUNK_PAIRS = 4_000_000


@dataclass(frozen=True)
class Surface:
    """A design surface in metres: a TIN (``points``, ``faces``) or an unbounded plane (``plane``)."""

    name: str
    """Surface name (LandXML ``Surface name``, or the file stem)."""
    points: np.ndarray
    """(N, 3) x y z in metres; empty for a plane."""
    faces: np.ndarray
    """(M, 3) int64 0-based indices into ``points``, visible faces only; empty for a plane."""
    source: str
    """``landxml``, ``raster``, ``points``, ``mesh`` or ``plane``."""
    path: str
    """The file (or the ``plane:`` spec) it came from."""
    units: str = "meter"
    """Linear unit of the source file, before conversion to metres."""
    metres_per_unit: float = 1.0
    """Factor applied to the source coordinates."""
    crs: str | None = None
    """CRS of the coordinates (``EPSG:<code>``, WKT or name); None = unknown / vehicle frame."""
    plane: tuple[float, float, float, float, float] | None = None
    """(x0_m, y0_m, z0_m, dz/dx, dz/dy) for a parametric plane, else None."""
    invisible_faces: int = 0
    """Faces the file marked invisible (LandXML ``i="1"``) and that were left out."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """Warnings raised while reading (unit conversion, CRS), repeated in reports."""

    @property
    def is_plane(self) -> bool:
        return self.plane is not None

    def _face_vectors(self) -> np.ndarray:
        """(M, 3) cross products of the face edges, from a local origin (coordinates may be ~1e6 m)."""
        p = self.points - self.points.mean(axis=0)
        t = p[self.faces]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @property
    def area_2d_m2(self) -> float | None:
        """Plan area of the visible faces (None for an unbounded plane)."""
        if self.is_plane:
            return None
        return float(0.5 * np.abs(self._face_vectors()[:, 2]).sum())

    @property
    def area_3d_m2(self) -> float | None:
        """Slope (true) area of the visible faces (None for an unbounded plane)."""
        if self.is_plane:
            return None
        return float(0.5 * np.linalg.norm(self._face_vectors(), axis=1).sum())

    def _used(self) -> np.ndarray:
        return self.points[np.unique(self.faces)]

    @property
    def z_range_m(self) -> tuple[float, float] | None:
        if self.is_plane:
            return None
        z = self._used()[:, 2]
        return float(z.min()), float(z.max())

    @property
    def extent(self) -> tuple[float, float, float, float] | None:
        """(xmin, xmax, ymin, ymax) of the vertices used by visible faces; None for a plane."""
        if self.is_plane:
            return None
        p = self._used()
        return float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())

    def main_direction_deg(self) -> float:
        """Direction of the design's fall line (rising), degrees counter-clockwise from +x.

        For a TIN this is the area-weighted mean gradient; when the design is nearly level (mean grade
        under 0.5 %) it is the long axis of the surface's footprint instead.
        """
        if self.is_plane:
            gx, gy = self.plane[3], self.plane[4]
            return float(np.degrees(np.arctan2(gy, gx))) if np.hypot(gx, gy) > 1e-9 else 0.0
        n = self._face_vectors()
        up = np.where(n[:, 2:3] < 0, -n, n)
        ok = np.abs(up[:, 2]) > 1e-12
        a = 0.5 * np.abs(up[ok, 2])
        g = -(up[ok, :2] / up[ok, 2:3])
        mean_g = (g * a[:, None]).sum(0) / max(a.sum(), 1e-12)
        if np.hypot(*mean_g) > 0.005:
            return float(np.degrees(np.arctan2(mean_g[1], mean_g[0])))
        c = self.points[self.faces].mean(axis=1)[ok, :2]
        c = c - (c * a[:, None]).sum(0) / a.sum()
        cov = (c * a[:, None]).T @ c
        w, v = np.linalg.eigh(cov)
        return float(np.degrees(np.arctan2(v[1, -1], v[0, -1])))

    def scaled(self, plan: float, vertical: float) -> Surface:
        """The same surface with x, y multiplied by ``plan`` and z by ``vertical`` (about the origin).

        What the surface would be had its coordinates been read in another unit: ``scaled(0.3048, 0.3048)``
        is a file in feet that was labelled metres, read correctly.
        """
        from dataclasses import replace

        if self.is_plane:
            x0, y0, z0, gx, gy = self.plane
            k = vertical / plan
            return replace(self, plane=(x0 * plan, y0 * plan, z0 * vertical, gx * k, gy * k))
        return replace(self, points=self.points * np.array([plan, plan, vertical]))

    def outline_segments(self) -> np.ndarray:
        """(K, 2, 2) x y of the ends of every boundary edge (an edge of one visible face only); empty for a plane.

        Drawn on the report's maps so that the whole design shows, also where it was not surveyed.
        """
        if self.is_plane or len(self.faces) == 0:
            return np.zeros((0, 2, 2))
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        edges, count = np.unique(e, axis=0, return_counts=True)
        return self.points[edges[count == 1]][:, :, :2]

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Design elevation at points (any shape); NaN outside the visible faces.

        Linear (barycentric) interpolation inside the triangle that holds each point. Points are
        bucketed on a regular grid about one triangle wide so that each triangle is tested only
        against the points of the buckets its bounding box touches.
        """
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        shape = np.broadcast_shapes(x.shape, y.shape)
        x, y = np.broadcast_to(x, shape).ravel(), np.broadcast_to(y, shape).ravel()
        if self.is_plane:
            x0, y0, z0, gx, gy = self.plane
            return (z0 + gx * (x - x0) + gy * (y - y0)).reshape(shape)
        out = np.full(x.size, np.nan)
        if x.size == 0 or len(self.faces) == 0:
            return out.reshape(shape)
        origin = self.points[:, :2].mean(axis=0)
        pv = self.points[:, :2] - origin
        px, py = x - origin[0], y - origin[1]
        tri = pv[self.faces]  # (M, 3, 2)
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        good = np.abs(det) > 1e-12 * np.maximum(1.0, (e1**2).sum(1) * (e2**2).sum(1))
        lo = tri.min(axis=1)
        hi = tri.max(axis=1)
        size = np.median((hi - lo).max(axis=1)[good]) if good.any() else 1.0
        # Buckets a quarter of a triangle wide: the points tested per triangle approach its bounding box
        # (about twice its area), but never much finer than the points' own spacing (empty buckets cost too).
        span = max(float(np.ptp(px)) * float(np.ptp(py)), 1e-12)
        spacing = np.sqrt(span / x.size)
        bucket = max(float(size) / 4, 2.0 * spacing, 1e-6)
        # The buckets cover the points only: a triangle far larger than the query area (a km-wide boundary
        # triangle around a small grid) then touches only the buckets of the points, not millions of empty ones.
        pmin = np.array([px.min(), py.min()])
        pmax = np.array([px.max(), py.max()])
        nbxy = np.floor((pmax - pmin) / bucket).astype(np.int64) + 1
        nbx = int(nbxy[0])
        bx = np.floor((px - pmin[0]) / bucket).astype(np.int64)
        by = np.floor((py - pmin[1]) / bucket).astype(np.int64)
        pb = by * nbx + bx
        order = np.argsort(pb, kind="stable")
        pb_sorted = pb[order]
        # triangle -> buckets its bounding box touches, clipped to the points' buckets; boxes missing them drop out
        good = good & (hi >= pmin).all(axis=1) & (lo <= pmax).all(axis=1)
        tb0 = np.clip(np.floor((lo - pmin) / bucket), 0, nbxy - 1).astype(np.int64)
        tb1 = np.clip(np.floor((hi - pmin) / bucket), 0, nbxy - 1).astype(np.int64)
        tw = (tb1[:, 0] - tb0[:, 0] + 1) * good
        th = (tb1[:, 1] - tb0[:, 1] + 1) * good
        nb = tw * th
        t_of = np.repeat(np.arange(len(tri)), nb)
        k = np.arange(nb.sum()) - np.repeat(np.cumsum(nb) - nb, nb)
        b_of = (tb0[t_of, 1] + k // tw[t_of]) * nbx + tb0[t_of, 0] + k % tw[t_of]
        start = np.searchsorted(pb_sorted, b_of, side="left")
        count = np.searchsorted(pb_sorted, b_of, side="right") - start
        keep = count > 0
        t_of, start, count = t_of[keep], start[keep], count[keep]
        # chunks of (triangle, bucket) pairs so that the expanded (triangle, point) pairs stay bounded
        csum = np.cumsum(count)
        cuts = np.searchsorted(csum, np.arange(_CHUNK_PAIRS, csum[-1] if len(csum) else 0, _CHUNK_PAIRS))
        zf = self.points[self.faces, 2]
        inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
        for sl in np.split(np.arange(len(t_of)), cuts):
            if len(sl) == 0:
                continue
            c = count[sl]
            t = np.repeat(t_of[sl], c)
            j = order[np.repeat(start[sl], c) + np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)]
            dx = px[j] - tri[t, 0, 0]
            dy = py[j] - tri[t, 0, 1]
            l1 = (dx * e2[t, 1] - dy * e2[t, 0]) * inv[t]
            l2 = (e1[t, 0] * dy - e1[t, 1] * dx) * inv[t]
            eps = 1e-9
            ins = (l1 >= -eps) & (l2 >= -eps) & (l1 + l2 <= 1 + eps)
            t, j, l1, l2 = t[ins], j[ins], l1[ins], l2[ins]
            out[j] = (1 - l1 - l2) * zf[t, 0] + l1 * zf[t, 1] + l2 * zf[t, 2]
        return out.reshape(shape)

    def sample_grid(self, grid) -> np.ndarray:
        """Design elevation at the centres of ``grid`` (an ``inspect_cli.io.dem.Grid``), ``(ny, nx)``, NaN outside."""
        xc, yc = grid.centers()
        return self.sample(xc, yc)

    def summary(self) -> dict:
        """Figures for ``inspect design info`` (all computed from the geometry)."""
        ext = self.extent
        zr = self.z_range_m
        return {
            "name": self.name,
            "source": self.source,
            "points": int(len(self.points)),
            "faces": int(len(self.faces)),
            "invisible_faces": self.invisible_faces,
            "area_2d_m2": self.area_2d_m2,
            "area_3d_m2": self.area_3d_m2,
            "z_min_m": zr[0] if zr else None,
            "z_max_m": zr[1] if zr else None,
            "extent": None
            if ext is None
            else {"xmin_m": ext[0], "xmax_m": ext[1], "ymin_m": ext[2], "ymax_m": ext[3]},
            "main_direction_deg": self.main_direction_deg(),
            "units": self.units,
            "metres_per_unit": self.metres_per_unit,
            "crs": self.crs,
            "plane": None
            if self.plane is None
            else dict(zip(("x0_m", "y0_m", "z0_m", "dzdx", "dzdy"), self.plane, strict=True)),
            "notes": list(self.notes),
        }


# --- readers -------------------------------------------------------------------------------------


def _from_landxml(path: Path) -> list[Surface]:
    from .landxml import read_landxml

    f = read_landxml(path)
    notes: list[str] = []
    if f.metres_per_unit != 1.0:
        msg = f"{path.name}: design coordinates are in {f.linear_unit}; converted to metres (x {f.metres_per_unit:.10g})"
        log.warning(msg)
        notes.append(msg)
    return [
        Surface(
            name=s.name,
            points=s.points * f.metres_per_unit,
            faces=s.faces,
            source="landxml",
            path=str(path),
            units=f.linear_unit,
            metres_per_unit=f.metres_per_unit,
            crs=f.crs,
            invisible_faces=s.invisible_faces,
            notes=tuple(notes),
        )
        for s in f.surfaces
    ]


def _from_raster(path: Path) -> Surface:
    from .io.dem import read_dem

    dem = read_dem(path)
    z = dem.bands["elevation"] if "elevation" in dem.bands else next(iter(dem.bands.values()))
    factor, units, notes = 1.0, "meter", []
    if dem.crs:
        from rasterio.crs import CRS
        from rasterio.errors import CRSError

        try:
            crs = CRS.from_user_input(dem.crs)
        except CRSError as err:
            crs = None
            msg = f"{path.name}: raster CRS {dem.crs!r} not understood ({err}); coordinates taken as metres"
            log.warning(msg)
            notes.append(msg)
        if crs is not None and crs.is_geographic:
            # degrees of latitude/longitude as metres would make a surface a few metres wide
            raise InputDataError(
                f"{path}: the raster is in a geographic CRS ({dem.crs}, degrees); "
                "reproject the design to a projected CRS in metres or feet (e.g. gdalwarp -t_srs EPSG:<UTM zone>)"
            )
        if crs is not None and crs.is_projected:
            units, factor = crs.linear_units_factor
        elif crs is not None:
            msg = f"{path.name}: raster CRS {dem.crs!r} is neither projected nor geographic; coordinates taken as metres"
            log.warning(msg)
            notes.append(msg)
    if factor != 1.0:
        msg = f"{path.name}: raster CRS unit is {units}; coordinates and elevations converted to metres (x {factor:.10g})"
        log.warning(msg)
        notes.append(msg)
    from .io.dem import grid_mesh

    verts, tris = grid_mesh(dem.grid, z)
    # grid_mesh lists the first triangle of every quad, then the second: a quad stays only when all four
    # corners hold data, and vertices without data are dropped (faces renumbered)
    first, second = np.split(tris, 2)
    ok = np.isfinite(z).ravel()
    quad = ok[first].all(axis=1) & ok[second].all(axis=1)
    renum = np.cumsum(ok) - 1
    pts = verts[ok] * factor
    faces = renum[np.concatenate([first[quad], second[quad]])].astype(np.int64)
    if len(faces) == 0:
        raise InputDataError(f"{path}: the raster has no 2x2 block of valid cells to make a surface from")
    return Surface(path.stem, pts, faces, "raster", str(path), units, factor, dem.crs, notes=tuple(notes))


def _triangulate(path: Path, pts: np.ndarray, source: str) -> Surface:
    from scipy.spatial import Delaunay, QhullError

    pts = pts[np.isfinite(pts).all(axis=1)]
    _, keep = np.unique(pts[:, :2], axis=0, return_index=True)
    pts = pts[np.sort(keep)]
    if len(pts) < 3:
        raise InputDataError(f"{path}: needs at least 3 distinct points to make a surface (has {len(pts)})")
    try:
        tri = Delaunay(pts[:, :2] - pts[:, :2].mean(axis=0))
    except QhullError as err:
        raise InputDataError(f"{path}: the points are collinear, they do not span a surface") from err
    return Surface(path.stem, pts, tri.simplices.astype(np.int64), source, str(path))


def _from_points(path: Path) -> Surface:
    lines = [
        ln
        for ln in path.read_text(errors="replace").splitlines()
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise InputDataError(f"{path}: empty point file (expected lines 'x y z' or 'x,y,z')")
    sep = "," if "," in lines[0] else None
    head = [h.strip().lower() for h in lines[0].split(sep)]
    cols = (0, 1, 2)
    try:
        [float(h) for h in head[:3]]
        body = lines
    except ValueError:
        body = lines[1:]
        for names in (
            ("x", "y", "z"),
            ("e", "n", "z"),
            ("easting", "northing", "elevation"),
            ("x_m", "y_m", "z_m"),
        ):
            if all(n in head for n in names):
                cols = tuple(head.index(n) for n in names)
                break
        else:
            raise InputDataError(
                f"{path}: header {head} names no x,y,z (or e,n,z / easting,northing,elevation) columns"
            )
    import io

    try:
        rows = np.loadtxt(
            io.StringIO("\n".join(body)), delimiter=sep, usecols=cols, ndmin=2, dtype=np.float64
        )
    except (ValueError, IndexError) as err:
        raise InputDataError(f"{path}: every row needs numeric x, y, z ({err})") from err
    return _triangulate(path, rows.reshape(-1, 3), "points")


def _from_mesh(path: Path) -> Surface:
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.triangles, np.int64)
    if len(v) and len(f):
        return Surface(path.stem, v, f, "mesh", str(path))
    cloud = o3d.io.read_point_cloud(str(path))
    v = np.asarray(cloud.points, np.float64)
    if len(v) == 0:
        raise InputDataError(f"{path}: no vertices could be read (is it a PLY/OBJ/STL mesh?)")
    return _triangulate(path, v, "mesh")


def parse_plane(spec: str) -> Surface:
    """``plane:Z0`` or ``plane:X0,Y0,Z0,AZIMUTH_DEG,GRADE_PCT`` -> an unbounded plane ``Surface``."""
    body = spec.split(":", 1)[1]
    try:
        v = [float(s) for s in body.split(",") if s.strip()]
    except ValueError as err:
        raise ParameterError(f"`design` {spec}: plane values must be numbers ({err})") from err
    if len(v) == 1:
        v = [0.0, 0.0, v[0], 0.0, 0.0]
    if len(v) != 5 or not np.isfinite(v).all():
        raise ParameterError(f"`design` {spec}: expected plane:Z0 or plane:X0,Y0,Z0,AZIMUTH_DEG,GRADE_PCT")
    x0, y0, z0, az, grade = v
    g = grade / 100.0
    a = np.radians(az)
    return Surface(
        name="plane",
        points=np.zeros((0, 3)),
        faces=np.zeros((0, 3), np.int64),
        source="plane",
        path=spec,
        plane=(x0, y0, z0, float(g * np.cos(a)), float(g * np.sin(a))),
    )


def list_surfaces(design: str | os.PathLike) -> list[Surface]:
    """Every surface a design argument holds (several for a LandXML file, one otherwise)."""
    s = str(design)
    if s.startswith("plane:"):
        return [parse_plane(s)]
    path = Path(design)
    if not path.is_file():
        raise InputDataError(f"design file not found: {path} (pass `design=FILE` or `design=plane:...`)")
    suf = path.suffix.lower()
    if suf in XML_SUFFIXES:
        return _from_landxml(path)
    if suf in RASTER_SUFFIXES:
        return [_from_raster(path)]
    if suf in POINT_SUFFIXES:
        return [_from_points(path)]
    if suf in MESH_SUFFIXES:
        return [_from_mesh(path)]
    raise InputDataError(
        f"{path}: unknown design format '{suf}' (LandXML .xml, GeoTIFF .tif, points .csv/.xyz, mesh .ply/.obj/.stl, or plane:...)"
    )


def select_surface(surfaces: list[Surface], name: str | None, what: str = "design") -> Surface:
    """The surface called ``name``; with no name the only one (several: a ParameterError, never a guess)."""
    if name is not None:
        for s in surfaces:
            if s.name == name:
                return s
        raise ParameterError(
            f"`surface` {name}: {what} has no such surface (has: {', '.join(s.name for s in surfaces)})"
        )
    if len(surfaces) > 1:
        raise ParameterError(
            f"{what} holds {len(surfaces)} surfaces ({', '.join(s.name for s in surfaces)}); choose one with `surface=NAME`"
        )
    return surfaces[0]


def is_design_spec(text: str) -> bool:
    """Whether ``text`` names a design that is not a raster: ``plane:...``, a LandXML, mesh or point file.

    A raster (.tif/.npz) is a DEM like any other; a reader that takes DEMs reads it as one."""
    if text.startswith("plane:"):
        return True
    return Path(text).suffix.lower() in XML_SUFFIXES + MESH_SUFFIXES + POINT_SUFFIXES


def load_design(design: str | os.PathLike, surface: str | None = None) -> Surface:
    """Read a design argument (file or ``plane:`` spec) and return one surface in metres."""
    return select_surface(list_surfaces(design), surface, str(design))


def design_info(design: str | os.PathLike, surface: str | None = None) -> dict:
    """What ``inspect design info`` prints: ``{"file": ..., "surfaces": [Surface.summary(), ...]}``."""
    surfaces = list_surfaces(design)
    if surface is not None:
        surfaces = [select_surface(surfaces, surface, str(design))]
    return {"file": str(design), "surfaces": [s.summary() for s in surfaces]}
