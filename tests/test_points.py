"""Point files as surveyors' controllers and CAD export them (io/points.py, docs/formats.md 'Point files')."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.errors import ControlPointError, InputDataError
from inspect_cli.io.control_points import read_control
from inspect_cli.io.points import read_points

# Three points in SWEREF 99 TM: easting ~674 000, northing ~6 580 000, the last one's height 29.95.
E = np.array([673998.5974, 674007.0346, 674002.7162])
N = np.array([6580007.1193, 6580000.8779, 6580003.8573])
Z = np.array([30.0681, 30.0769, 29.9578])


@pytest.mark.parametrize(
    "text, columns",
    [
        ("x,y,z,name\n{E0},{N0},{Z0},CP01\n{E1},{N1},{Z1},CP02\n{E2},{N2},{Z2},CP03\n", None),
        # Excel's byte-order mark, other words, units in brackets, a comment line, a blank line.
        ("\ufeffPoint,Easting (m),Northing (m),Elevation (m)\n# rover RTK\nCP01,{E0},{N0},{Z0}\n\n"
         "CP02,{E1},{N1},{Z1}\nCP03,{E2},{N2},{Z2}\n", None),
        # A European controller: semicolons and decimal commas; N before E.
        ("Pt;N;E;H\nCP01;{N0c};{E0c};{Z0c}\nCP02;{N1c};{E1c};{Z1c}\nCP03;{N2c};{E2c};{Z2c}\n", None),
        # Tabs, and a description with spaces.
        ("name\tnorthing\teasting\televation\tcode\nCP01\t{N0}\t{E0}\t{Z0}\tkerb top\n"
         "CP02\t{N1}\t{E1}\t{Z1}\tgrade\nCP03\t{N2}\t{E2}\t{Z2}\tgrade\n", None),
        # Civil 3D's PNEZD export: no header.
        ("CP01,{N0},{E0},{Z0},grade\nCP02,{N1},{E1},{Z1},grade\nCP03,{N2},{E2},{Z2},\"kerb, top\"\n", "PNEZD"),
        # Trimble's PENZD, space-delimited, with a header all the same.
        ("P E N Z D\nCP01 {E0} {N0} {Z0} g\nCP02 {E1} {N1} {Z1} g\nCP03   {E2}  {N2} {Z2} g\n", "penzd"),
    ],
)  # fmt: skip
def test_the_usual_exports_read_the_same_points(tmp_path, text, columns):
    vals = {}
    for k, a in (("E", E), ("N", N), ("Z", Z)):
        for i, v in enumerate(a):
            vals[f"{k}{i}"] = f"{v:.4f}"
            vals[f"{k}{i}c"] = f"{v:.4f}".replace(".", ",")
    p = tmp_path / "pts.txt"
    p.write_text(text.format(**vals), encoding="utf-8")
    t = read_points(p, columns)
    np.testing.assert_array_equal(t.xyz, np.c_[E, N, Z])
    assert t.names == ("CP01", "CP02", "CP03")
    c = read_control(p, columns=columns)
    np.testing.assert_array_equal(c.xyz, np.c_[E, N, Z])
    assert np.allclose(c.sigma_m, 0.01)


def test_what_cannot_be_read_is_said(tmp_path):
    p = tmp_path / "pts.csv"
    cases = [
        ("1,2,3\n4,5,6\n7,8,9\n", None, "no header row.*column order"),
        ("x,easting,y,z\n1,1,2,3\n", None, "'x', 'easting' could each be 'x'"),
        ("name,x,y\nA,1,2\n", None, "no column for z.*header is: name,x,y"),
        ("A,1,2,3\n", "PNEQ", "column order 'PNEQ'"),
        ("A,1,2,3\n", "PNEE", "column order"),
        ("A,1,2\n", "PNE", "needs E, N and Z"),
        ("A,1,2,3\nB,1,2\n", "PNEZ", "line 2 has fewer than 4 fields"),
        ("x,y,z\n1,2,3\n\n4,five,6\n", None, r"y \(y\) must be numeric: 'five' at line 4"),
        ("A,1,2,3\nB,4,5,\n", "PNEZ", r"column 4 \(z\) has an empty.*line 2"),
        ("x,y,z\n", None, "no points after the header"),
        ("", None, "empty file"),
        # A quoted decimal comma in a comma file is not a number there (it was a traceback).
        ('name,x,y,z\nA,"1,5",2,3\n', None, r"x \(x\) must be numeric: '1,5' at line 2"),
        # An empty coordinate in the first line of a file read by its order is an error, not a header.
        ("1,200,100,,cp\n2,201,101,3,cp\n", "PNEZD", r"column 4 \(z\) has an empty.*line 1"),
        # A header that contradicts the order given.
        ("Point,Easting,Northing,Elevation\nA,1,2,3\n", "PNEZ", "puts x, y elsewhere than the column order"),
        # A sigma in a unit that is not a length in m, cm or mm.
        ("x,y,z,sigma (ft)\n1,2,3,0.1\n", None, "sigma column's unit 'ft'"),
        # A line without the first line's delimiter (a footer, a broken row) is named.
        ("x;y;z\n1;2;3\n4,5,6\n", None, "line 3 has no ';'"),
    ]
    for text, columns, msg in cases:
        p.write_text(text)
        with pytest.raises(InputDataError, match=msg):
            read_points(p, columns)
    with pytest.raises(ControlPointError, match="control points .*no header row"):
        p.write_text(cases[0][0])
        read_control(p)


def test_units_encodings_and_line_ends(tmp_path):
    p = tmp_path / "pts.csv"
    # sigma in cm and mm is read in metres; CRLF line ends; a cp1252 description with an ellipsis (byte 0x85,
    # a line break to str.splitlines) and curly quotes in a name.
    p.write_bytes(
        b"Point,E,N,Z,sigma (cm),Code\r\n\x93A\x94,1,2,3,2,kerb\x85north\r\nB,4,5,6,,x\r\nC,7,8,9,0.5,x\r\n"
    )
    t = read_points(p)
    assert t.names == ("\u201cA\u201d", "B", "C")
    np.testing.assert_allclose(t.sigma_m, [0.02, np.nan, 0.005])
    c = read_control(p)
    np.testing.assert_allclose(c.sigma_m, [0.02, 0.01, 0.005])  # the empty cell takes the default
    # UTF-16 with its byte-order mark (Excel's "Unicode text"), tab-delimited.
    p.write_bytes("Point\tE\tN\tZ\nA\t1\t2\t3\nB\t4\t5\t6\nC\t7\t8\t9\n".encode("utf-16"))
    np.testing.assert_array_equal(read_points(p).xyz, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    # A P,N,E,Z,D header line in a file read by its order is skipped; it agrees with the order.
    p.write_text("P,N,E,Z,D\nA,2,1,3,x\nB,5,4,6,x\nC,8,7,9,x\n")
    np.testing.assert_array_equal(read_points(p, "PNEZD").xyz, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    # A sigma of 2 (centimetres meant, metres read) is refused as a unit slip.
    p.write_text("x,y,z,sigma\n1,2,3,2\n4,5,6,0.01\n7,8,9,0.01\n")
    with pytest.raises(ControlPointError, match="sigma 2 m .*likely another unit"):
        read_control(p)
