"""Site coordinates: the design's projected CRS, grid azimuths, and the vehicle's placement in it.

Conventions (docs/formats.md, "Site coordinates"):

- The site frame is the projected CRS's grid: x = easting, y = northing, z = orthometric height in the
  design's vertical datum, in the CRS's own units (metres, or US survey feet for a state plane).
- Angles in site coordinates are grid azimuths: clockwise from grid north, degrees. A true (geodetic)
  azimuth becomes a grid azimuth by subtracting the meridian convergence at that point
  (``grid = true - convergence``; about 2.6 deg at E 674,000 in SWEREF 99 TM).
- Ellipsoidal heights become orthometric with a geoid separation N the user states for the site
  (``H = h - N``); geoid grids cannot be fetched here.
- ``T_site_vehicle`` is a full rigid transform (a machine on a slope is tilted); all maths in float64.

pyproj (PROJ) does every datum and projection computation: geodesy is not something to hand-write.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError, SchemaError
from .geometry import make_T, rot_x, rot_y, rot_z


@dataclass(frozen=True)
class SiteCRS:
    """A projected CRS that can hold site coordinates."""

    text: str
    """As the user gave it (``EPSG:3006``) or the CRS's own authority code."""
    name: str
    """PROJ's name, e.g. ``SWEREF99 TM``."""
    wkt: str
    """WKT2 of the CRS, written into GeoTIFFs and LAS files."""
    horizontal_unit: str
    """Unit of easting and northing, e.g. ``metre`` or ``US survey foot``."""
    metres_per_unit: float
    """Length of one horizontal unit in metres (1.0, or 0.3048006096 for US survey feet)."""
    vertical_unit: str
    """Unit of heights: the vertical CRS's when the CRS is compound, else the horizontal unit."""
    metres_per_vertical_unit: float

    @property
    def units_note(self) -> str:
        """What x, y and z are measured in, for logs and reports."""
        if self.horizontal_unit == self.vertical_unit:
            return f"x, y, z in {self.horizontal_unit}"
        return f"x, y in {self.horizontal_unit}; z in {self.vertical_unit}"

    def pyproj(self):
        import pyproj

        return pyproj.CRS.from_wkt(self.wkt)

    # GNSS fixes (WGS 84) to and from this grid, as the ingest and export-bag convert them. Built from
    # ``text`` (the user's code, as these conversions always were), so that PROJ picks the same pipeline.
    def _horizontal(self):
        import pyproj

        crs = pyproj.CRS.from_user_input(self.text)
        return crs.sub_crs_list[0] if crs.is_compound else crs

    def _wgs84_transformer(self, inverse: bool = False):
        from pyproj import Transformer

        a, b = ("EPSG:4326", self._horizontal()) if not inverse else (self._horizontal(), "EPSG:4326")
        return Transformer.from_crs(a, b, always_xy=True)

    def grid_from_wgs84(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Easting and northing ``(N,)`` in CRS units of WGS 84 latitudes and longitudes (deg)."""
        e, n = self._wgs84_transformer().transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(e, float), np.asarray(n, float)

    def wgs84_from_grid(self, easting: np.ndarray, northing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """WGS 84 latitude and longitude (deg) of eastings and northings in CRS units."""
        lon, lat = self._wgs84_transformer(inverse=True).transform(
            np.asarray(easting, float), np.asarray(northing, float)
        )
        return np.asarray(lat, float), np.asarray(lon, float)

    def projection_factors(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Meridian convergence (deg, pyproj's sign) and point scale factor k of the projection at WGS 84
        latitudes and longitudes."""
        from pyproj import Proj

        f = Proj(self._horizontal()).get_factors(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(f.meridian_convergence, float), np.asarray(f.meridional_scale, float)

    def grid_jacobian(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """``(N, 2, 2)``: ground east/north metres to grid easting/northing in CRS units (k times a turn by
        the convergence)."""
        gamma, k = self.projection_factors(lat_deg, lon_deg)
        g = np.radians(gamma)
        c, s = np.cos(g), np.sin(g)
        # Grid azimuth = true azimuth - gamma: a ground vector turns counter-clockwise by gamma.
        J = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        return J * (k / self.metres_per_unit)[:, None, None]


def load_crs(text: str, where: str) -> SiteCRS:
    """Parse and check a site CRS (``EPSG:3006``, ``EPSG:32633``, WKT, a PROJ string).

    Raises ``SchemaError`` naming ``where`` when pyproj does not know it, when it is geographic (degrees
    cannot hold a DEM's cells or a cloud's metres) or when it is not a projected CRS.
    """
    import pyproj
    from pyproj.exceptions import CRSError

    if not isinstance(text, str) or not text.strip():
        raise SchemaError(f"{where}: expected a CRS such as EPSG:3006, got {text!r}")
    try:
        crs = pyproj.CRS.from_user_input(text.strip())
    except CRSError as err:
        raise SchemaError(f"{where}: {text!r} is not a CRS pyproj knows ({err})") from err
    horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
    vertical = crs.sub_crs_list[1] if crs.is_compound and len(crs.sub_crs_list) > 1 else None
    if horizontal.is_geographic:
        raise SchemaError(
            f"{where}: {text} ({crs.name}) is geographic (degrees); site coordinates need a projected CRS "
            "(a national grid or a UTM zone, e.g. EPSG:3006 or EPSG:32633)"
        )
    if not horizontal.is_projected:
        raise SchemaError(f"{where}: {text} ({crs.name}) is not a projected CRS")
    axis = horizontal.axis_info[0]
    h_unit, h_m = axis.unit_name, float(axis.unit_conversion_factor)
    v_unit, v_m = h_unit, h_m
    if vertical is not None and vertical.axis_info:
        v_unit, v_m = vertical.axis_info[0].unit_name, float(vertical.axis_info[0].unit_conversion_factor)
    if abs(v_m - h_m) > 1e-12 * h_m:
        raise SchemaError(
            f"{where}: {text} ({crs.name}) measures heights in {v_unit} but eastings in {h_unit}; "
            "site coordinates need one unit for x, y and z (use the horizontal CRS with heights in its unit)"
        )
    auth = crs.to_authority()
    return SiteCRS(
        text=text.strip() if not auth else f"{auth[0]}:{auth[1]}",
        name=crs.name,
        wkt=crs.to_wkt(),
        horizontal_unit=h_unit,
        metres_per_unit=h_m,
        vertical_unit=v_unit,
        metres_per_vertical_unit=v_m,
    )


def _geographic(crs: SiteCRS):
    import pyproj

    c = crs.pyproj()
    base = (c.sub_crs_list[0] if c.is_compound else c).geodetic_crs
    to_geo = pyproj.Transformer.from_crs(c.sub_crs_list[0] if c.is_compound else c, base, always_xy=True)
    return base, to_geo


def meridian_convergence_deg(crs: SiteCRS, easting, northing) -> np.ndarray:
    """Angle from true north to grid north at each point, degrees, positive when grid north lies east of true north.

    Computed from the projection itself (the grid direction of a short step along the meridian), so it
    holds for any projected CRS pyproj knows: grid azimuth = true azimuth - convergence.
    """
    import pyproj

    base, to_geo = _geographic(crs)
    c = crs.pyproj()
    to_grid = pyproj.Transformer.from_crs(base, c.sub_crs_list[0] if c.is_compound else c, always_xy=True)
    e = np.atleast_1d(np.asarray(easting, np.float64))
    n = np.atleast_1d(np.asarray(northing, np.float64))
    lon, lat = to_geo.transform(e, n)
    step = 1e-5  # degrees of latitude, ~1 m: far below the convergence's change, far above rounding
    e1, n1 = to_grid.transform(lon, lat + step)
    e0, n0 = to_grid.transform(lon, lat - step)
    # True north's grid azimuth is minus the convergence.
    return -np.degrees(np.arctan2(e1 - e0, n1 - n0))


def true_to_grid_azimuth_deg(true_deg, crs: SiteCRS, easting, northing) -> np.ndarray:
    """True (geodetic) azimuths to grid azimuths at the given points, degrees in [0, 360)."""
    g = np.asarray(true_deg, np.float64) - meridian_convergence_deg(crs, easting, northing)
    return np.mod(g, 360.0)


def geographic_to_site(
    lat_deg, lon_deg, h_ellipsoidal_m, crs: SiteCRS, geoid_separation_m: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic fixes (on the CRS's own datum) to site easting, northing and height, in the CRS's units.

    ``geoid_separation_m`` N gives orthometric heights ``H = h - N``; None keeps ellipsoidal heights
    (the caller warns). The fix's datum is taken as the CRS's (RTK corrections deliver coordinates in the
    realised frame the network uses); a datum shift is not applied.
    """
    import pyproj

    base, _ = _geographic(crs)
    c = crs.pyproj()
    to_grid = pyproj.Transformer.from_crs(base, c.sub_crs_list[0] if c.is_compound else c, always_xy=True)
    e, n = to_grid.transform(np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
    h = np.asarray(h_ellipsoidal_m, np.float64) - (geoid_separation_m or 0.0)
    return np.asarray(e), np.asarray(n), h / crs.metres_per_vertical_unit


def azimuth_to_yaw_rad(azimuth_deg) -> np.ndarray:
    """Grid azimuth (clockwise from grid north) of an x axis to its yaw about +z (counter-clockwise from +x = east)."""
    return np.radians(90.0 - np.asarray(azimuth_deg, np.float64))


def yaw_to_azimuth_deg(yaw_rad) -> np.ndarray:
    """Inverse of :func:`azimuth_to_yaw_rad`, in [0, 360)."""
    return np.mod(90.0 - np.degrees(np.asarray(yaw_rad, np.float64)), 360.0)


def T_site_vehicle_from(
    easting: float,
    northing: float,
    height: float,
    azimuth_deg: float,
    roll_deg: float = 0.0,
    pitch_deg: float = 0.0,
) -> np.ndarray:
    """``T_site_vehicle`` of a vehicle whose origin is at (E, N, H) and whose x axis has grid azimuth ``azimuth_deg``.

    Roll (about the vehicle's x) and pitch (about its y) are applied after the yaw:
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``; level is roll = pitch = 0.
    """
    yaw = float(azimuth_to_yaw_rad(azimuth_deg))
    R = rot_z(yaw) @ rot_y(math.radians(pitch_deg)) @ rot_x(math.radians(roll_deg))
    return make_T(R, np.array([easting, northing, height], np.float64))


def parse_site_origin(text: str) -> tuple[float, float, float, float]:
    """``E,N,H,YAW_DEG`` (YAW_DEG: the vehicle x axis's grid azimuth) to four floats."""
    try:
        v = [float(p) for p in str(text).split(",")]
    except ValueError as err:
        raise ParameterError(f"site origin {text!r}: expected four numbers E,N,H,YAW_DEG") from err
    if len(v) != 4 or not all(math.isfinite(x) for x in v):
        raise ParameterError(f"site origin {text!r}: expected four finite numbers E,N,H,YAW_DEG")
    return v[0], v[1], v[2], v[3]


def check_rigid(T, where: str, tol: float = 1e-4) -> np.ndarray:
    """``T`` as a float64 4x4 rigid transform, or a SchemaError naming ``where`` and what is wrong."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{where}: must be a 4x4 matrix of numbers") from err
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SchemaError(f"{where}: must be a 4x4 matrix of finite numbers")
    if np.max(np.abs(T[3] - [0, 0, 0, 1])) > tol:
        raise SchemaError(f"{where}: the last row must be 0 0 0 1, got {T[3].tolist()}")
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol or np.linalg.det(R) < 0:
        raise SchemaError(
            f"{where}: the rotation part is not a rotation (R^T R deviates from I by {err:.2g}, "
            f"det {np.linalg.det(R):.6g}); a scale, shear or mirror does not belong in a rigid placement "
            "(rounding to 4 decimals or more is fine)"
        )
    if err > 1e-12:
        # Re-orthonormalise what rounding left (a matrix typed with 5 decimals is 0.0006 deg off).
        u, _, vt = np.linalg.svd(R)
        T = T.copy()
        T[:3, :3] = u @ vt
    return T


def tilt_deg(T_site_vehicle: np.ndarray) -> float:
    """Angle between the vehicle's z axis and the site's vertical, degrees."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(T_site_vehicle[2, 2])))))


def same_crs(a: SiteCRS | str, b: SiteCRS | str) -> bool:
    """Whether two CRSs are the same (``EPSG:3006`` and its WKT are).

    Parameters
    ----------
    a, b : SiteCRS or str
        A checked CRS, or a CRS text (an authority code, WKT, a PROJ string). Axis order is not compared:
        site coordinates are always easting, northing.
    """
    import pyproj

    ta = a.text if isinstance(a, SiteCRS) else a
    tb = b.text if isinstance(b, SiteCRS) else b
    if ta == tb:
        return True
    try:
        ca = a.pyproj() if isinstance(a, SiteCRS) else pyproj.CRS.from_user_input(a)
        cb = b.pyproj() if isinstance(b, SiteCRS) else pyproj.CRS.from_user_input(b)
    except pyproj.exceptions.CRSError:
        return False
    return ca.equals(cb, ignore_axis_order=True)


@dataclass(frozen=True)
class MetricView:
    """A DEM in a CRS measured in feet (a state plane), seen in metres for computing in metres.

    The report and evaluate compute tolerances, areas and volumes in metres; rather than carrying unit
    factors through every formula they scale the grid and the heights once on reading
    (``x_m = x * metres_per_unit``) and scale coordinates back when they write files in the CRS.
    """

    dem: object
    """The scaled ``Dem``: grid origin and cell size in metres, elevation and sigma in metres."""
    crs: SiteCRS | None
    """The DEM's CRS, None for the vehicle frame."""

    @property
    def metres_per_unit(self) -> float:
        return 1.0 if self.crs is None else self.crs.metres_per_unit

    @property
    def metres_per_vertical_unit(self) -> float:
        return 1.0 if self.crs is None else self.crs.metres_per_vertical_unit

    @property
    def is_scaled(self) -> bool:
        return self.metres_per_unit != 1.0 or self.metres_per_vertical_unit != 1.0

    def unit_label(self) -> str:
        """Short name of the horizontal unit for axis labels (``m``, ``ftUS``, ``ft``)."""
        if self.crs is None or self.metres_per_unit == 1.0:
            return "m"
        return "ftUS" if "survey" in self.crs.horizontal_unit.lower() else self.crs.horizontal_unit


#: Bands that hold heights or height uncertainties and scale with the vertical unit.
HEIGHT_BANDS = ("elevation", "sigma", "deviation", "z_min", "z_max")


def metric_view(dem, where: str) -> MetricView:
    """``dem`` (an ``io.dem.Dem``) with coordinates and heights in metres, and its CRS.

    A DEM without a CRS (vehicle frame) or in a metric CRS is returned unchanged.
    """
    from .io.dem import Dem, Grid

    if not dem.crs:
        return MetricView(dem, None)
    crs = load_crs(dem.crs, where)
    kh, kv = crs.metres_per_unit, crs.metres_per_vertical_unit
    if kh == 1.0 and kv == 1.0:
        return MetricView(dem, crs)
    g = dem.grid
    grid = Grid(g.x0_m * kh, g.y0_m * kh, g.cell_m * kh, g.nx, g.ny)
    bands = {k: (v * kv if k in HEIGHT_BANDS else v) for k, v in dem.bands.items()}
    return MetricView(Dem(grid, bands, dem.crs, dem.tags), crs)
