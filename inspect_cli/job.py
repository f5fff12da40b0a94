"""A job folder: SITE/site.yaml with ``kind: job`` over station site folders (docs/formats.md, "Job folders").

Written by `inspect ingest` (a recording of several stationary sweeps) and `inspect simulate
--stations`; read here, checked, before anything is surveyed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from .errors import InputDataError, SchemaError
from .site import SITE_SCHEMA_VERSION


@dataclass(frozen=True)
class Job:
    """A checked job folder."""

    root: Path
    """The job folder (holding site.yaml)."""
    name: str
    """site.yaml's ``name`` (the folder's name when absent)."""
    crs: str | None
    """The job's CRS (``EPSG:3006``); None when the stations are not in one."""
    design_path: Path | None
    """The design of the whole cut (site.yaml's ``design``, under ``root``); None when absent."""
    stations: tuple[str, ...]
    """Station names, in site.yaml's order."""
    station_dirs: tuple[Path, ...]
    """Each station's site folder, ``root / name``."""
    meta: dict
    """site.yaml as read."""


def _read(path: Path) -> dict | None:
    f = path / "site.yaml"
    if not f.is_file():
        return None
    try:
        d = yaml.safe_load(f.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{f}: not valid YAML ({err})") from err
    return d if isinstance(d, dict) else None


def is_job(path: str | os.PathLike) -> bool:
    """True when ``path`` is a folder whose site.yaml says ``kind: job`` (an unreadable one is not a job)."""
    try:
        d = _read(Path(path))
    except SchemaError:
        return False
    return d is not None and d.get("kind") == "job"


def load_job(path: str | os.PathLike) -> Job:
    """Read and check the job folder ``path``.

    Raises
    ------
    InputDataError
        The folder or its site.yaml is missing, or a station's folder or its site.yaml is missing.
    SchemaError
        site.yaml is not valid YAML, not of ``SITE_SCHEMA_VERSION``, not ``kind: job``, or its
        ``stations`` is not a non-empty list of distinct folder names; a non-text ``crs`` or ``design``.
    """
    root = Path(path)
    f = root / "site.yaml"
    if not root.is_dir():
        raise InputDataError(f"job folder {root} does not exist")
    d = _read(root)
    if d is None:
        if not f.is_file():
            raise InputDataError(f"not a job folder: {root} has no site.yaml")
        raise SchemaError(f"{f}: not a mapping")
    if d.get("schema_version") != SITE_SCHEMA_VERSION:
        raise SchemaError(f"{f}: schema_version must be {SITE_SCHEMA_VERSION}")
    if d.get("kind") != "job":
        raise SchemaError(f"{f}: kind is {d.get('kind')!r}, not 'job' (a single site is not a job)")
    names = d.get("stations")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise SchemaError(f"{f}: stations must be a non-empty list of station folder names")
    bad = [n for n in names if n in (".", "..") or "/" in n or "\\" in n]
    if bad:
        raise SchemaError(f"{f}: station names must be folder names inside the job, not {bad}")
    if len(set(names)) != len(names):
        raise SchemaError(f"{f}: stations lists a folder twice")
    crs = d.get("crs")
    if crs is not None and not isinstance(crs, str):
        raise SchemaError(f"{f}: crs must be text such as EPSG:3006, got {crs!r}")
    design = d.get("design")
    if design is not None and not isinstance(design, str):
        raise SchemaError(f"{f}: design must be a path relative to the job folder, got {design!r}")
    dirs = tuple(root / n for n in names)
    for n, s in zip(names, dirs, strict=True):
        if not (s / "site.yaml").is_file():
            raise InputDataError(f"{f}: station {n} has no site folder ({s}/site.yaml is missing)")
    return Job(
        root=root,
        name=str(d.get("name", root.name)),
        crs=crs or None,
        design_path=root / design if design else None,
        stations=tuple(names),
        station_dirs=dirs,
        meta=d,
    )
