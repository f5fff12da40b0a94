"""One simulated site folder: ``write_site`` renders and writes it from a ``World`` (the rigs, the landscape).

The folder of docs/formats.md: site.yaml, the nominal rig.yaml, survey/ (stereo sweep, joint readings
with the paper's sensor errors, LiDAR scans), design/design.xml (LandXML TIN), calibration/ captures and
truth/ (true rig, camera poses, as-built DEM and mesh). With a ``GeorefConfig`` the site is in a CRS:
design and truth DEMs in site coordinates, site.yaml's placement, the cabin's GNSS antenna in both rigs,
survey/gnss.csv and truth/placement.yaml (simulate/site_coords.py, simulate/gnss.py), and with calibration
captures the placement's (calibration/drive/, calibration/antenna_tape.yaml: simulate/drive.py); everything
else is byte for byte the same as without. ``run.simulate`` writes one such site, ``stations.simulate_job`` a job
of them over one landscape.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .. import __version__
from ..io.dem import Dem, Grid, grid_mesh, write_dem
from ..io.gnss import write_gnss
from ..io.pcd import write_pcd
from ..io.tables import SCAN_COLUMNS, frame_columns, write_table
from ..kinematics import Joints, T_vehicle_sensor, link_poses
from ..landxml import write_landxml
from ..progress import track
from ..rig import Rig, save_rig
from ..site import SITE_SCHEMA_VERSION, write_site_yaml
from . import control as sim_control
from . import gnss as sim_gnss
from . import rigs, site_coords
from .captures import write_calibration_captures
from .config import GeorefConfig, SimConfig, sensor_rig, sweep_swing_deg
from .drive import write_drive_capture
from .poses import POSE_COLUMNS, pose_row
from .scenes import Terrain, albedo_raster, design_height, make_terrain, station_window
from .sensors import (
    LABEL_BODY,
    LABEL_TERRAIN,
    CameraRenderer,
    CompositeScene,
    RayScene,
    box_mesh,
    simulate_scan,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    root: Path
    frames: int
    images: int
    lidar_points: int
    roi_area_m2: float
    seconds: float
    georef: dict | None = None
    """For a site in a CRS: ``crs``, ``gnss_fixes`` and the true ``origin`` (site units)."""


def _sweep_joints(cfg: SimConfig, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """True joint angles (degrees) ``(N, 4)`` at times ``t_s``: swing eased from one end to the other, boom vibrating."""
    swing = sweep_swing_deg(cfg, t_s)
    phase = rng.uniform(0, 2 * np.pi)
    boom = cfg.boom_deg + cfg.vibration_deg * np.sin(2 * np.pi * 2.0 * t_s + phase)
    return np.stack(
        [swing, boom, np.full_like(t_s, cfg.stick_deg), np.full_like(t_s, cfg.bucket_deg)], axis=1
    )


def _readings(rig_true: Rig, true_deg: np.ndarray, cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """What the encoder and IMUs report: true = reading + offset, plus per-reading noise."""
    r = true_deg.copy()
    r[:, 0] += -rig_true.arm.swing_offset_deg + rng.normal(0, cfg.swing_sigma_deg, len(r))
    r[:, 1] += -rig_true.boom_joint.imu_offset_deg + rng.normal(0, cfg.boom_sigma_deg, len(r))
    r[:, 2:] += rng.normal(0, 0.1, (len(r), 2))
    return r


def _true_joints(true_deg: np.ndarray) -> Joints:
    return Joints(*np.radians(true_deg.T))


def _body_meshes(rig: Rig, j: Joints, k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    poses = link_poses(rig, j)
    return [
        box_mesh(poses[b.frame][k], b.center_m, b.half_extent_m)
        for b in rig.arm.body_boxes
        if b.frame != "cabin"
    ] + [
        box_mesh(poses["cabin"][k], b.center_m, b.half_extent_m)
        for b in rig.arm.body_boxes
        if b.frame == "cabin"
    ]


@dataclass(frozen=True)
class World:
    """What every station of a simulation shares: the machine (true and nominal rig) and the landscape."""

    rig_true: Rig
    """The machine as it is (truth/rig.yaml), at the preset's sensor resolution."""
    rig_nom: Rig
    """The machine as drawn (rig.yaml)."""
    terrain: Terrain
    """The landscape, in the vehicle frame of the (first) station."""
    tex_grid: Grid
    """Grid of the soil texture ``tex``, same frame."""
    tex: np.ndarray
    """(ny, nx) soil albedo."""


def make_world(cfg: SimConfig, rng: np.random.Generator, length_m: float = 0.0) -> World:
    """The rigs, the terrain and its texture, drawn from ``rng`` in this order; ``length_m`` extends the
    landscape along +y for a job of stations (``scenes.make_terrain``)."""
    rig_true = sensor_rig(rigs.rig_of_kind(rigs.true_rig(rng), cfg.rig_kind), cfg)
    rig_nom = sensor_rig(rigs.rig_of_kind(rigs.nominal_rig(), cfg.rig_kind), cfg)
    if cfg.sensor_names:
        rig_true, rig_nom = (r.renamed(dict(cfg.sensor_names)) for r in (rig_true, rig_nom))
    terrain = make_terrain(cfg.scene, cfg.terrain_cell_m, rng, length_m)
    tex_grid, tex = albedo_raster(terrain, cfg.texture_cell_m, rng, length_m)
    return World(rig_true, rig_nom, terrain, tex_grid, tex)


@dataclass(frozen=True)
class StationView:
    """Where one station of a job stands in the landscape, and what its site.yaml says about it."""

    name: str
    """Folder name, ``station-01`` ...; the site is named after it."""
    offset_m: float
    """The vehicle's origin along the first station's +y axis, m (a whole number of terrain cells)."""
    index: int
    """0 for the first station."""


def write_site(
    root: Path,
    cfg: SimConfig,
    world: World,
    rng: np.random.Generator,
    georef: GeorefConfig | None,
    placement: site_coords.SitePlacement | None,
    geo_rng: np.random.Generator | None,
    station: StationView | None = None,
) -> SimResult:
    """Write one complete site folder into the (existing, empty) folder ``root``.

    Every draw of the sensors' noise comes from ``rng``, those of the GNSS from ``geo_rng``. ``station``
    None: the site stands at the landscape's origin (a plain site); else the vehicle stands
    ``station.offset_m`` along the landscape's +y, which the terrain, texture and design follow.
    ``seconds`` of the result is 0 (the caller times).
    """
    rig_true, rig_nom = world.rig_true, world.rig_nom
    if station is None:
        terrain, dy = world.terrain, 0.0
    else:
        terrain, dy = station_window(world.terrain, station.offset_m), station.offset_m
    tex_grid, tex = world.tex_grid, world.tex

    def albedo(p: np.ndarray, label: np.ndarray) -> np.ndarray:
        return tex_grid.sample(tex, p[:, 0], p[:, 1] + dy if dy else p[:, 1])

    V, F = grid_mesh(terrain.grid, terrain.asbuilt_m)
    ground = RayScene()
    ground.add(V, F, LABEL_TERRAIN)
    sun = np.array(
        [
            np.cos(np.radians(50)) * np.cos(np.radians(135)),
            np.cos(np.radians(50)) * np.sin(np.radians(135)),
            np.sin(np.radians(50)),
        ]
    )
    ref, other = rig_true.stereo_pair
    lidar_names = list(rig_true.lidars)
    for d in (
        f"survey/{ref}",
        f"survey/{other}",
        "survey/lidar",
        "design",
        "truth/lidar_labels",
        "calibration",
    ):
        (root / d).mkdir(parents=True, exist_ok=True)
    # Frames: the sweep.
    t_s = np.linspace(0.0, cfg.sweep_duration_s, cfg.frames)
    true_deg = _sweep_joints(cfg, t_s, rng)
    read_deg = _readings(rig_true, true_deg, cfg, rng)
    jt = _true_joints(true_deg)
    T_v_left = T_vehicle_sensor(rig_true, jt, ref)
    T_v_right = T_vehicle_sensor(rig_true, jt, other)
    renders = {ref: CameraRenderer(rig_true.camera(ref)), other: CameraRenderer(rig_true.camera(other))}
    blurred = set(rng.choice(cfg.frames, int(round(cfg.blur_fraction * cfg.frames)), replace=False).tolist())
    rows, pose_rows = [], []
    for k in track(range(cfg.frames), "rendering survey frames"):
        gain = 1.0 + rng.normal(0, 0.04)
        mb = int(rng.integers(9, 16)) if k in blurred else 0
        names = {}
        for cam, T in ((ref, T_v_left[k]), (other, T_v_right[k])):
            img = renders[cam].render(
                ground, T, albedo, sun, rng, gain=gain, noise_dn=cfg.noise_dn, motion_blur_px=mb
            )
            names[cam] = f"{cam}/{k:06d}.png"
            cv2.imwrite(str(root / "survey" / names[cam]), img)
        rows.append([k, float(t_s[k]), *map(float, read_deg[k]), names[ref], names[other]])
        pose_rows.append([k, *pose_row(T_v_left[k]), *pose_row(T_v_right[k])])
    write_table(root / "survey" / "frames.csv", frame_columns((ref, other)), rows)
    write_table(
        root / "truth" / "poses.csv",
        ("frame", *(f"{ref}_{c}" for c in POSE_COLUMNS), *(f"{other}_{c}" for c in POSE_COLUMNS)),
        pose_rows,
    )
    write_table(
        root / "truth" / "joints.csv",
        ("frame", "timestamp_s", "swing_deg", "boom_deg", "stick_deg", "bucket_deg"),
        [[k, float(t_s[k]), *map(float, true_deg[k])] for k in range(cfg.frames)],
    )
    write_table(root / "truth" / "blurred_frames.csv", ("frame",), [[k] for k in sorted(blurred)])

    # LiDAR scans during the sweep, seeing the excavator's own arm too.
    n_pts = 0
    scan_rows = []
    ts = np.linspace(0.0, cfg.sweep_duration_s, cfg.lidar_scans)
    sdeg = _sweep_joints(cfg, ts, rng)
    sread = _readings(rig_true, sdeg, cfg, rng)
    sj = _true_joints(sdeg)
    for k in track(range(cfg.lidar_scans), "scanning LiDARs"):
        body = RayScene()
        for bv, bf in _body_meshes(rig_true, sj, k):
            body.add(bv, bf, LABEL_BODY)
        scene = CompositeScene(ground, body)
        for sensor in lidar_names:
            T = T_vehicle_sensor(
                rig_true,
                Joints(
                    *(np.atleast_1d(a[k]) for a in (sj.swing_rad, sj.boom_rad, sj.stick_rad, sj.bucket_rad))
                ),
                sensor,
            )[0]
            pts = simulate_scan(scene, rig_true.lidars[sensor], T, rng, cfg.dust_fraction)
            label = pts.pop("label")
            name = f"{sensor}_{k:06d}.pcd"
            write_pcd(root / "survey" / "lidar" / name, pts)
            # What each return really hit, for tests only: a real LiDAR does not label its points.
            np.save(root / "truth" / "lidar_labels" / f"{sensor}_{k:06d}.npy", label.astype(np.uint8))
            n_pts += label.size
            scan_rows.append([len(scan_rows), float(ts[k]), sensor, name, *map(float, sread[k])])
    if lidar_names:
        write_table(root / "survey" / "lidar" / "scans.csv", SCAN_COLUMNS, scan_rows)
        write_table(
            root / "truth" / "lidar_joints.csv",
            ("scan", "timestamp_s", "swing_deg", "boom_deg", "stick_deg", "bucket_deg"),
            [
                [i, float(ts[i // len(lidar_names)]), *map(float, sdeg[i // len(lidar_names)])]
                for i in range(len(scan_rows))
            ],
        )

    # Design as a LandXML TIN (a coarser grid: the design is smooth), truth as DEM + mesh.
    dcell = 0.1 if cfg.preset == "standard" else 0.25
    dgrid = Grid.covering(1.0, 11.0, -8.0, 8.0, dcell)
    DX, DY = dgrid.centers()
    dV, dF = grid_mesh(dgrid, design_height(cfg.scene, DX, DY + dy if dy else DY))
    truth_dems = {
        name: Dem(terrain.grid, {"elevation": z}, tags={"scene": cfg.scene})
        for name, z in (("asbuilt", terrain.asbuilt_m), ("design", terrain.design_m))
    }
    if placement is None:
        write_landxml(root / "design" / "design.xml", {f"{cfg.scene}-design": (dV, dF)})
        for name, dem in truth_dems.items():
            write_dem(root / "truth" / f"{name}.tif", dem)
    else:
        site_coords.write_design(root / "design" / "design.xml", f"{cfg.scene}-design", dV, dF, placement)
        for name, dem in truth_dems.items():
            write_dem(root / "truth" / f"{name}.tif", site_coords.site_dem(dem, placement))
            write_dem(root / "truth" / f"{name}_vehicle.tif", dem)
        rig_true = rigs.with_gnss(rig_true, placement.T_cabin_gnss, "truth")
        rig_nom = rigs.with_gnss(rig_nom, placement.T_cabin_gnss_nominal, "nominal")
    _write_roi_mesh(root / "truth" / "asbuilt.ply", terrain)
    noisy, _ = sim_control.control_points(
        terrain.grid,
        terrain.asbuilt_m,
        terrain.roi,
        (rig_true.camera(ref), rig_true.camera(other)),
        (T_v_left, T_v_right),
        cfg.seed,
    )
    sim_control.write_control(
        root / "truth" / "control.csv",
        noisy,
        None if placement is None else placement.M_site_vehicle,
    )
    save_rig(replace(rig_true, name="truth"), root / "truth" / "rig.yaml")
    save_rig(rig_nom, root / "rig.yaml")
    georef_summary = None
    if placement is not None:
        georef_summary = _write_gnss(root, cfg, georef, placement, geo_rng)

    if cfg.calibration:
        # The captures the rig's sensors can make (the stereo-only rig: stereo pairs alone).
        write_calibration_captures(root, rig_true, cfg.preset, rng)
        if placement is not None:
            # The placement's own captures (a straight drive, a taped antenna height): issue 19.
            write_drive_capture(root, cfg, georef, placement, rig_true, ground, albedo, sun)

    x0, x1, y0, y1 = terrain.roi
    site_keys = {"crs": None, "T_site_vehicle": np.eye(4).tolist()}
    survey_files = {"frames": "survey/frames.csv"}
    if lidar_names:
        survey_files["lidar"] = "survey/lidar/scans.csv"
    simulated = {
        "generator": f"inspect {__version__}",
        **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
    }
    if not cfg.sensor_names:
        # Today's names: site.yaml as before the option (the same file, byte for byte).
        simulated.pop("sensor_names")
    if placement is not None:
        site_keys = site_coords.site_yaml_keys(georef, placement)
        survey_files["gnss"] = "survey/gnss.csv"
        simulated["georef"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(georef).items()}
    name = f"{cfg.scene}-{cfg.preset}-seed{cfg.seed}"
    if station is not None:
        name = f"{name}-{station.name}"
        simulated["station"] = {"index": station.index, "offset_y_m": station.offset_m}
    write_site_yaml(
        root,
        {
            "schema_version": SITE_SCHEMA_VERSION,
            "name": name,
            "units": "metre",
            "frames": {
                "vehicle": "x forward, y left, z up; origin on the swing axis at ground level",
                "cameras": "OpenCV: x right, y down, z forward",
                "lidars": "z = spin axis",
            },
            **site_keys,
            "sensors": [*rig_true.cameras, *lidar_names],
            "roi_vehicle_m": {"xmin": x0, "xmax": x1, "ymin": y0, "ymax": y1},
            "survey": survey_files,
            "design": "design/design.xml",
            "simulated": simulated,
        },
    )
    x0, x1, y0, y1 = terrain.roi
    return SimResult(root, cfg.frames, 2 * cfg.frames, n_pts, (x1 - x0) * (y1 - y0), 0.0, georef_summary)


def _write_gnss(
    root: Path, cfg: SimConfig, geo: GeorefConfig, placement: site_coords.SitePlacement, rng
) -> dict:
    """survey/gnss.csv, truth/gnss.csv and truth/placement.yaml; returns the summary for SimResult."""
    t = sim_gnss.fix_times_s(cfg, geo)
    truth = sim_gnss.antenna_truth(cfg, t, placement.M_site_vehicle, placement.T_cabin_gnss)
    fixes = sim_gnss.simulate_fixes(truth, geo, placement.units_per_m, rng, root / "survey" / "gnss.csv")
    write_gnss(fixes.path, fixes)
    sim_gnss.write_truth(root / "truth" / "gnss.csv", truth)
    s_h, s_v, s_hd = sim_gnss.stated_sigmas(geo)
    gnss = {
        "fixes": int(t.size),
        "t_first_s": float(t[0]),
        "t_last_s": float(t[-1]),
        "stated_sigma": {"horizontal_m": s_h, "vertical_m": s_v, "heading_deg": s_hd},
    }
    site_coords.write_truth_placement(root / "truth" / "placement.yaml", geo, placement, gnss)
    return {
        "crs": placement.crs.text,
        "gnss_fixes": int(t.size),
        "origin": [float(v) for v in placement.T_site_vehicle[:3, 3]],
    }


def _write_roi_mesh(path: Path, terrain: Terrain) -> None:
    """The as-built mesh over the ROI (plus 0.5 m) as binary PLY, written with open3d."""
    import open3d as o3d

    from ..io.atomic import atomic_path

    x0, x1, y0, y1 = terrain.roi
    g = terrain.grid
    X, Y = g.centers()
    cols = np.flatnonzero((X[0] >= x0 - 0.5) & (X[0] <= x1 + 0.5))
    rws = np.flatnonzero((Y[:, 0] >= y0 - 0.5) & (Y[:, 0] <= y1 + 0.5))
    sub = Grid(
        float(X[0, cols[0]] - g.cell_m / 2),
        float(Y[rws[-1], 0] - g.cell_m / 2),
        g.cell_m,
        cols.size,
        rws.size,
    )
    V, F = grid_mesh(sub, terrain.asbuilt_m[np.ix_(rws, cols)])
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    with atomic_path(path) as tmp:
        o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False, print_progress=False)
