"""`calibrate all`: every input checked before any work, the report folder whole or absent, the same
captures giving the same rig.yaml byte for byte."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from inspect_cli.calibrate import api, l2c
from inspect_cli.cli.main import app

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "samples" / "tiny-site"


def _site(tmp_path: Path) -> Path:
    """The tiny sample's calibration inputs (site.yaml, rig.yaml, calibration/, truth/rig.yaml) copied."""
    site = tmp_path / "site"
    shutil.copytree(SAMPLE / "calibration", site / "calibration")
    (site / "truth").mkdir()
    for f in ("site.yaml", "rig.yaml", "truth/rig.yaml"):
        shutil.copy(SAMPLE / f, site / f)
    return site


def _old_report(site: Path) -> Path:
    rep = site / "calibration" / "calibration_report"
    rep.mkdir()
    for f in ("c2c.json", "l2c.json", "l2l.json", "s2v.json", "old-marker.txt"):
        (rep / f).write_text("old\n")
    return rep


def _no_temporaries(site: Path) -> None:
    assert not [p.name for p in (site / "calibration").iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(
    ("remove", "named"),
    [
        ("calibration/boom_sweep", "boom_sweep"),
        ("calibration/boom_sweep/sweep.csv", "sweep.csv"),
        ("calibration/lidar_camera/poses.csv", "poses.csv"),
        ("calibration/stereo", "stereo"),
        ("calibration/board.yaml", "board.yaml"),
        ("rig.yaml", "rig.yaml"),
    ],
)
def test_missing_input_fails_before_any_work(tmp_path, monkeypatch, remove, named):
    site = _site(tmp_path)
    p = site / remove
    shutil.rmtree(p) if p.is_dir() else p.unlink()

    def no_work(*a, **k):
        raise AssertionError("c2c ran before the inputs were checked")

    monkeypatch.setattr("inspect_cli.calibrate.c2c.run", no_work)
    r = CliRunner().invoke(app, ["calibrate", "all", str(site)])
    assert r.exit_code == 1, r.output
    assert named in r.output and "Traceback" not in r.output
    assert not (site / "calibration" / "calibration_report").exists()
    assert not (site / "calibration" / "rig.yaml").exists()
    _no_temporaries(site)


def test_missing_scan_named_up_front(tmp_path, monkeypatch):
    site = _site(tmp_path)
    scan = sorted((site / "calibration" / "boom_sweep").rglob("*.pcd"))[-1]
    scan.unlink()
    monkeypatch.setattr("inspect_cli.calibrate.c2c.run", lambda *a, **k: pytest.fail("c2c ran"))
    r = CliRunner().invoke(app, ["calibrate", "all", str(site)])
    assert r.exit_code == 1 and "sweep.csv names 1 file(s) that do not exist" in r.output, r.output
    assert scan.name in r.output


def test_existing_report_needs_force(tmp_path, monkeypatch):
    site = _site(tmp_path)
    rep = _old_report(site)
    monkeypatch.setattr("inspect_cli.calibrate.c2c.run", lambda *a, **k: pytest.fail("c2c ran"))
    r = CliRunner().invoke(app, ["calibrate", "all", str(site)])
    assert r.exit_code == 1 and "report folder exists" in r.output and "--force" in r.output, r.output
    assert sorted(p.name for p in rep.iterdir()) == sorted(
        ["c2c.json", "l2c.json", "l2l.json", "s2v.json", "old-marker.txt"]
    )
    assert not (site / "calibration" / "rig.yaml").exists()


def test_interrupted_run_leaves_old_report_untouched(tmp_path, monkeypatch):
    """Ctrl-C after c2c wrote its report (into the temporary folder): the old report stays whole."""
    site = _site(tmp_path)
    rep = _old_report(site)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(l2c, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        api.run_all(site, force=True)
    assert all((rep / f).read_text() == "old\n" for f in ("c2c.json", "l2l.json", "old-marker.txt"))
    assert not (rep / "c2c_views.png").exists()
    assert not (site / "calibration" / "rig.yaml").exists()
    _no_temporaries(site)


@pytest.mark.slow
def test_forced_run_is_wholly_new_and_repeatable(tmp_path):
    """With --force the old report is replaced whole; a second run on the same captures gives the same
    rig.yaml byte for byte (open3d's RANSAC on one thread, seeded: calibrate/repeatable.py)."""
    site = _site(tmp_path)
    rep = _old_report(site)
    rigs = []
    for args in (
        ["-q", "calibrate", "all", str(site), "--force", "--json"],
        ["calibrate", "all", str(site), "--force"],
    ):
        r = CliRunner().invoke(app, args, terminal_width=200)
        assert r.exit_code == 0, r.output
        if "--json" in args:
            rows = {(o["step"], o["name"]): o for o in json.loads(r.stdout)["overview"]}
            assert {s for s, _ in rows} == {"c2c", "l2c", "l2l", "s2v"}
            # The sample's capture is tiny (12 lidar_camera poses, no vertical structure): l2c and l2l say so.
            assert rows["l2c", "T_left_lidar_cabin"]["verdict"].startswith(
                "poor: 12 board poses (guidance 60+)"
            )
            assert rows["l2l", "T_lidar_cabin_lidar_boom"]["verdict"].startswith(
                "poor: scene planes pin 0 of 6"
            )
            assert rows["c2c", "T_right_left"]["residual"].endswith(" px")
        else:
            assert "change deg" in r.output and "vs truth: T_boom_left" in r.output, r.output
        names = {p.name for p in rep.iterdir()}
        assert "old-marker.txt" not in names and {"c2c.json", "l2c.json", "l2l.json", "s2v.json"} <= names
        assert all((rep / f).read_text() != "old\n" for f in ("c2c.json", "l2c.json", "l2l.json", "s2v.json"))
        rigs.append((site / "calibration" / "rig.yaml").read_bytes())
        _no_temporaries(site)
    assert rigs[0] == rigs[1]


def test_standalone_c2c_refines_as_all_does(tmp_path):
    """`calibrate c2c` refines by default, as `calibrate all` does (c2c.C2CConfig.refine); --no-refine keeps
    the fixed-intrinsics stereo solve."""
    from inspect_cli.calibrate import c2c
    from inspect_cli.calibrate.board import load_board
    from inspect_cli.rig import load_rig

    cal = SAMPLE / "calibration"
    as_in_all = c2c.run(cal / "stereo", load_board(cal / "board.yaml"), rig=load_rig(SAMPLE / "rig.yaml"))
    mats = {}
    for flag in ("--refine", "--no-refine", None):
        out = tmp_path / f"{flag}.yaml"
        args = ["-q", "calibrate", "c2c", str(cal / "stereo"), "--board-file", str(cal / "board.yaml")]
        args += ["--rig", str(SAMPLE / "rig.yaml"), "-o", str(out), "--report", str(tmp_path / f"rep{flag}")]
        r = CliRunner().invoke(app, args + ([flag] if flag else []))
        assert r.exit_code == 0, r.output
        mats[flag] = load_rig(out).T("T_right_left")
        # calibrate writes rig.yaml version 2 from the sample's version 1 and reads it back.
        assert "schema_version: 2" in out.read_text() and load_rig(out).stereo_pair == ("left", "right")
    assert (mats[None] == as_in_all.T_right_left.matrix).all()
    assert (mats["--refine"] == mats[None]).all()
    assert not (mats["--no-refine"] == mats[None]).all()
