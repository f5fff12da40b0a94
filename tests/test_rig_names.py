"""Formats follow the rig's sensor names: frames.csv's image_<camera>, survey/<camera>/, scans.csv's LiDARs."""

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import rasterio
import yaml

from inspect_cli.errors import InputDataError, RigError
from inspect_cli.io.tables import FRAME_COLUMNS, frame_columns, read_frames, write_table
from inspect_cli.prior.run import run as prior_run
from inspect_cli.rig import load_rig, rig_to_dict, transform_name
from inspect_cli.survey.config import SurveyConfig
from inspect_cli.survey.run import run as survey_run

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
NAMES = {"left": "cam_a", "right": "cam_b", "lidar_boom": "boom_lidar", "lidar_cabin": "roof_lidar"}


def test_frames_csv_old_and_new_columns(tmp_path):
    assert FRAME_COLUMNS[-2:] == ("image_left", "image_right")
    old = read_frames(SAMPLE / "survey" / "frames.csv")  # the sample keeps left_image / right_image
    assert old["image_left"] == old["left_image"] and old.file_columns["image_left"] == "left_image"
    rows = [[k, 0.5 * k, 1.0, 20.0, 10.0, -100.0, f"cam_a/{k}.png", f"cam_b/{k}.png"] for k in range(3)]
    write_table(tmp_path / "f.csv", frame_columns(("cam_a", "cam_b")), rows)
    t = read_frames(tmp_path / "f.csv", ("cam_a", "cam_b"))
    assert t["image_cam_b"] == ["cam_b/0.png", "cam_b/1.png", "cam_b/2.png"]
    with pytest.raises(InputDataError, match="missing column.*image_left.*or the old left_image"):
        read_frames(tmp_path / "f.csv")


def _renamed_site(tmp_path: Path) -> tuple[Path, Path]:
    """The tiny sample with its sensors renamed (NAMES): rig.yaml v2, frames.csv, survey/<camera>/, scans.csv."""
    site = tmp_path / "renamed"
    shutil.copytree(SAMPLE, site, ignore=shutil.ignore_patterns("calibration"))
    d = rig_to_dict(load_rig(SAMPLE / "truth" / "rig.yaml"))

    def r(n):
        return NAMES.get(n, n)

    d["cameras"] = {r(n): c for n, c in d["cameras"].items()}
    d["lidars"] = {r(n): v for n, v in d["lidars"].items()}
    d["stereo"] = [r(n) for n in d["stereo"]]
    d["transforms"] = {
        transform_name(r(t["parent"]), r(t["child"])): {**t, "parent": r(t["parent"]), "child": r(t["child"])}
        for t in d["transforms"].values()
    }
    rig = site / "renamed-rig.yaml"
    rig.write_text(yaml.safe_dump(d, sort_keys=False))
    for cam in ("left", "right"):
        (site / "survey" / cam).rename(site / "survey" / NAMES[cam])
    with open(site / "survey" / "frames.csv", newline="") as f:
        rows = list(csv.reader(f))
    body = [
        [
            *row[:6],
            *(p.replace(c + "/", NAMES[c] + "/") for p, c in zip(row[6:], ("left", "right"), strict=True)),
        ]
        for row in rows[1:]
    ]
    write_table(site / "survey" / "frames.csv", frame_columns(("cam_a", "cam_b")), body)
    scans = site / "survey" / "lidar" / "scans.csv"
    with open(scans, newline="") as f:
        rows = list(csv.reader(f))
    i = rows[0].index("sensor")
    write_table(scans, tuple(rows[0]), [[*row[:i], r(row[i]), *row[i + 1 :]] for row in rows[1:]])
    return site, rig


def test_renamed_sensors_give_the_same_prior_and_survey(tmp_path):
    """The same machine with other sensor names, formats following them: the same prior and survey, bit for bit."""
    site, rig = _renamed_site(tmp_path)
    a = prior_run(SAMPLE, load_rig(SAMPLE / "truth" / "rig.yaml"), out_path=tmp_path / "a.tif")
    b = prior_run(site, load_rig(rig), out_path=tmp_path / "b.tif")
    for k in ("mean_m", "var_m2", "count"):
        assert np.array_equal(getattr(a.map, k), getattr(b.map, k)), k
    cfg = SurveyConfig(method="single-view")  # multi-view too, but it costs 20 s more
    survey_run(SAMPLE, SAMPLE / "truth" / "rig.yaml", tmp_path / "a.tif", tmp_path / "sa", cfg)
    survey_run(site, rig, tmp_path / "b.tif", tmp_path / "sb", cfg)
    tifs = sorted(p.name for p in (tmp_path / "sa").glob("*.tif"))
    assert tifs and tifs == sorted(p.name for p in (tmp_path / "sb").glob("*.tif"))
    for name in tifs:
        with rasterio.open(tmp_path / "sa" / name) as fa, rasterio.open(tmp_path / "sb" / name) as fb:
            assert np.array_equal(fa.read(), fb.read(), equal_nan=True), name


def test_renamed_sensors_survive_the_mount_refinement(tmp_path):
    """--refine-mount's second survey with other names: its rig's pair is already called left/right, so it must
    not read the sweep again (it failed: missing column(s) image_left, image_right)."""
    site, rig = _renamed_site(tmp_path)
    prior_run(site, load_rig(rig), out_path=tmp_path / "p.tif")
    r = survey_run(site, rig, tmp_path / "p.tif", tmp_path / "s", SurveyConfig(), refine_mount=True)
    assert r.summary["mount_refine"] is not None and np.isfinite(r.dem.elevation).any()


def test_exports_follow_the_stereo_pair_names(tmp_path):
    from inspect_cli.calibrate import export

    _, rig = _renamed_site(tmp_path)
    k = yaml.safe_load(export.run(rig, "kalibr", tmp_path / "cc.yaml").paths[0].read_text())
    assert k["cam0"]["rostopic"] == "/cam_a/image_raw" and k["cam1"]["rostopic"] == "/cam_b/image_raw"
    T = np.asarray(k["cam1"]["T_cn_cnm1"])
    assert np.array_equal(T, load_rig(SAMPLE / "truth" / "rig.yaml").T("T_right_left"))
    r = export.run(rig, "ros", tmp_path / "ros")
    assert [p.name for p in r.paths] == ["cam_a.yaml", "cam_b.yaml"] and all(p.is_file() for p in r.paths)
    d = yaml.safe_load(rig.read_text())
    d.pop("stereo")
    rig.write_text(yaml.safe_dump(d))
    with pytest.raises(RigError, match="export needs a stereo pair"):
        export.run(rig, "opencv", tmp_path / "o.yaml")


def test_simulator_rig_kinds(tmp_path):
    """--rig-kind: the same machine less some sensors; the stages say what they miss."""
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app
    from inspect_cli.simulate.run import config_for, simulate

    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "x"), "--rig-kind", "two-stereo"])
    assert r.exit_code == 1 and "--rig-kind" in r.output and "stereo-only" in r.output
    site = tmp_path / "stereo"
    simulate(site, config_for("flat", "tiny", 0, rig_kind="stereo-only", calibration=False))
    for f in ("rig.yaml", "truth/rig.yaml"):
        rig = load_rig(site / f)
        assert rig.lidars == {} and rig.stereo_pair == ("left", "right")
        assert not any("lidar" in n for n in rig.transforms)
    assert read_frames(site / "survey" / "frames.csv").file_columns["image_left"] == "image_left"
    assert not (site / "survey" / "lidar" / "scans.csv").exists()
    assert "lidar" not in yaml.safe_load((site / "site.yaml").read_text())["survey"]
    with pytest.raises(RigError, match="prior needs at least one LiDAR"):
        prior_run(site, load_rig(site / "truth" / "rig.yaml"), out_path=None)


@pytest.mark.slow
def test_one_lidar_demo_calibrates_from_its_own_captures(tmp_path):
    """`inspect demo --rig-kind one-lidar`: the site's captures hold its one LiDAR, `calibrate all` runs c2c and
    l2c on them (l2l and s2v need two LiDARs), and the prior and the survey use the calibrated rig."""
    from inspect_cli.pipeline import run_demo

    r = run_demo(tmp_path / "demo", rig_kind="one-lidar")
    truth = load_rig(tmp_path / "demo" / "site" / "truth" / "rig.yaml")
    assert list(truth.lidars) == ["lidar_boom"]
    assert r.calibration is not None and r.rig_path == tmp_path / "demo" / "inspect" / "rig.yaml"
    assert r.calibration.plan["steps"] == ["c2c", "l2c"]
    assert r.calibration.l2l is None and r.calibration.s2v is None
    assert load_rig(r.rig_path).transforms["T_left_lidar_boom"].source == "l2c"
    assert r.prior.points_used > 0 and r.survey.summary["points"] > 0
    # Without s2v the camera's mount stays CAD's: survey.json says so.
    note = r.survey.summary["placement_note"]
    assert "no LiDAR on the boom and one on the cabin" in note and "CAD quality" in note
