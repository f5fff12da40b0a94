import numpy as np
import pytest

from inspect_cli.errors import InputDataError
from inspect_cli.io.pcd import read_pcd, write_pcd
from inspect_cli.io.tables import FRAME_COLUMNS, read_frames, write_table


def test_pcd_binary_round_trip_and_ascii(tmp_path):
    rng = np.random.default_rng(0)
    cols = {k: rng.normal(size=100) for k in ("x", "y", "z", "intensity")}
    back = read_pcd(write_pcd(tmp_path / "a.pcd", cols))
    for k, v in cols.items():
        assert np.allclose(back[k], v.astype(np.float32))
    (tmp_path / "b.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n"
    )
    b = read_pcd(tmp_path / "b.pcd")
    assert b["z"].tolist() == [3.0, 6.0]


def test_pcd_bad_files_name_the_file(tmp_path):
    p = write_pcd(tmp_path / "a.pcd", {"x": np.zeros(10), "y": np.zeros(10), "z": np.zeros(10)})
    (tmp_path / "t.pcd").write_bytes(p.read_bytes()[:-20])
    with pytest.raises(InputDataError, match="t.pcd: truncated"):
        read_pcd(tmp_path / "t.pcd")
    (tmp_path / "n.pcd").write_text("FIELDS a b\nSIZE 4 4\nTYPE F F\nPOINTS 0\nDATA binary\n")
    with pytest.raises(InputDataError, match="no 'x' field"):
        read_pcd(tmp_path / "n.pcd")
    with pytest.raises(InputDataError, match="not found"):
        read_pcd(tmp_path / "missing.pcd")


def test_frames_table_errors_name_column_and_line(tmp_path):
    row = [0, 0.0, 1.0, 20.0, 10.0, -100.0, "left/0.png", "right/0.png"]
    write_table(tmp_path / "f.csv", FRAME_COLUMNS, [row, [1, 0.5, "", 20.0, 10.0, -100.0, "l", "r"]])
    with pytest.raises(InputDataError, match="swing_deg.*line 3"):
        read_frames(tmp_path / "f.csv")
    write_table(tmp_path / "g.csv", FRAME_COLUMNS[:-1], [row[:-1]])
    with pytest.raises(InputDataError, match="missing column.*right_image"):
        read_frames(tmp_path / "g.csv")


def test_frames_must_be_finite_unique_and_increasing(tmp_path):
    def rows(*edits):
        r = [[k, 0.5 * k, 1.0, 20.0, 10.0, -100.0, f"left/{k}.png", f"right/{k}.png"] for k in range(4)]
        for i, j, v in edits:
            r[i][j] = v
        return r

    for edits, message in (
        ([(2, 2, "inf")], "infinite"),
        ([(2, 0, 1)], "'frame' must increase"),
        ([(3, 1, 0.5)], "'timestamp_s' must increase"),
        ([(3, 6, "left/1.png")], "same image twice"),
    ):
        write_table(tmp_path / "f.csv", FRAME_COLUMNS, rows(*edits))
        with pytest.raises(InputDataError, match=message):
            read_frames(tmp_path / "f.csv")


def test_cli_error_keeps_bracketed_text(tmp_path):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    r = CliRunner().invoke(app, ["design", "info", str(tmp_path / "nope[fu, fv].xml")])
    assert r.exit_code == 1 and "nope[fu, fv].xml" in r.output
