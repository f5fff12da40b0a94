"""A site dataset: one folder with site.yaml, rig.yaml, calibration/, survey/, design/ (and truth/ when simulated)."""

from __future__ import annotations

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
    if not f.is_file():
        raise InputDataError(f"not a site folder: {root} has no site.yaml (make one with `inspect simulate`)")
    try:
        d = yaml.safe_load(f.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{f}: not valid YAML ({err})") from err
    if not isinstance(d, dict) or d.get("schema_version") != SITE_SCHEMA_VERSION:
        raise SchemaError(f"{f}: schema_version must be {SITE_SCHEMA_VERSION}")
    try:
        T = np.asarray(d.get("T_site_vehicle", np.eye(4).tolist()), dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{f}: T_site_vehicle must be a 4x4 matrix of numbers") from err
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SchemaError(f"{f}: T_site_vehicle must be a 4x4 matrix")
    return Site(root=root, name=str(d.get("name", root.name)), crs=d.get("crs"), T_site_vehicle=T, meta=d)


def write_site_yaml(root: Path, meta: dict) -> None:
    from .rig import atomic_write_text

    atomic_write_text(
        root / "site.yaml",
        "# inspect site dataset, see docs/formats.md\n" + yaml.safe_dump(meta, sort_keys=False),
    )
