"""Every stage checks only the sensors it uses and says which ones it needs (rig.Rig.needs)."""

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate import c2c, l2c, l2l, s2v
from inspect_cli.calibrate.board import load_board
from inspect_cli.cli.main import app
from inspect_cli.errors import RigError
from inspect_cli.prior.run import run as prior_run
from inspect_cli.rig import load_rig, rig_to_dict
from inspect_cli.simulate.rigs import nominal_rig
from inspect_cli.site import load_site
from inspect_cli.survey.sweep import load_sweep

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"


def _rig(tmp_path: Path, cameras=("left", "right"), lidars=("lidar_boom", "lidar_cabin"), stereo=True):
    """The nominal rig as a version-2 file with only the given sensors (and their transforms)."""
    d = rig_to_dict(nominal_rig())
    keep = {*cameras, *lidars}
    d["cameras"] = {n: c for n, c in d["cameras"].items() if n in cameras}
    d["lidars"] = {n: v for n, v in d["lidars"].items() if n in lidars}
    d["transforms"] = {
        n: t for n, t in d["transforms"].items() if {t["parent"], t["child"]} - {"boom", "cabin"} <= keep
    }
    if not stereo or not {"left", "right"} <= set(cameras):
        d.pop("stereo")
    p = tmp_path / "small-rig.yaml"
    p.write_text(yaml.safe_dump(d))
    return load_rig(p)


def _needs(err, *words):
    msg = str(err.value)
    assert "small-rig.yaml" in msg, msg
    for w in words:
        assert w in msg, msg


def test_prior_needs_a_lidar(tmp_path):
    rig = _rig(tmp_path, lidars=())
    with pytest.raises(RigError) as err:
        prior_run(SAMPLE, rig, out_path=None)
    _needs(err, "prior needs at least one LiDAR", "LiDARs: none")


def test_prior_with_one_lidar_passes_the_check(tmp_path):
    _rig(tmp_path, lidars=("lidar_cabin",)).needs("prior", lidars=1)


def test_survey_needs_a_stereo_pair(tmp_path):
    rig = _rig(tmp_path, cameras=("left",))
    with pytest.raises(RigError) as err:
        load_sweep(load_site(SAMPLE), rig)
    _needs(err, "survey needs a stereo pair", "cameras: left;")
    # Two cameras but no pair declared (and not named left/right) is no pair either.
    d = yaml.safe_load((tmp_path / "small-rig.yaml").read_text())
    d["cameras"]["cam_b"] = d["cameras"]["left"]
    (tmp_path / "small-rig.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(RigError, match="stereo pair"):
        load_rig(tmp_path / "small-rig.yaml").needs("survey", stereo=True)


def test_survey_needs_no_lidar(tmp_path):
    _rig(tmp_path, lidars=()).needs("survey", stereo=True)


def test_c2c_needs_two_cameras(tmp_path):
    rig = _rig(tmp_path, cameras=("left",))
    board = load_board(SAMPLE / "calibration" / "board.yaml")
    with pytest.raises(RigError) as err:
        c2c.run(SAMPLE / "calibration" / "stereo", board, rig=rig)
    _needs(err, "c2c needs two cameras", "cameras: left;")


@pytest.mark.parametrize(
    "cameras, lidars, words", [((), ("lidar_boom",), "cameras: none;"), (("left",), (), "LiDARs: none")]
)
def test_l2c_needs_a_camera_and_a_lidar(tmp_path, cameras, lidars, words):
    rig = _rig(tmp_path, cameras=cameras, lidars=lidars)
    board = load_board(SAMPLE / "calibration" / "board.yaml")
    with pytest.raises(RigError) as err:
        l2c.run(SAMPLE / "calibration" / "lidar_camera", board, rig)
    _needs(err, "l2c needs at least one camera and at least one LiDAR", words)


def test_l2l_and_s2v_need_two_lidars(tmp_path):
    rig = _rig(tmp_path, lidars=("lidar_cabin",))
    with pytest.raises(RigError) as err:
        l2l.run(SAMPLE / "calibration" / "boom_sweep", rig)
    # The sweep's LiDARs are the rig's on the boom and on the cabin: no name is assumed.
    _needs(err, "l2l needs two LiDARs", "LiDARs: lidar_cabin")
    with pytest.raises(RigError) as err:
        s2v.run(None, rig, None)
    _needs(err, "s2v needs two LiDARs")


def test_cli_prior_without_lidar_names_the_rig(tmp_path):
    _rig(tmp_path, lidars=())
    r = CliRunner().invoke(
        app, ["prior", str(SAMPLE), "--rig", str(tmp_path / "small-rig.yaml"), "-o", str(tmp_path / "p.tif")]
    )
    assert r.exit_code == 1 and "prior needs at least one LiDAR" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "p.tif").exists()
