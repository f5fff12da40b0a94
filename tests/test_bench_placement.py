"""tests/benchmarks/bench_placement.py's pure helpers: the control/checkpoint split, the pooled RMS, the
budget ratio target, the capture hash and the control fit's words."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "benchmarks"))

import bench_placement as bp  # noqa: E402


def test_split_control_takes_the_first_rows_and_never_the_checkpoints():
    rows = [{"name": f"CP{i:02d}"} for i in range(1, 21)]
    assert [r["name"] for r in bp.split_control(rows, 3)] == ["CP01", "CP02", "CP03"]
    assert len(bp.split_control(rows, 5)) == 5
    on = bp.split_control(rows, 5, ("CP01", "CP03"))
    assert [r["name"] for r in on] == ["CP02", "CP04", "CP05", "CP06", "CP07"]
    assert len(bp.split_control(rows, 5, tuple(f"CP{i:02d}" for i in range(1, 8)))) == 3  # rows 8-10 only
    with pytest.raises(ValueError):
        bp.split_control(rows, bp.CHECKPOINTS_FROM + 1)


def test_pooled_rms_weights_runs_equally():
    assert bp.pooled_rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert bp.pooled_rms([2.0]) == 2.0
    assert math.isnan(bp.pooled_rms([]))


def test_within_ratio_is_two_sided():
    assert bp.within_ratio(1.2, 1.0) and bp.within_ratio(1.0, 1.2)
    assert not bp.within_ratio(1.21, 1.0) and not bp.within_ratio(1.0, 1.21)
    assert not bp.within_ratio(1.0, 0.0)


def test_capture_hash_follows_the_calibration_inputs_only(tmp_path):
    def site(root: Path, survey: str) -> Path:
        (root / "calibration" / "stereo").mkdir(parents=True)
        (root / "truth").mkdir()
        (root / "survey").mkdir()
        (root / "calibration" / "stereo" / "a.png").write_bytes(b"board")
        (root / "rig.yaml").write_text("nominal")
        (root / "truth" / "rig.yaml").write_text("true")
        (root / "survey" / "frames.csv").write_text(survey)
        return root

    a, b = site(tmp_path / "a", "one scene"), site(tmp_path / "b", "another scene")
    assert bp.capture_hash(a) == bp.capture_hash(b)
    (b / "calibration" / "stereo" / "a.png").write_bytes(b"board, other noise")
    assert bp.capture_hash(a) != bp.capture_hash(b)


def test_fit_word():
    assert bp.fit_word({"applied": True}) == "applied"
    kept = {"applied": False, "reason": "the correction is within the points' noise (chi-square 0.4): kept"}
    assert bp.fit_word(kept) == "kept: is within the points' noise"


def test_render_a_partial_run(tmp_path):
    import argparse

    runs = [
        bp.Run("flat", 0, "calibrated", 0, 1.0, 1.5, 0.2, 1.6, 1.5, 0.9),
        bp.Run("flat", 0, "calibrated", 3, None, None, None, None, None, None, "refused: off the area"),
        bp.Run("flat", 0, "calibrated", 5, 0.5, 0.8, 0.1, 0.8, 1.4, 0.6, "applied", (), ("CP04",)),
        bp.Run("flat", 0, "calibrated", 5, 0.7, 0.8, 0.1, 0.8, 1.4, 0.6, "applied", (), (), True),
        bp.Run("flat", 0, "true", 0, 0.9, 0.5, -0.9, 1.0, 1.4, 0.7),
    ]
    seconds = {("flat", 0): {"simulate": 10.0, "calibrate": 20.0, "calibrated_on": "flat seed 0",
                             "captures": "abc", "prior": 1.0, "survey": 2.0, "evaluate": 3.0}}  # fmt: skip
    args = argparse.Namespace(preset="tiny", scenes=["flat", "smooth-slope"], seeds=[0])
    text = bp.render(args, "_stamp_", runs, seconds, [("flat", 0), ("smooth-slope", 0)])
    assert "Sites done (1 of 2): flat seed 0." in text
    assert "Not run" in text and "smooth-slope seed 0" in text
    assert "ratio 1.07" in text and "**met**" in text  # 1.6 / 1.5
    assert "| flat | 5 | 1 | 0 | 0.50 | 0.80 | met |" in text
    assert "| flat | 5 on area | 1 | 0 | 0.70 | 0.80 | not met |" in text
    assert "off area CP04" in text
