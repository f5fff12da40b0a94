"""What to simulate: ``SimConfig``, the size presets, the rig at the preset's sensor resolution, the sweep's
true swing, and ``GeorefConfig`` (a site in a CRS, placed by the cabin's GNSS; docs/simulate.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ParameterError, SchemaError
from ..rig import Rig
from . import rigs
from .scenes import SCENES


@dataclass(frozen=True)
class SimConfig:
    """What to simulate. Presets set the sizes; the noise figures are the paper's sensor errors."""

    scene: str = "smooth-slope"
    """One of SCENES."""
    preset: str = "tiny"
    """``tiny`` (seconds, for tests) or ``standard`` (the paper's sweep: 140 stereo frames at 1280x720)."""
    seed: int = 0
    frames: int = 12
    """Stereo frames in the survey sweep."""
    image_scale: float = 0.25
    """Camera resolution relative to 1280x720 (the lens is the same)."""
    terrain_cell_m: float = 0.05
    """Spacing of the as-built mesh vertices (and of truth/asbuilt.tif)."""
    texture_cell_m: float = 0.012
    """Resolution of the soil texture."""
    swing_range_deg: tuple[float, float] = (-30.0, 30.0)
    sweep_duration_s: float = 60.0
    boom_deg: float = rigs.BOOM_SURVEY_DEG
    stick_deg: float = 10.0
    """Stick held forward and up, out of the camera's view."""
    bucket_deg: float = -100.0
    swing_sigma_deg: float = 2.0
    """Swing encoder error per reading (paper: 2 degree accuracy)."""
    boom_sigma_deg: float = 0.1
    """Boom IMU error per reading (paper: 0.1 degree)."""
    vibration_deg: float = 0.05
    """Amplitude of the boom's vibration about its axis during the sweep."""
    lidar_beams: int = 16
    lidar_azimuth: int = 512
    lidar_scans: int = 6
    """Revolutions written per LiDAR over the sweep (evenly spaced)."""
    dust_fraction: float = 0.01
    """Fraction of LiDAR returns from dust and falling soil."""
    blur_fraction: float = 0.0
    """Fraction of survey frames with motion blur (listed in truth/blurred_frames.csv)."""
    noise_dn: float = 2.0
    """Image noise, 1-sigma in 8-bit grey levels."""
    calibration: bool = True
    """Also render the calibration captures (those the rig kind's sensors can make)."""
    rig_kind: str = "standard"
    """The machine's sensors: one of ``rigs.RIG_KINDS`` (``standard``, ``one-lidar``, ``stereo-only``)."""
    sensor_names: tuple[tuple[str, str], ...] = ()
    """Sensors renamed ``(old, new)``, e.g. ``(("left", "cam_a"), ("lidar_boom", "mast_lidar"))``: the rigs,
    the survey's and the captures' files follow the new names (the same machine and draws otherwise)."""


PRESETS = {
    "tiny": {},
    "standard": dict(
        frames=140,
        image_scale=1.0,
        terrain_cell_m=0.02,
        texture_cell_m=0.003,
        lidar_beams=64,
        lidar_azimuth=1024,
        lidar_scans=60,
    ),
}


def config_for(scene: str, preset: str, seed: int, **overrides) -> SimConfig:
    """The ``SimConfig`` of ``preset`` for ``scene`` and ``seed``, with ``overrides`` of its fields.

    Raises
    ------
    ParameterError
        Unknown scene, preset or rig kind, or a ``blur_fraction`` / ``dust_fraction`` outside [0, 1]; it names the field.
    """
    if preset not in PRESETS:
        raise ParameterError(
            f"SimConfig.preset: unknown preset '{preset}' (choose tiny or standard)", parameter="preset"
        )
    if scene not in SCENES:
        raise ParameterError(
            f"SimConfig.scene: unknown scene '{scene}' (choose one of: {', '.join(SCENES)})",
            parameter="scene",
        )
    kind = overrides.get("rig_kind", "standard")
    if kind not in rigs.RIG_KINDS:
        raise ParameterError(
            f"SimConfig.rig_kind: unknown rig kind '{kind}' (choose one of: {', '.join(rigs.RIG_KINDS)})",
            parameter="rig_kind",
        )
    for name in ("blur_fraction", "dust_fraction"):
        v = overrides.get(name, 0.0)
        if not 0.0 <= v <= 1.0:  # also false for NaN
            raise ParameterError(f"SimConfig.{name} must be a fraction in [0, 1], got {v}", parameter=name)
    return SimConfig(scene=scene, preset=preset, seed=seed, **{**PRESETS[preset], **overrides})


def sensor_rig(rig: Rig, cfg: SimConfig) -> Rig:
    """``rig`` with the LiDARs' beams and azimuth samples of ``cfg`` and its cameras scaled by ``cfg.image_scale``."""
    lidars = {
        n: replace(lid, beams=cfg.lidar_beams, azimuth_samples=cfg.lidar_azimuth)
        for n, lid in rig.lidars.items()
    }
    out = replace(rig, lidars=lidars)
    return rigs.scaled_rig(out, cfg.image_scale) if cfg.image_scale != 1.0 else out


def sweep_swing_deg(cfg: SimConfig, t_s: np.ndarray) -> np.ndarray:
    """True swing angle (degrees) at times ``t_s``: eased from one end of ``swing_range_deg`` to the other.

    Still before 0 and after ``sweep_duration_s``: the cabin waits at the ends.
    """
    a, b = cfg.swing_range_deg
    u = np.clip(t_s / cfg.sweep_duration_s, 0, 1)
    return a + (b - a) * (1 - np.cos(np.pi * u)) / 2


@dataclass(frozen=True)
class GeorefConfig:
    """A georeferenced site: where the vehicle stands in a CRS, and the errors of what places it there.

    Horizontal figures are per axis (easting and northing each); every error is scaled by
    ``placement_error``. The receiver's figures are RTK-like.
    """

    crs: str
    """The site's projected CRS (``EPSG:3006``; its authority code when it has one), x, y and z in one
    unit (metres or feet)."""
    site_origin: tuple[float, float, float, float]
    """E, N, H of the vehicle origin in the CRS's units and the grid azimuth of the vehicle's x axis, deg
    (clockwise from grid north)."""
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    """True roll (about the vehicle's x) and pitch (about its y) of the vehicle, deg; (0, 0) is level."""
    placement_error: float = 1.0
    """Scale on every error below: 0 makes site.yaml's placement, the antenna mount and the fixes exact."""
    gnss_rate_hz: float = 10.0
    """Fixes per second in survey/gnss.csv."""
    gnss_margin_s: float = 1.0
    """The fixes start this long before the sweep's first frame and end this long after its last."""
    gnss_white_horizontal_m: float = 0.01
    """1-sigma white noise of each fix's easting and northing."""
    gnss_white_vertical_m: float = 0.02
    """1-sigma white noise of each fix's height."""
    gnss_white_heading_deg: float = 0.05
    """1-sigma white noise of each fix's heading."""
    gnss_bias_horizontal_m: float = 0.01
    """Standard deviation the random-walk bias of easting and northing reaches over ``gnss_bias_period_s``."""
    gnss_bias_vertical_m: float = 0.015
    """The same for the height."""
    gnss_bias_heading_deg: float = 0.05
    """The same for the heading."""
    gnss_bias_period_s: float = 300.0
    """Time over which the bias walk reaches the ``gnss_bias_*`` figures (per step: std * sqrt(dt / period))."""
    gnss_bias_start_s: float = 300.0
    """How long the walk has run at the first fix (the receiver was on before the sweep)."""
    placement_sigma_horizontal_m: float = 0.02
    """1-sigma error of site.yaml's ``T_site_vehicle`` (the placement before GNSS), per horizontal axis."""
    placement_sigma_vertical_m: float = 0.03
    """The same, vertical."""
    placement_sigma_heading_deg: float = 0.1
    """The same, azimuth of the vehicle's x axis (the tilt is kept: the machine's inclinometer levels it)."""
    antenna_lever_arm_sigma_m: float = 0.02
    """1-sigma error, per axis, of the primary antenna's position on the cabin (truth vs CAD)."""
    antenna_heading_offset_sigma_deg: float = 0.3
    """1-sigma error of the baseline's direction on the cabin (truth vs CAD)."""


MAX_TILT_DEG = 20.0
"""Largest roll or pitch the simulator places a machine at (tracked excavators work up to about this)."""


def _floats(value, n: int, name: str, form: str) -> tuple[float, ...]:
    """``value`` (text ``a,b,...`` or a sequence) as ``n`` finite floats, or a ParameterError naming ``name``."""
    try:
        parts = str(value).split(",") if isinstance(value, str) else list(value)
        v = tuple(float(p) for p in parts)
    except (TypeError, ValueError) as err:
        raise ParameterError(
            f"GeorefConfig.{name}: {value!r} is not {n} numbers {form}", parameter=name
        ) from err
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ParameterError(
            f"GeorefConfig.{name}: expected {n} finite numbers {form}, got {value!r}", parameter=name
        )
    return v


def georef_for(
    crs: str | None,
    site_origin=None,
    tilt_deg=None,
    placement_error: float | None = None,
    gnss_rate_hz: float | None = None,
) -> GeorefConfig | None:
    """The checked ``GeorefConfig``, or None when nothing is given (a vehicle-frame site).

    ``site_origin`` is ``E,N,H,YAW_DEG`` as text or four numbers, ``tilt_deg`` ``ROLL,PITCH``. Unset
    values (None) take the defaults.

    Raises
    ------
    ParameterError
        Naming the field: an unknown, geographic or mixed-unit CRS, a missing or malformed site origin,
        a tilt beyond ``MAX_TILT_DEG``, a negative placement error, a rate not in (0, 100] Hz, or any
        of them given without a CRS.
    """
    given = {
        "site_origin": site_origin,
        "tilt_deg": tilt_deg,
        "placement_error": placement_error,
        "gnss_rate_hz": gnss_rate_hz,
    }
    if crs is None:
        for name, v in given.items():
            if v is not None:
                raise ParameterError(
                    f"GeorefConfig.{name} is given without GeorefConfig.crs (it places the site in a CRS)",
                    parameter=name,
                )
        return None
    from ..georef import load_crs
    from ..landxml import linear_unit_for

    try:
        c = load_crs(crs, "GeorefConfig.crs")
    except SchemaError as err:
        raise ParameterError(str(err), parameter="crs") from err
    if abs(c.metres_per_unit - c.metres_per_vertical_unit) > 1e-12:
        raise ParameterError(
            f"GeorefConfig.crs: {crs} has heights in {c.vertical_unit} and easting/northing in "
            f"{c.horizontal_unit}; the simulator needs one unit for both",
            parameter="crs",
        )
    if linear_unit_for(c.metres_per_unit) is None:
        raise ParameterError(
            f"GeorefConfig.crs: {crs} is in {c.horizontal_unit}, which LandXML cannot state (metres or feet only)",
            parameter="crs",
        )
    if site_origin is None:
        raise ParameterError(
            "GeorefConfig.site_origin is required with GeorefConfig.crs: E,N,H,YAW_DEG (the vehicle origin in "
            "the CRS's units and its x axis's grid azimuth)",
            parameter="site_origin",
        )
    origin = _floats(site_origin, 4, "site_origin", "E,N,H,YAW_DEG")
    tilt = (0.0, 0.0) if tilt_deg is None else _floats(tilt_deg, 2, "tilt_deg", "ROLL,PITCH (degrees)")
    if max(abs(t) for t in tilt) > MAX_TILT_DEG:
        raise ParameterError(
            f"GeorefConfig.tilt_deg: {tilt} exceeds {MAX_TILT_DEG:g} deg of roll or pitch",
            parameter="tilt_deg",
        )
    err = 1.0 if placement_error is None else float(placement_error)
    if not (math.isfinite(err) and err >= 0):
        raise ParameterError(
            f"GeorefConfig.placement_error must be a scale >= 0 (1 = the nominal errors, 0 = none), got {err}",
            parameter="placement_error",
        )
    rate = 10.0 if gnss_rate_hz is None else float(gnss_rate_hz)
    if not 0 < rate <= 100:  # also false for NaN
        raise ParameterError(
            f"GeorefConfig.gnss_rate_hz must be in (0, 100] fixes per second, got {rate}",
            parameter="gnss_rate_hz",
        )
    return GeorefConfig(crs=c.text, site_origin=origin, tilt_deg=tilt, placement_error=err, gnss_rate_hz=rate)
