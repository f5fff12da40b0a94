"""What to simulate: ``SimConfig``, the size presets, and the rig at the preset's sensor resolution."""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import ParameterError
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
    """Also render the calibration captures."""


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
        Unknown scene or preset, or a ``blur_fraction`` / ``dust_fraction`` outside [0, 1]; it names the field.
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
