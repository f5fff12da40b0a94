"""The placement calibration captures of a georeferenced simulated site: a straight drive and a tape.

Writes, under ``root/calibration/``:

- ``drive/frames.csv`` (the survey's frames.csv columns) with ``drive/{left,right}/NNNNNN.png``: the
  machine drives :data:`DRIVE_LENGTH_M` straight ahead along its own x axis on a level pad (the
  vehicle frame translates, it does not tilt), the cabin held at swing 0 and the arm at the sweep's
  pose, the cameras seeing the site's textured ground; joint columns are the readings (the paper's
  encoder and IMU noise per reading, the true offsets);
- ``drive/gnss.csv``: the cabin receiver's fixes over the drive at the survey's RTK noise (white noise
  and a random-walk bias per component, simulate/gnss.py), in the site CRS;
- ``antenna_tape.yaml``: the primary antenna's height above the track plane under the swing axis as a
  tape measures it, the true one plus :data:`TAPE_SIGMA_M` of noise (calibrate/antenna_tape.py).

and ``truth/drive.yaml``: the true swing angle held, the drive's start and end along the vehicle's x,
the true heading offset and antenna height. The drive ends where the survey's sweep stands (along 0).
Every draw comes from its own generator ``default_rng([seed, DRIVE_STREAM])``, so a site with the
drive has the same images, readings and fixes elsewhere as one without.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..geometry import make_T
from ..io.gnss import write_gnss
from ..io.tables import frame_columns, write_table
from ..kinematics import Joints, T_vehicle_sensor
from ..rig import Rig, atomic_write_text
from . import gnss as sim_gnss
from .config import GeorefConfig, SimConfig
from .sensors import CameraRenderer, RayScene
from .site_coords import SitePlacement

DRIVE_STREAM = 19
"""Second word of the drive capture's seed (issue 19): ``default_rng([seed, DRIVE_STREAM])``."""
DRIVE_LENGTH_M = 4.0
"""Length of the straight drive (the terrain ahead of the survey stand bounds it at the tiny preset)."""
DRIVE_SPEED_M_S = 0.4
"""Track speed: a slow crawl, 10 s for the drive."""
DRIVE_FRAMES = {"tiny": 9, "standard": 17}
"""Stereo frames over the drive, evenly spaced."""
TAPE_SIGMA_M = 0.01
"""1-sigma of the taped antenna height (a tape from the antenna's reference point to the track plane)."""


def drive_along_m(t_s: np.ndarray) -> np.ndarray:
    """The vehicle's travel along its x axis at ``t_s`` (0 at the drive's start), m: a constant crawl,
    standing before and after."""
    return np.clip(np.asarray(t_s, np.float64), 0.0, DRIVE_LENGTH_M / DRIVE_SPEED_M_S) * DRIVE_SPEED_M_S


def write_drive_capture(
    root: Path,
    cfg: SimConfig,
    geo: GeorefConfig,
    placement: SitePlacement,
    rig_true: Rig,
    ground: RayScene,
    albedo: Callable[[np.ndarray, np.ndarray], np.ndarray],
    sun: np.ndarray,
) -> dict:
    """Write the drive and the tape (module docstring); returns what truth/drive.yaml holds."""
    rng = np.random.default_rng([cfg.seed, DRIVE_STREAM])
    ref, other = rig_true.stereo_pair
    duration = DRIVE_LENGTH_M / DRIVE_SPEED_M_S
    start = -DRIVE_LENGTH_M  # the drive ends at the survey's stand
    n = DRIVE_FRAMES.get(cfg.preset, DRIVE_FRAMES["tiny"])
    t_f = np.linspace(0.0, duration, n)
    true_deg = np.tile([0.0, cfg.boom_deg, cfg.stick_deg, cfg.bucket_deg], (n, 1))
    read = true_deg.copy()
    read[:, 0] += -rig_true.arm.swing_offset_deg + rng.normal(0, cfg.swing_sigma_deg, n)
    read[:, 1] += -rig_true.boom_joint.imu_offset_deg + rng.normal(0, cfg.boom_sigma_deg, n)
    read[:, 2:] += rng.normal(0, 0.1, (n, 2))
    jt = Joints(*(np.radians(true_deg[:, i]) for i in range(4)))
    along = start + drive_along_m(t_f)
    shift = make_T(np.broadcast_to(np.eye(3), (n, 3, 3)), np.c_[along, np.zeros((n, 2))])
    d = root / "calibration" / "drive"
    rows = []
    names = {}
    for cam in (ref, other):
        (d / cam).mkdir(parents=True, exist_ok=True)
        T = shift @ T_vehicle_sensor(rig_true, jt, cam)
        r = CameraRenderer(rig_true.camera(cam))
        for k in range(n):
            img = r.render(ground, T[k], albedo, sun, rng, noise_dn=cfg.noise_dn)
            names[cam, k] = f"{cam}/{k:06d}.png"
            cv2.imwrite(str(d / names[cam, k]), img)
    rows = [[k, float(t_f[k]), *map(float, read[k]), names[ref, k], names[other, k]] for k in range(n)]
    write_table(d / "frames.csv", frame_columns((ref, other)), rows)

    # The fixes: the primary antenna at the held swing, carried along the drive.
    n_fix = int(math.floor((duration + 2 * geo.gnss_margin_s) * geo.gnss_rate_hz + 1e-9)) + 1
    t_g = -geo.gnss_margin_s + np.arange(n_fix) / geo.gnss_rate_hz
    T_cg = placement.T_cabin_gnss
    a_v = T_cg[:3, 3] + np.c_[start + drive_along_m(t_g), np.zeros((n_fix, 2))]
    M = placement.M_site_vehicle
    b = M[:3, :3] @ T_cg[:3, 0]
    heading = math.degrees(math.atan2(b[0], b[1])) % 360.0
    truth = sim_gnss.GnssTruth(t_g, np.zeros(n_fix), a_v @ M[:3, :3].T + M[:3, 3], np.full(n_fix, heading))
    fixes = sim_gnss.simulate_fixes(truth, geo, placement.units_per_m, rng, d / "gnss.csv")
    write_gnss(fixes.path, fixes)

    height = float(T_cg[2, 3])
    taped = height + TAPE_SIGMA_M * geo.placement_error * float(rng.normal())
    atomic_write_text(
        root / "calibration" / "antenna_tape.yaml",
        "# the GNSS antenna's height taped on the machine, see docs/calibration.md\n"
        + yaml.safe_dump(
            {"antenna": "gnss", "height_m": round(taped, 4), "height_sigma_m": TAPE_SIGMA_M}, sort_keys=False
        ),
    )
    x = T_cg[:3, 0]
    doc = {
        "swing_deg": 0.0,
        "along_m": [float(start), float(start + DRIVE_LENGTH_M)],
        "speed_m_s": DRIVE_SPEED_M_S,
        "heading_offset_deg": math.degrees(math.atan2(x[1], x[0])),
        "swing_offset_deg": float(rig_true.arm.swing_offset_deg),
        "antenna_height_m": height,
        "antenna_height_taped_m": round(taped, 4),
    }
    atomic_write_text(
        root / "truth" / "drive.yaml",
        "# the true drive of a simulated site, see docs/formats.md\n" + yaml.safe_dump(doc, sort_keys=False),
    )
    return doc
