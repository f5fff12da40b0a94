"""tests/benchmarks/sites.py: sites are made once, reused while they match, and never taken for another.

`inspect simulate` is replaced by a fake that writes only site.yaml (with the ``simulated`` block the real
one writes) and counts its calls, so these tests take well under a second each.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent / "benchmarks"))

import sites  # noqa: E402
from sites import SiteError, SiteSpec, parse_spec, plan, provision, sites_root  # noqa: E402

FAKE = r"""
import argparse, pathlib, shutil, sys, yaml
ap = argparse.ArgumentParser()
ap.add_argument("out"); ap.add_argument("--scene"); ap.add_argument("--preset"); ap.add_argument("--seed", type=int)
ap.add_argument("--blur-fraction", type=float, default=0.0); ap.add_argument("--dust-fraction", type=float, default=0.01)
ap.add_argument("--json", action="store_true"); ap.add_argument("--force", action="store_true")
ap.add_argument("--fail", action="store_true")
a = ap.parse_args()
out = pathlib.Path(a.out)
log = out.parent / "calls.log"
log.write_text((log.read_text() if log.exists() else "") + " ".join(sys.argv[1:]) + "\n")
if a.fail:
    sys.exit("simulated failure")
if out.exists():
    if not a.force:
        sys.exit(f"output folder exists: {out}")
    shutil.rmtree(out)
out.mkdir()
sim = {"generator": "inspect 0.1.0", "scene": a.scene, "preset": a.preset, "seed": a.seed,
       "blur_fraction": a.blur_fraction, "dust_fraction": a.dust_fraction}
(out / "site.yaml").write_text(yaml.safe_dump({"schema_version": 1, "simulated": sim}))
print("{}")
"""
SIM = {"version": "inspect 0.1.0", "source_sha256": "a" * 64}


@pytest.fixture
def fake(tmp_path) -> list[str]:
    f = tmp_path / "fake_simulate.py"
    f.write_text(FAKE)
    return [sys.executable, str(f)]


def calls(root: Path) -> list[str]:
    log = root / "calls.log"
    return log.read_text().splitlines() if log.exists() else []


def test_name_encodes_every_field_and_options_are_canonical():
    a = SiteSpec("smooth-slope", "standard", 0, (("--dust-fraction", "0.05"), ("--blur-fraction", "0.1")))
    b = SiteSpec("smooth-slope", "standard", 0, (("--blur-fraction", "0.1"), ("--dust-fraction", "0.05")))
    assert a == b and a.name == "smooth-slope-standard-seed0-blur-fraction0.1-dust-fraction0.05"
    assert SiteSpec("flat", "tiny", 2).name == "flat-tiny-seed2"
    assert a.expected_simulated() == {
        "scene": "smooth-slope",
        "preset": "standard",
        "seed": 0,
        "blur_fraction": 0.1,
        "dust_fraction": 0.05,
    }
    assert parse_spec("smooth-slope:standard:0:--blur-fraction=0.1:--dust-fraction=0.05") == a
    assert parse_spec("flat") == SiteSpec("flat", "standard", 0)
    with pytest.raises(ValueError, match="expected scene"):
        parse_spec("a:b:1:2")


def test_made_once_then_reused(tmp_path, fake):
    root = tmp_path / "sites"
    spec = SiteSpec("flat", "tiny", 1)
    assert plan(spec, root, SIM).action == "make"
    assert not root.exists()  # planning writes nothing
    p = provision(spec, root, fake, SIM)
    assert p == root / "flat-tiny-seed1" and (p / "site.yaml").is_file()
    prov = json.loads((root / "flat-tiny-seed1.provenance.json").read_text())
    assert prov["spec"] == spec.record() and prov["simulator"] == SIM and prov["simulated"]["seed"] == 1
    assert prov["command"][-1] == "--json" and "--force" not in prov["command"]
    assert provision(spec, root, fake, SIM) == p
    assert plan(spec, root, SIM).action == "reuse"
    assert len(calls(root)) == 1


def test_options_make_a_different_site(tmp_path, fake):
    root = tmp_path / "sites"
    clean = provision(SiteSpec("smooth-slope"), root, fake, SIM)
    robust = provision(SiteSpec("smooth-slope", options=(("--blur-fraction", "0.1"),)), root, fake, SIM)
    assert clean != robust
    assert yaml.safe_load((robust / "site.yaml").read_text())["simulated"]["blur_fraction"] == 0.1
    assert len(calls(root)) == 2


@pytest.mark.parametrize("change", ["simulator", "site.yaml", "provenance spec", "provenance unreadable"])
def test_a_site_of_ours_that_no_longer_matches_is_made_again(tmp_path, fake, change):
    root = tmp_path / "sites"
    spec = SiteSpec("flat", "tiny", 1)
    p = provision(spec, root, fake, SIM)
    prov_file = root / f"{spec.name}.provenance.json"
    sim = SIM
    if change == "simulator":
        sim = {**SIM, "source_sha256": "b" * 64}
    elif change == "site.yaml":
        doc = yaml.safe_load((p / "site.yaml").read_text())
        doc["simulated"]["seed"] = 7
        (p / "site.yaml").write_text(yaml.safe_dump(doc))
    elif change == "provenance spec":
        prov = json.loads(prov_file.read_text())
        prov["spec"]["seed"] = 7
        prov_file.write_text(json.dumps(prov))
    else:
        prov_file.write_text("{")
    assert plan(spec, root, sim).action == "remake"
    provision(spec, root, fake, sim)
    assert len(calls(root)) == 2 and calls(root)[-1].endswith("--force")
    assert json.loads(prov_file.read_text())["simulator"] == sim
    assert plan(spec, root, sim).action == "reuse"


def test_a_matching_site_without_provenance_is_adopted(tmp_path, fake):
    """A site made by someone else's `inspect simulate` of the same spec (e.g. the lead's baseline job)."""
    other, root = tmp_path / "other", tmp_path / "sites"
    spec = SiteSpec("crater-slope", "standard", 0)
    provision(spec, other, fake, SIM)
    root.mkdir()
    (other / spec.name).rename(root / spec.name)
    assert plan(spec, root, SIM).action == "adopt"
    assert provision(spec, root, fake, SIM) == root / spec.name
    assert calls(root) == []
    assert "adopted" in json.loads((root / f"{spec.name}.provenance.json").read_text())
    assert plan(spec, root, SIM).action == "reuse"


def test_a_job_in_a_crs_is_named_safely_and_matched_on_its_georef_block(tmp_path):
    """A job's site.yaml keeps --crs and --site-origin under ``simulated.georef``, the origin as a list."""
    opts = (("--stations", "3"), ("--crs", "EPSG:3006"), ("--site-origin", "674000,6580000,30,37"))
    spec = SiteSpec("smooth-slope", "tiny", 0, opts)
    assert spec.name == "smooth-slope-tiny-seed0-crsEPSG3006-site-origin674000_6580000_30_37-stations3"
    assert spec.expected_simulated()["site_origin"] == [674000.0, 6580000.0, 30.0, 37.0]
    root = tmp_path / "sites"
    (root / spec.name).mkdir(parents=True)
    georef = {"crs": "EPSG:3006", "site_origin": [674000.0, 6580000.0, 30.0, 37.0], "placement_error": 1.0}
    sim = {"generator": SIM["version"], "scene": "smooth-slope", "preset": "tiny", "seed": 0, "stations": 3}
    (root / spec.name / "site.yaml").write_text(
        yaml.safe_dump({"kind": "job", "simulated": {**sim, "georef": georef}})
    )
    assert plan(spec, root, SIM).action == "adopt"
    georef["site_origin"][3] = 38.0
    (root / spec.name / "site.yaml").write_text(
        yaml.safe_dump({"kind": "job", "simulated": {**sim, "georef": georef}})
    )
    p = plan(spec, root, SIM)
    assert p.action == "refuse" and "site_origin" in p.reason


@pytest.mark.parametrize("what", ["other seed", "other generator", "no site.yaml"])
def test_a_foreign_folder_that_does_not_match_is_refused_and_left_alone(tmp_path, fake, what):
    root = tmp_path / "sites"
    spec = SiteSpec("flat", "standard", 0)
    site = root / spec.name
    site.mkdir(parents=True)
    sim = {
        "generator": "inspect 0.1.0",
        **spec.expected_simulated(),
        "blur_fraction": 0.0,
        "dust_fraction": 0.01,
    }
    if what == "other seed":
        sim["seed"] = 3
    elif what == "other generator":
        sim["generator"] = "inspect 0.0.9"
    if what != "no site.yaml":
        (site / "site.yaml").write_text(yaml.safe_dump({"simulated": sim}))
    before = sorted(p.name for p in site.iterdir())
    with pytest.raises(SiteError, match=f"{spec.name} exists and is not the site"):
        provision(spec, root, fake, SIM)
    assert sorted(p.name for p in site.iterdir()) == before
    assert calls(root) == [] and not (root / f"{spec.name}.provenance.json").exists()


def test_a_failed_simulation_leaves_no_provenance(tmp_path, fake):
    root = tmp_path / "sites"
    with pytest.raises(SiteError, match="simulated failure"):
        provision(SiteSpec("flat", "tiny", 1), root, [*fake, "--fail"], SIM)
    assert not (root / "flat-tiny-seed1.provenance.json").exists()
    assert plan(SiteSpec("flat", "tiny", 1), root, SIM).action == "make"


def test_sites_root_flag_then_environment_then_default(monkeypatch, tmp_path):
    monkeypatch.delenv(sites.ENV_ROOT, raising=False)
    assert sites_root(None) == sites.DEFAULT_ROOT
    monkeypatch.setenv(sites.ENV_ROOT, str(tmp_path / "env"))
    assert sites_root(None) == tmp_path / "env"
    assert sites_root(tmp_path / "flag") == tmp_path / "flag"


def test_simulator_id_names_the_installed_simulator():
    sid = sites.simulator_id()
    assert sid["version"].startswith("inspect ") and len(sid["source_sha256"]) == 64
