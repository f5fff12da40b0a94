"""A site dataset: one folder with site.yaml, rig.yaml, calibration/, survey/, design/ (and truth/ when simulated)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .errors import InputDataError, SchemaError

SITE_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Site:
    root: Path
    name: str
    crs: str | None
    """CRS of the site coordinates (design files), e.g. ``EPSG:32652``; None when unknown."""
    T_site_vehicle: np.ndarray
    """4x4, vehicle frame to site coordinates (identity when the design is in the vehicle frame)."""
    meta: dict
    roi_vehicle_m: tuple[float, float, float, float] | None = None
    """site.yaml's region of interest (xmin, xmax, ymin, ymax) in the vehicle frame, m; None when absent."""
    T_site_vehicle_sigma: dict | None = None
    """site.yaml's stated 1-sigma of ``T_site_vehicle``: ``horizontal_m``, ``vertical_m``, ``heading_deg``."""
    geoid_separation_m: float | None = None
    """N of the site's geoid model: orthometric height = ellipsoidal height - N; None when not stated."""
    T_site_vehicle_given: bool = False
    """site.yaml states ``T_site_vehicle`` (rather than the identity by default)."""

    @property
    def site_crs(self):
        """The checked :class:`georef.SiteCRS` of ``crs``, or None (vehicle-frame site)."""
        if not self.crs:
            return None
        from .georef import load_crs

        return load_crs(self.crs, f"{self.root / 'site.yaml'}: crs")

    @property
    def gnss_csv(self) -> Path:
        return self.root / "survey" / "gnss.csv"

    @property
    def rig_path(self) -> Path:
        return self.root / "rig.yaml"

    @property
    def frames_csv(self) -> Path:
        return self.root / "survey" / "frames.csv"

    @property
    def scans_csv(self) -> Path:
        return self.root / "survey" / "lidar" / "scans.csv"

    @property
    def design_path(self) -> Path:
        return self.root / "design" / "design.xml"

    @property
    def calibration_dir(self) -> Path:
        return self.root / "calibration"

    @property
    def truth_dir(self) -> Path:
        return self.root / "truth"


def load_site(path: str | os.PathLike) -> Site:
    root = Path(path)
    f = root / "site.yaml"
    if not root.exists():
        raise InputDataError(f"site folder {root} does not exist")
    if not root.is_dir():
        raise InputDataError(f"{root} is a file, not a site folder (give the folder holding site.yaml)")
    if not f.is_file():
        raise InputDataError(f"not a site folder: {root} has no site.yaml (make one with `inspect simulate`)")
    try:
        d = yaml.safe_load(f.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{f}: not valid YAML ({err})") from err
    if isinstance(d, dict) and d.get("kind") == "job":
        stations = d.get("stations") or []
        raise InputDataError(
            f"{root} is a job of {len(stations)} station(s) ({', '.join(map(str, stations[:4]))}"
            f"{', ...' if len(stations) > 4 else ''}), not one site: give a station's folder, or survey the job "
            "as a whole (inspect survey JOB)"
        )
    if not isinstance(d, dict) or d.get("schema_version") != SITE_SCHEMA_VERSION:
        raise SchemaError(f"{f}: schema_version must be {SITE_SCHEMA_VERSION}")
    from .georef import check_rigid

    T = check_rigid(d.get("T_site_vehicle", np.eye(4).tolist()), f"{f}: T_site_vehicle")
    crs = d.get("crs")
    if crs is not None and not isinstance(crs, str):
        raise SchemaError(f"{f}: crs must be text such as EPSG:3006, got {crs!r}")
    if crs:
        from .georef import load_crs

        load_crs(crs, f"{f}: crs")  # unknown or geographic CRSs fail at load, naming site.yaml
    sigma = d.get("T_site_vehicle_sigma")
    if sigma is not None:
        keys = ("horizontal_m", "vertical_m", "heading_deg")
        if not isinstance(sigma, dict) or set(sigma) - set(keys):
            raise SchemaError(f"{f}: T_site_vehicle_sigma must map some of {', '.join(keys)} to numbers")
        try:
            sigma = {k: float(sigma[k]) for k in keys if k in sigma}
        except (TypeError, ValueError) as err:
            raise SchemaError(f"{f}: T_site_vehicle_sigma values must be numbers") from err
        if not all(math.isfinite(v) and v >= 0 for v in sigma.values()):
            raise SchemaError(f"{f}: T_site_vehicle_sigma values must be finite and >= 0")
    geoid = d.get("geoid_separation_m")
    if geoid is not None:
        if isinstance(geoid, bool) or not isinstance(geoid, int | float) or not math.isfinite(geoid):
            raise SchemaError(f"{f}: geoid_separation_m must be a number (m), got {geoid!r}")
        geoid = float(geoid)
    return Site(
        root=root,
        name=str(d.get("name", root.name)),
        crs=crs or None,
        T_site_vehicle=T,
        meta=d,
        roi_vehicle_m=parse_roi_vehicle(d.get("roi_vehicle_m"), f"{f}: roi_vehicle_m"),
        T_site_vehicle_sigma=sigma,
        geoid_separation_m=geoid,
        T_site_vehicle_given="T_site_vehicle" in d,
    )


def parse_roi_vehicle(r, where: str) -> tuple[float, float, float, float] | None:
    """site.yaml's ``roi_vehicle_m``: a mapping ``{xmin, xmax, ymin, ymax}`` or a list ``[xmin, xmax, ymin, ymax]``.

    None stays None; anything else is a SchemaError naming ``where`` (never silently a default).
    """
    if r is None:
        return None
    if isinstance(r, dict) and {"xmin", "xmax", "ymin", "ymax"} <= set(r):
        values = [r[k] for k in ("xmin", "xmax", "ymin", "ymax")]
    elif isinstance(r, (list, tuple)) and len(r) == 4:
        values = list(r)
    else:
        raise SchemaError(
            f"{where}: expected {{xmin, xmax, ymin, ymax}} or a list [xmin, xmax, ymin, ymax], got {r!r}"
        )
    try:
        if any(isinstance(v, (bool, str)) for v in values):
            raise TypeError("not a number")
        roi = tuple(float(v) for v in values)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{where}: values must be numbers, got {r!r}") from err
    if not all(math.isfinite(v) for v in roi):
        raise SchemaError(f"{where}: values must be finite, got {r!r}")
    if not (roi[0] < roi[1] and roi[2] < roi[3]):
        raise SchemaError(f"{where}: min >= max in {roi} (order: xmin, xmax, ymin, ymax)")
    return roi


def write_site_yaml(root: Path, meta: dict) -> None:
    from .rig import atomic_write_text

    atomic_write_text(
        root / "site.yaml",
        "# inspect site dataset, see docs/formats.md\n" + yaml.safe_dump(meta, sort_keys=False),
    )
