"""The calibration library names its parameters; only the CLI (inspect_cli/cli/calibrate.py) names flags."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from inspect_cli.calibrate import api, board
from inspect_cli.cli.calibrate import FLAGS
from inspect_cli.cli.main import app
from inspect_cli.errors import ParameterError

REPO = Path(__file__).resolve().parents[1]
SITE = REPO / "samples" / "tiny-site"


def test_no_flag_in_library_strings():
    """No string literal in inspect_cli/calibrate/ holds a ``--flag``."""
    found = []
    for f in sorted((REPO / "inspect_cli" / "calibrate").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                found += [(f.name, m) for m in re.findall(r"(?<![\w-])--[a-z][\w-]*", node.value)]
    assert not found, found


def test_library_errors_name_parameters():
    with pytest.raises(ParameterError, match="^`board` '9x': expected COLSxROWS"):
        board.board_from_spec("9x", 0.03)
    with pytest.raises(ParameterError, match="^`square_m` 0.0: must be a positive length"):
        board.board_from_spec("9x6", 0.0)
    with pytest.raises(ParameterError, match="^`board` needs `square_m`"):
        api.resolve_board("9x6", None, None)


def test_cli_maps_parameters_to_flags(tmp_path):
    r = CliRunner().invoke(app, ["calibrate", "c2c", str(tmp_path), "--board", "9x6"])
    assert r.exit_code == 1 and "--board needs --square" in r.output, r.output
    r = CliRunner().invoke(app, ["calibrate", "c2c", str(tmp_path), "--board", "9x", "--square", "0.03"])
    assert r.exit_code == 1 and "--board '9x': expected COLSxROWS" in r.output, r.output
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "l2c",
            str(SITE / "calibration" / "lidar_camera"),
            "--rig",
            str(SITE / "rig.yaml"),
            "--camera",
            "nope",
            "-o",
            str(tmp_path / "rig.yaml"),
        ],
    )
    assert r.exit_code == 1 and "--camera nope: poses.csv has no image_nope column" in r.output, r.output
    assert "`" not in r.output and not (tmp_path / "rig.yaml").exists()


def test_every_mapped_flag_exists():
    """Each flag the mapping names is an option of some `inspect calibrate` command."""
    helps = "".join(
        CliRunner().invoke(app, ["calibrate", c, "--help"], terminal_width=200).output
        for c in ("c2c", "l2c", "export", "all")
    )
    for flag in FLAGS.values():
        assert flag in helps, flag
