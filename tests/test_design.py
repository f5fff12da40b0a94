"""Design surfaces: LandXML reading (real Civil 3D file, units, namespaces, hostile XML), other formats, sampling."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from typer.testing import CliRunner

from inspect_cli.cli.main import app
from inspect_cli.design import design_info, list_surfaces, load_design, parse_plane
from inspect_cli.errors import InputDataError, ParameterError
from inspect_cli.io.dem import Dem, Grid, grid_mesh, write_dem
from inspect_cli.landxml import read_landxml, write_landxml

# Civil 3D's own figures for ../shared/data/landxml/Example_Clean.xml (README of the issue); we compute ours
# from the points and faces and never read the file's area2DSurf/area3DSurf attributes.
CIVIL3D = {"A": (782.535, 787.571), "B": (276.289, 285.933), "C": (106.923, 116.346)}


@pytest.fixture
def example(shared_data):
    p = shared_data / "landxml" / "Example_Clean.xml"
    if not p.is_file():
        pytest.skip("Example_Clean.xml absent")
    return p


def test_example_clean_areas_match_civil3d(example):
    info = design_info(example)
    got = {s["name"]: s for s in info["surfaces"]}
    assert list(got) == ["A", "B", "C"]
    for name, (a2, a3) in CIVIL3D.items():
        # Civil 3D prints 3 decimals: agreement to half a unit of the last digit
        assert got[name]["area_2d_m2"] == pytest.approx(a2, abs=5e-4)
        assert got[name]["area_3d_m2"] == pytest.approx(a3, abs=5e-4)
    assert (got["A"]["points"], got["A"]["faces"]) == (29, 45)
    assert (got["B"]["points"], got["B"]["faces"]) == (92, 138)
    # surface C carries 64 faces marked i="1" (invisible): they are not part of the area
    assert got["C"]["faces"] == 179 and got["C"]["invisible_faces"] == 64
    assert got["A"]["z_min_m"] == pytest.approx(1.85) and got["A"]["z_max_m"] == pytest.approx(2.75)
    # points are northing-easting in the file: x (easting) is ~148e3, y (northing) ~6.399e6
    e = got["A"]["extent"]
    assert 148000 < e["xmin_m"] < e["xmax_m"] < 149000 and 6.39e6 < e["ymin_m"] < e["ymax_m"] < 6.41e6
    assert got["A"]["units"] == "meter" and got["A"]["crs"] is None


def test_example_clean_sampling_covers_the_area(example):
    s = load_design(example, "A")
    e = s.extent
    g = Grid.covering(e[0], e[1], e[2], e[3], 0.05)
    z = s.sample_grid(g)
    # cell-centre sampling: the covered area differs from the exact area by at most the boundary cells
    assert np.isfinite(z).sum() * 0.05**2 == pytest.approx(CIVIL3D["A"][0], rel=2e-3)
    assert np.nanmin(z) >= 1.85 - 1e-9 and np.nanmax(z) <= 2.75 + 1e-9


def test_select_surface(example):
    assert load_design(example, "B").name == "B"
    # the library names its parameter; the CLI shows the flag (test_cli_names_flags_for_library_parameters)
    with pytest.raises(ParameterError, match="`surface` Z"):
        load_design(example, "Z")
    with pytest.raises(ParameterError, match="choose one with `surface=NAME`"):
        load_design(example)


def _tin(nx=5, ny=4, cell=1.0, a=0.1, b=-0.05, c=2.0):
    """The plane z = a x + b y + c as a TIN with vertices at x = 0, cell, ..., (nx-1) cell (likewise y)."""
    g = Grid(-cell / 2, -cell / 2, cell, nx, ny)  # cell centres at 0, cell, 2 cell, ...
    xc, yc = g.centers()
    return grid_mesh(g, a * xc + b * yc + c)


def test_plane_tin_sampling_is_exact_and_nan_outside(tmp_path):
    pts, faces = _tin()
    p = write_landxml(tmp_path / "d.xml", {"plane": (pts, faces)})
    s = load_design(p)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-1, 5, 2000), rng.uniform(-1, 4, 2000)
    z = s.sample(x, y)
    inside = (x >= 0) & (x <= 4) & (y >= 0) & (y <= 3)
    # write_landxml rounds to 0.1 mm: that is the tolerance
    np.testing.assert_allclose(z[inside], 0.1 * x[inside] - 0.05 * y[inside] + 2.0, atol=2e-4)
    assert np.isnan(z[~inside]).all()
    assert s.area_2d_m2 == pytest.approx(12.0, abs=1e-6)
    assert s.area_3d_m2 == pytest.approx(12.0 * np.sqrt(1 + 0.1**2 + 0.05**2), rel=1e-5)
    # the main direction is the rising fall line: atan2(-0.05, 0.1)
    assert s.main_direction_deg() == pytest.approx(np.degrees(np.arctan2(-0.05, 0.1)), abs=0.1)


def test_feet_are_converted_with_a_warning(tmp_path, caplog):
    pts, faces = _tin(cell=10.0)
    p = write_landxml(tmp_path / "ft.xml", {"ft": (pts, faces)}, linear_unit="foot")
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        s = load_design(p)
    assert "converted to metres" in caplog.text
    assert s.units == "foot" and s.metres_per_unit == pytest.approx(0.3048)
    assert s.area_2d_m2 == pytest.approx(40 * 30 * 0.3048**2, rel=1e-9)
    assert s.summary()["z_max_m"] == pytest.approx(pts[:, 2].max() * 0.3048, rel=1e-6)
    assert s.notes and "foot" in s.notes[0]


LANDXML_10 = """<?xml version="1.0"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.0" version="1.0">
 <Units><Imperial linearUnit="USSurveyFoot" areaUnit="squareFoot" volumeUnit="cubicYard"/></Units>
 <CoordinateSystem epsgCode="2229" name="NAD83 / California zone 5 (ftUS)"/>
 <Surfaces><Surface name="pad"><Definition surfType="TIN">
  <Pnts><P id="10">0 0 100</P><P id="20">0 10 100</P><P id="30">10 10 100</P><P id="40">10 0 100</P></Pnts>
  <Faces><F>10 20 30</F><F i="1">10 30 40</F></Faces>
 </Definition></Surface></Surfaces>
</LandXML>
"""


def test_landxml_10_namespace_ids_invisible_and_crs(tmp_path):
    p = tmp_path / "v10.xml"
    p.write_text(LANDXML_10)
    f = read_landxml(p)
    assert f.version == "1.0" and f.crs == "EPSG:2229" and f.linear_unit == "USSurveyFoot"
    s = f.surfaces[0]
    assert len(s.faces) == 1 and s.invisible_faces == 1
    # ids 10, 20, 30 in N E Z order: (N=0,E=0), (N=0,E=10), (N=10,E=10) -> x = E, y = N
    np.testing.assert_allclose(s.points[s.faces[0]][:, :2], [[0, 0], [10, 0], [10, 10]])
    d = load_design(p)
    assert d.area_2d_m2 == pytest.approx(50 * (1200 / 3937) ** 2)


def test_no_surfaces_is_a_clear_error(tmp_path):
    p = tmp_path / "empty.xml"
    p.write_text(
        '<?xml version="1.0"?><LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2"><Surfaces/></LandXML>'
    )
    with pytest.raises(InputDataError, match="no TIN surface"):
        load_design(p)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<LandXML><Surfaces><Surface name='a'>", "not well-formed"),
        ("not xml at all", "not well-formed"),
        ("<?xml version='1.0'?><Other/>", "not <LandXML>"),
        (
            """<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>
<LandXML><Surfaces><Surface name="&lol3;"/></Surfaces></LandXML>""",
            "entities or external references",
        ),
        (
            """<?xml version="1.0"?>
<!DOCTYPE x [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<LandXML><Surfaces><Surface name="&xxe;"/></Surfaces></LandXML>""",
            "entities or external references",
        ),
    ],
    ids=["truncated", "garbage", "not-landxml", "billion-laughs", "external-entity"],
)
def test_malformed_and_hostile_xml(tmp_path, text, match):
    p = tmp_path / "bad.xml"
    p.write_text(text)
    with pytest.raises(InputDataError, match=match):
        read_landxml(p)


def test_face_with_unknown_point_id(tmp_path):
    p = tmp_path / "x.xml"
    p.write_text(LANDXML_10.replace("<F>10 20 30</F>", "<F>10 20 99</F>"))
    with pytest.raises(InputDataError, match="point id 99"):
        read_landxml(p)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        # right total count (4 x 3 = 12), wrong per element: would be read as shifted points
        ("<P id=\"10\">0 0 100</P><P id=\"20\">0 10 100</P>", "<P id=\"10\">0 0</P><P id=\"20\">0 10 100 7</P>",
         "entry 1 holds 2"),
        ("<P id=\"20\">0 10 100</P>", "<P id=\"20\">0 10 NaN</P>", "entry 2 holds a value that is not finite"),
        ("<P id=\"30\">10 10 100</P>", "<P id=\"30\">10 inf 100</P>", "not finite"),
        ("<F>10 20 30</F>", "<F>10 20</F>", "<F> entry must hold 3 numbers; entry 1 holds 2"),
    ],
    ids=["points-shifted", "nan-elevation", "inf-coordinate", "short-face"],
)  # fmt: skip
def test_point_and_face_counts_per_element(tmp_path, old, new, match):
    p = tmp_path / "x.xml"
    assert old in LANDXML_10
    p.write_text(LANDXML_10.replace(old, new))
    with pytest.raises(InputDataError, match=match):
        read_landxml(p)


def test_points_csv_xyz_and_delaunay(tmp_path):
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 10, (300, 2))
    z = 0.2 * xy[:, 0] + 1.0
    (tmp_path / "p.csv").write_text(
        "name,E,N,Z\n"
        + "".join(
            f"p{i},{a},{b},{c}\n" for i, (a, b, c) in enumerate(zip(xy[:, 0], xy[:, 1], z, strict=True))
        )
    )
    (tmp_path / "p.xyz").write_text(
        "".join(f"{a} {b} {c}\n" for a, b, c in zip(xy[:, 0], xy[:, 1], z, strict=True))
    )
    for name in ("p.csv", "p.xyz"):
        s = load_design(tmp_path / name)
        assert s.source == "points" and len(s.points) == 300
        q = rng.uniform(2, 8, (500, 2))
        np.testing.assert_allclose(s.sample(q[:, 0], q[:, 1]), 0.2 * q[:, 0] + 1.0, atol=1e-9)
    (tmp_path / "bad.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputDataError, match="names no x,y,z"):
        load_design(tmp_path / "bad.csv")


def test_ply_mesh(tmp_path):
    import open3d as o3d

    pts, faces = _tin()
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(pts), o3d.utility.Vector3iVector(faces.astype(np.int32))
    )
    o3d.io.write_triangle_mesh(str(tmp_path / "m.ply"), m)
    s = load_design(tmp_path / "m.ply")
    assert s.source == "mesh" and len(s.faces) == len(faces)
    assert s.area_2d_m2 == pytest.approx(12.0)
    assert s.sample(np.array([1.5]), np.array([1.5]))[0] == pytest.approx(0.15 - 0.075 + 2.0)


def test_geotiff_design(tmp_path):
    g = Grid(0.0, 0.0, 0.5, 20, 10)
    xc, yc = g.centers()
    z = 0.1 * xc + 0.2 * yc + 3.0  # a y term too, so that a raster read upside down would be caught
    z[0, 0] = np.nan  # row 0 = largest y: the hole is at (x 0.25, y 4.75)
    write_dem(tmp_path / "d.tif", Dem(g, {"elevation": z}))
    s = load_design(tmp_path / "d.tif")
    assert s.source == "raster"
    # triangles join cell centres: (nx-1)(ny-1) quads of 0.25 m2, minus the one quad touching the hole
    assert s.area_2d_m2 == pytest.approx((19 * 9 - 1) * 0.25)
    np.testing.assert_allclose(s.sample_grid(g)[5, 3:15], z[5, 3:15], atol=1e-5)
    zs = s.sample_grid(g)
    ok = np.isfinite(z)
    np.testing.assert_allclose(zs[ok], z[ok], atol=1e-5)
    assert np.isnan(zs[0, 0]) and np.isfinite(zs).sum() == z.size - 1
    # the quad next to the hole is missing at the largest y, not at the smallest
    near_hole, far_corner = s.sample(np.array([0.4, 0.4]), np.array([4.6, 0.4]))
    assert np.isnan(near_hole) and far_corner == pytest.approx(0.1 * 0.4 + 0.2 * 0.4 + 3.0, abs=1e-5)


def test_geotiff_design_in_a_geographic_crs_is_refused(tmp_path):
    g = Grid(11.0, 48.0, 1e-5, 10, 10)  # ~1 m cells in degrees
    xc, _ = g.centers()
    write_dem(tmp_path / "deg.tif", Dem(g, {"elevation": 500.0 + 0 * xc}, crs="EPSG:4326"))
    with pytest.raises(InputDataError, match=r"deg.tif: the raster is in a geographic CRS \(EPSG:4326"):
        load_design(tmp_path / "deg.tif")
    # a projected CRS in metres is read as before
    write_dem(
        tmp_path / "utm.tif",
        Dem(Grid(0.0, 0.0, 1.0, 10, 10), {"elevation": 500.0 + 0 * xc}, crs="EPSG:32632"),
    )
    s = load_design(tmp_path / "utm.tif")
    assert s.metres_per_unit == 1.0 and s.area_2d_m2 == pytest.approx(81.0) and not s.notes


def test_parametric_plane():
    s = parse_plane("plane:1,2,3,90,10")
    # rising at 10 % towards +y
    np.testing.assert_allclose(s.sample(np.array([1.0, 5.0]), np.array([2.0, 4.0])), [3.0, 3.2])
    assert s.main_direction_deg() == pytest.approx(90.0)
    assert s.area_2d_m2 is None and s.extent is None
    assert parse_plane("plane:1.5").sample(np.array([7.0]), np.array([-3.0]))[0] == 1.5
    with pytest.raises(ParameterError, match="plane:Z0"):
        parse_plane("plane:1,2")
    with pytest.raises(ParameterError, match="numbers"):
        parse_plane("plane:a,b,c,d,e")


def test_unknown_format_and_missing_file(tmp_path):
    (tmp_path / "d.docx").write_text("x")
    with pytest.raises(InputDataError, match="unknown design format"):
        list_surfaces(tmp_path / "d.docx")
    with pytest.raises(InputDataError, match="not found"):
        list_surfaces(tmp_path / "nope.xml")


def test_sampling_many_points_is_vectorised():
    # 2 triangles covering 4 million cells -> every candidate pair goes through the chunked path
    pts, faces = _tin(nx=2, ny=2, cell=100.0)
    from inspect_cli.design import Surface

    s = Surface("big", pts, faces, "points", "-")
    g = Grid(0.0, 0.0, 0.05, 2000, 2000)
    z = s.sample_grid(g)
    xc, yc = g.centers()
    np.testing.assert_allclose(z, 0.1 * xc - 0.05 * yc + 2.0, atol=1e-9)


def test_sampling_a_small_grid_beside_a_huge_triangle():
    # a fine TIN (0.5 m cells on 10 m x 10 m) plus one 4 km boundary triangle, all on the same plane: the
    # 4 km triangle's bounding box spans ~1e9 buckets of the fine TIN's size; only those holding points count
    from inspect_cli.design import Surface

    pts, faces = _tin(nx=21, ny=21, cell=0.5)
    big = np.array([[20.0, 0.0], [4020.0, 0.0], [20.0, 4000.0]])
    big = np.column_stack([big, 0.1 * big[:, 0] - 0.05 * big[:, 1] + 2.0])
    s = Surface("mixed", np.vstack([pts, big]), np.vstack([faces, [[441, 442, 443]]]), "points", "-")
    g = Grid(0.0, 0.0, 0.02, 1500, 500)  # x 0..30, y 0..10
    z = s.sample_grid(g)
    xc, yc = g.centers()
    covered = (xc <= 10) | (xc >= 20)  # fine TIN, then the big triangle (x - 20 + y < 4000 everywhere here)
    np.testing.assert_allclose(z[covered], 0.1 * xc[covered] - 0.05 * yc[covered] + 2.0, atol=1e-9)
    assert np.isnan(z[~covered]).all()


runner = CliRunner()


def test_cli_design_info(example):
    r = runner.invoke(app, ["design", "info", "--help"])
    assert r.exit_code == 0 and "--surface" in r.output
    r = runner.invoke(app, ["-q", "design", "info", str(example), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    for s in d["surfaces"]:
        for k in (
            "name",
            "points",
            "faces",
            "area_2d_m2",
            "area_3d_m2",
            "z_min_m",
            "z_max_m",
            "extent",
            "units",
            "crs",
        ):
            assert k in s
    assert [s["name"] for s in d["surfaces"]] == ["A", "B", "C"]
    r = runner.invoke(app, ["-q", "design", "info", str(example), "--surface", "C", "--json"])
    assert r.exit_code == 0 and [s["name"] for s in json.loads(r.stdout)["surfaces"]] == ["C"]


def test_cli_names_flags_for_library_parameters(example, tmp_path):
    """The library's `surface`, `design=FILE`, `checkpoints`, `force=True` read as the command's flags."""
    r = runner.invoke(app, ["-q", "design", "info", str(example), "--surface", "Z"])
    assert r.exit_code == 1 and "--surface Z:" in r.output and "`" not in r.output, r.output
    write_dem(tmp_path / "dem.tif", Dem(Grid(0, 0, 0.1, 10, 10), {"elevation": np.zeros((10, 10))}))
    (tmp_path / "exists").mkdir()
    rep = ["-q", "report", str(tmp_path / "dem.tif"), "-o", str(tmp_path / "r")]
    for extra, words in (
        (["--design", str(tmp_path / "none.xml")], "(pass --design FILE or --design plane:...)"),
        (["--design", "plane:x"], "--design plane:x: plane values must be numbers"),  # no emoji for :x:
        (["--design", "plane:0", "--checkpoints", str(tmp_path / "n.csv")], "--checkpoints "),
    ):
        r = runner.invoke(app, rep + extra)
        assert r.exit_code == 1 and words in r.output and "`" not in r.output, r.output
    r = runner.invoke(
        app,
        ["-q", "report", str(tmp_path / "dem.tif"), "--design", "plane:0", "-o", str(tmp_path / "exists")],
    )
    assert r.exit_code == 1 and "(pass --force to replace it)" in r.output, r.output


def test_cli_design_info_bad_input(tmp_path):
    p = tmp_path / "bad.xml"
    p.write_text("<LandXML")
    r = runner.invoke(app, ["design", "info", str(p)])
    assert r.exit_code == 1
    assert "not well-formed" in r.output and "Traceback" not in r.output


def test_scaled_surface_is_the_file_read_in_another_unit():
    g = Grid(0.0, 0.0, 1.0, 4, 3)
    xs, ys = g.centers()
    pts, faces = grid_mesh(g, 2.0 + 0.5 * xs)
    tin = _mesh_surface(pts, faces)
    ft = tin.scaled(0.3048, 0.3048)
    # a point of the surface moves with its coordinates: z(0.3048 p) = 0.3048 z(p)
    assert ft.sample(np.array([0.3048 * 1.7]), np.array([0.3048 * 1.2]))[0] == pytest.approx(
        0.3048 * (2.0 + 0.85)
    )
    assert ft.area_2d_m2 == pytest.approx(tin.area_2d_m2 * 0.3048**2)
    z_only = tin.scaled(1.0, 1 / 0.3048)
    assert z_only.extent == tin.extent and z_only.z_range_m[1] == pytest.approx(tin.z_range_m[1] / 0.3048)
    plane = parse_plane("plane:1,2,3,0,10")
    p2 = plane.scaled(0.3048, 0.3048)
    x, y = np.array([0.3048 * 5.0]), np.array([0.3048 * 2.0])
    assert p2.sample(x, y)[0] == pytest.approx(0.3048 * plane.sample(np.array([5.0]), np.array([2.0]))[0])
    pz = plane.scaled(1.0, 2.0)
    assert pz.sample(np.array([5.0]), np.array([2.0]))[0] == pytest.approx(2 * (3 + 0.1 * 4))


def test_outline_segments_are_the_boundary_edges():
    g = Grid(0.0, 0.0, 1.0, 4, 3)  # cell centres x 0.5..3.5, y 0.5..2.5: a 3 m x 2 m TIN
    xs, ys = g.centers()
    tin = _mesh_surface(*grid_mesh(g, np.zeros_like(xs)))
    seg = tin.outline_segments()
    assert seg.shape == (10, 2, 2)  # 3 + 2 + 3 + 2 unit edges
    assert np.hypot(*(seg[:, 1] - seg[:, 0]).T).sum() == pytest.approx(10.0)
    ends = seg.reshape(-1, 2)
    on_edge = (
        np.isclose(ends[:, 0], 0.5)
        | np.isclose(ends[:, 0], 3.5)
        | np.isclose(ends[:, 1], 0.5)
        | np.isclose(ends[:, 1], 2.5)
    )
    assert on_edge.all()
    assert parse_plane("plane:0").outline_segments().shape == (0, 2, 2)


def _mesh_surface(pts, faces):
    from inspect_cli.design import Surface

    return Surface("t", pts, faces.astype(np.int64), "mesh", "t.ply")
