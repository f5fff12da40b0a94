"""The simulated sites the benchmarks measure on, made once by `inspect simulate` and reused.

A site is named by everything that defines it: scene, preset, seed and any further `inspect simulate`
options, e.g. ``smooth-slope-standard-seed0`` or ``smooth-slope-standard-seed0-blur-fraction0.1-dust-fraction0.05``.
Beside each site folder this module keeps ``<name>.provenance.json``: the spec, the command that made it, the
simulator that ran (package version and a hash of inspect_cli/simulate's sources) and the site's own record of
its simulation (site.yaml, ``simulated``). A site is reused only when all of these still match; a site this
module made that no longer matches (another simulator, another spec) is simulated again. A site folder without
a provenance file (made by hand or another job) is adopted when its site.yaml says it was simulated with
this spec by this package version, and refused otherwise: it is never overwritten.

The sites root is ``--sites DIR``, else ``$INSPECT_BENCH_SITES``, else /work/tmp-sites.

    .venv/bin/python tests/benchmarks/sites.py smooth-slope:standard:0 --check   # what would happen
    .venv/bin/python tests/benchmarks/sites.py flat:tiny:1                       # make or reuse it
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_ROOT = Path("/work/tmp-sites")
ENV_ROOT = "INSPECT_BENCH_SITES"
INSPECT = str(Path(sys.executable).parent / "inspect")
SIMULATE_CMD = (INSPECT, "-q", "simulate")
PROVENANCE_SUFFIX = ".provenance.json"


class SiteError(RuntimeError):
    """A site folder exists under the benchmark's name but cannot be trusted, or simulating it failed."""


@dataclass(frozen=True)
class SiteSpec:
    """One simulated site: what `inspect simulate` is asked for."""

    scene: str
    """`inspect simulate --scene`."""
    preset: str = "standard"
    """`inspect simulate --preset`."""
    seed: int = 0
    """`inspect simulate --seed`."""
    options: tuple[tuple[str, str], ...] = ()
    """Further `inspect simulate` options as (flag, value) pairs, e.g. (("--blur-fraction", "0.1"),); a
    flag ``--foo-bar`` is the simulator's field ``foo_bar`` in site.yaml's ``simulated`` block."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", tuple(sorted((str(f), str(v)) for f, v in self.options)))

    @property
    def name(self) -> str:
        """Folder name: every field, so that two different specs never share a folder."""
        extra = "".join(f"-{flag.lstrip('-')}{value}" for flag, value in self.options)
        # A CRS or an origin in a folder name: no ':' (GDAL reads ``X:...`` as a driver prefix) and no ','.
        extra = extra.replace(":", "").replace(",", "_")
        return f"{self.scene}-{self.preset}-seed{self.seed}{extra}"

    def args(self) -> list[str]:
        """The `inspect simulate` arguments after the output folder."""
        out = ["--scene", self.scene, "--preset", self.preset, "--seed", str(self.seed)]
        for flag, value in self.options:
            out += [flag, value]
        return out

    def record(self) -> dict:
        """The spec as stored in the provenance file."""
        return {"scene": self.scene, "preset": self.preset, "seed": self.seed, "options": dict(self.options)}

    def expected_simulated(self) -> dict:
        """The values site.yaml's ``simulated`` block must hold for a site made from this spec.

        A comma-separated value (``--site-origin E,N,H,YAW``) is the list of its numbers, as site.yaml holds it."""
        out: dict = {"scene": self.scene, "preset": self.preset, "seed": self.seed}
        for flag, value in self.options:
            parsed = yaml.safe_load(value)
            if isinstance(parsed, str) and "," in parsed:
                try:
                    parsed = [float(v) for v in parsed.split(",")]
                except ValueError:
                    pass
            out[flag.lstrip("-").replace("-", "_")] = parsed
        return out


def inspect_json(*args, check: bool = True) -> tuple[dict, str]:
    """`inspect -q ARGS --json` in a child: its JSON (the last stdout line) and, with ``check=False``, the error
    line of a failed run ('' when it ran); with ``check`` a failure ends the benchmark with its stderr."""
    r = subprocess.run(
        [sys.executable, "-m", "inspect_cli.cli.main", "-q", *map(str, args), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if r.returncode != 0:
        if check:
            raise SystemExit(f"inspect {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
        return {}, r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"
    return (json.loads(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else {}), ""


def parse_spec(text: str) -> SiteSpec:
    """``scene[:preset[:seed]][:--flag=value...]`` (the command line form of ``SiteSpec``)."""
    parts = text.split(":")
    pos = [p for p in parts if not p.startswith("--")]
    opts = tuple(tuple(p.split("=", 1)) for p in parts if p.startswith("--"))
    if not pos or len(pos) > 3 or any(len(o) != 2 for o in opts) or (len(pos) > 2 and not pos[2].isdigit()):
        raise ValueError(f"site spec {text!r}: expected scene[:preset[:seed]][:--flag=value...]")
    return SiteSpec(pos[0], pos[1] if len(pos) > 1 else "standard", int(pos[2]) if len(pos) > 2 else 0, opts)


def sites_root(value: Path | str | None = None) -> Path:
    """The sites root: ``value`` (``--sites``), else $INSPECT_BENCH_SITES, else /work/tmp-sites."""
    if value is not None:
        return Path(value)
    env = os.environ.get(ENV_ROOT)
    return Path(env) if env else DEFAULT_ROOT


def add_sites_argument(ap: argparse.ArgumentParser) -> None:
    """``--sites DIR`` and ``--dry-run`` as every benchmark script takes them."""
    ap.add_argument(
        "--sites",
        type=Path,
        default=None,
        help=f"Root of the simulated sites (default ${ENV_ROOT}, else {DEFAULT_ROOT}); made there once, reused.",
    )
    ap.add_argument(
        "--dry-run",
        action="store_true",
        help="Print which sites would be reused, adopted or simulated, and the output file; measure nothing.",
    )


_FIND_SIMULATOR = (
    "import importlib.util as u, inspect_cli as p; "
    "print(p.__version__); print(next(iter(u.find_spec('inspect_cli.simulate').submodule_search_locations)))"
)


def simulator_id() -> dict:
    """The simulator `inspect simulate` runs in this environment: package version and source hash.

    Asked of a fresh interpreter (``sys.executable``, this environment, as the ``inspect`` script runs),
    not of this process, whose path a benchmark script may have changed. The hash covers the
    inspect_cli/simulate/**.py it imports, so a site made by an older simulator is not taken for a current one.
    """
    r = subprocess.run([sys.executable, "-c", _FIND_SIMULATOR], capture_output=True, text=True, cwd="/")
    if r.returncode != 0:
        raise SiteError(f"inspect_cli.simulate is not importable (make install): {r.stderr.strip()[-500:]}")
    version, path = r.stdout.split("\n")[:2]
    pkg = Path(path)
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return {"version": f"inspect {version}", "source_sha256": h.hexdigest()}


def _read_simulated(site: Path) -> dict | None:
    try:
        doc = yaml.safe_load((site / "site.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return None
    sim = doc.get("simulated") if isinstance(doc, dict) else None
    return sim if isinstance(sim, dict) else None


def _simulated_value(simulated: dict, key: str):
    """``key`` of a ``simulated`` block, or of its ``georef`` block (where a site in a CRS keeps --crs,
    --site-origin, --placement-error)."""
    if key in simulated:
        return simulated[key]
    georef = simulated.get("georef")
    return georef.get(key) if isinstance(georef, dict) else None


def _mismatch(simulated: dict, expected: dict) -> list[str]:
    return [
        f"{k}={_simulated_value(simulated, k)!r} (want {v!r})"
        for k, v in expected.items()
        if _simulated_value(simulated, k) != v
    ]


@dataclass(frozen=True)
class Plan:
    """What ``provision`` will do with one spec under one root."""

    spec: SiteSpec
    """The site asked for."""
    path: Path
    """The site folder."""
    action: str
    """``reuse`` (ours, still matching), ``adopt`` (no provenance, site.yaml matches), ``make`` (absent),
    ``remake`` (ours, no longer matching) or ``refuse`` (not ours and not matching: left alone)."""
    reason: str = ""
    """Why, for remake and refuse."""

    def describe(self) -> str:
        return f"{self.action:6s} {self.path}" + (f"  ({self.reason})" if self.reason else "")


def provenance_path(root: Path, spec: SiteSpec) -> Path:
    return root / f"{spec.name}{PROVENANCE_SUFFIX}"


def plan(spec: SiteSpec, root: Path, simulator: dict | None = None) -> Plan:
    """Decide, without writing anything, whether the site of ``spec`` under ``root`` can be reused."""
    simulator = simulator or simulator_id()
    site = root / spec.name
    prov_file = provenance_path(root, spec)
    simulated = _read_simulated(site) if site.exists() else None
    if not site.exists():
        return Plan(spec, site, "make")
    if prov_file.is_file():
        try:
            prov = json.loads(prov_file.read_text())
        except (OSError, json.JSONDecodeError) as err:
            return Plan(spec, site, "remake", f"unreadable {prov_file.name}: {err}")
        if prov.get("spec") != spec.record():
            return Plan(spec, site, "remake", f"made from another spec: {prov.get('spec')}")
        if prov.get("simulator") != simulator:
            return Plan(spec, site, "remake", f"made by another simulator: {prov.get('simulator')}")
        if simulated is None or simulated != prov.get("simulated"):
            return Plan(spec, site, "remake", "site.yaml changed since it was made")
        bad = _mismatch(simulated, spec.expected_simulated())
        if bad:
            return Plan(spec, site, "remake", "site.yaml: " + ", ".join(bad))
        return Plan(spec, site, "reuse")
    if simulated is None:
        return Plan(spec, site, "refuse", "no site.yaml with a 'simulated' block and no provenance file")
    bad = _mismatch(simulated, {**spec.expected_simulated(), "generator": simulator["version"]})
    if bad:
        return Plan(spec, site, "refuse", "not made by this script and site.yaml differs: " + ", ".join(bad))
    return Plan(spec, site, "adopt")


def _git_commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    return r.stdout.strip() or "?"


def _write_provenance(path: Path, record: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(path)


def provision(
    spec: SiteSpec,
    root: Path,
    simulate_cmd: tuple[str, ...] | list[str] = SIMULATE_CMD,
    simulator: dict | None = None,
) -> Path:
    """The site of ``spec`` under ``root``: reused when it still matches, else simulated (minutes for ``standard``).

    Parameters
    ----------
    spec
        The site asked for.
    root
        Sites root (``sites_root``); created when missing.
    simulate_cmd
        The `inspect simulate` command to run (the output folder and ``spec.args()`` are appended).
    simulator
        The simulator's identity (``simulator_id()`` when None), compared with the provenance file's.

    Returns
    -------
    Path
        The site folder.

    Raises
    ------
    SiteError
        When a folder of that name was not made by this module and does not match ``spec``, or
        simulating failed.
    """
    simulator = simulator or simulator_id()
    root.mkdir(parents=True, exist_ok=True)
    # Two benchmarks started at once wait for one simulation of a site they share instead of racing.
    with open(root / f".{spec.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _provision_locked(spec, root, simulate_cmd, simulator)


def _provision_locked(spec: SiteSpec, root: Path, simulate_cmd, simulator: dict) -> Path:
    p = plan(spec, root, simulator)
    if p.action == "refuse":
        raise SiteError(
            f"{p.path} exists and is not the site {spec.name}: {p.reason}; move it away or choose another "
            f"sites root (--sites or ${ENV_ROOT})"
        )
    prov_file = provenance_path(root, spec)
    record = {"site": spec.name, "spec": spec.record(), "simulator": simulator}
    if p.action == "reuse":
        print(f"site {p.path}: reused", file=sys.stderr)
        return p.path
    if p.action == "adopt":
        record |= {
            "simulated": _read_simulated(p.path),
            "adopted": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        _write_provenance(prov_file, record)
        print(f"site {p.path}: adopted (its site.yaml matches; no provenance file before)", file=sys.stderr)
        return p.path
    # A failed run below must not leave the old provenance beside a new site.
    prov_file.unlink(missing_ok=True)
    cmd = [*simulate_cmd, str(p.path), *spec.args(), "--json"] + (["--force"] if p.action == "remake" else [])
    print(f"site {p.path}: simulating{' again: ' + p.reason if p.reason else ''} ...", file=sys.stderr)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SiteError(f"{' '.join(cmd)} failed (exit {r.returncode}):\n{r.stderr[-2000:]}")
    simulated = _read_simulated(p.path)
    bad = _mismatch(simulated or {}, spec.expected_simulated())
    if simulated is None or bad:
        raise SiteError(f"{p.path}: simulated, but its site.yaml does not match the spec: {', '.join(bad)}")
    record |= {
        "simulated": simulated,
        "command": cmd,
        "made": {
            "commit": _git_commit(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "seconds": round(time.perf_counter() - t0, 1),
        },
    }
    _write_provenance(prov_file, record)
    return p.path


def provision_all(specs, root: Path, dry_run: bool = False) -> dict[SiteSpec, Path]:
    """``provision`` each spec in order (or, with ``dry_run``, print its plan); the site folder of each.

    For the benchmark scripts: a ``SiteError`` ends the process with its message (exit status 1).
    """
    try:
        simulator = simulator_id()
        out = {}
        for s in dict.fromkeys(specs):
            if dry_run:
                p = plan(s, root, simulator)
                print(f"site {p.describe()}")
                out[s] = p.path
            else:
                out[s] = provision(s, root, simulator=simulator)
    except SiteError as err:
        sys.exit(f"error: {err}")
    return out


def add_scene_arguments(ap: argparse.ArgumentParser, scenes: tuple[str, ...]) -> None:
    """``--preset`` (tiny or standard) and ``--scenes`` (some of ``scenes``), for :func:`scene_specs`."""
    ap.add_argument("--preset", default="standard", choices=("tiny", "standard"))
    ap.add_argument("--scenes", nargs="+", default=list(scenes), choices=scenes)


def scene_specs(args: argparse.Namespace) -> list[SiteSpec]:
    """One site per ``--scenes`` at ``--preset``, seed 0 (:func:`add_scene_arguments`)."""
    return [SiteSpec(s, args.preset, 0) for s in args.scenes]


@dataclass(frozen=True)
class BenchCommand:
    """A benchmark script's parsed command line and the sites it measures on (not yet provisioned)."""

    args: argparse.Namespace
    """The parsed arguments: the script's own, then ``out``, ``sites`` and ``dry_run``."""
    specs: list[SiteSpec]
    """The sites the script measures on."""
    root: Path
    """The sites root (``sites_root(args.sites)``)."""

    def provision(self) -> dict[SiteSpec, Path]:
        """Make or reuse every site (``provision_all``); the site folder of each spec."""
        return provision_all(self.specs, self.root)


def bench_command(
    description: str,
    out: Path,
    specs: Callable[[argparse.Namespace], list[SiteSpec]],
    dry_run_note: Callable[[argparse.Namespace], str],
    arguments: Callable[[argparse.ArgumentParser], None] | None = None,
) -> BenchCommand | None:
    """The command line every benchmark script shares: its own ``arguments``, ``--out`` (default ``out``),
    ``--sites`` and ``--dry-run``.

    With ``--dry-run`` it prints each site's plan and ``dry_run_note(args)`` and returns None (the script
    ends, having measured nothing); otherwise the parsed command, whose ``provision()`` makes the sites.
    """
    ap = argparse.ArgumentParser(description=description)
    if arguments is not None:
        arguments(ap)
    ap.add_argument("--out", type=Path, default=out)
    add_sites_argument(ap)
    args = ap.parse_args()
    cmd = BenchCommand(args, specs(args), sites_root(args.sites))
    if args.dry_run:
        provision_all(cmd.specs, cmd.root, dry_run=True)
        print(dry_run_note(args))
        return None
    return cmd


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("specs", nargs="+", help="scene[:preset[:seed]][:--flag=value...], e.g. flat:tiny:1")
    ap.add_argument(
        "--sites", type=Path, default=None, help=f"Sites root (default ${ENV_ROOT}, else {DEFAULT_ROOT})."
    )
    ap.add_argument("--check", action="store_true", help="Only print what would be done.")
    a = ap.parse_args()
    try:
        specs = [parse_spec(s) for s in a.specs]
        for path in provision_all(specs, sites_root(a.sites), dry_run=a.check).values():
            if not a.check:
                print(path)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())


def simulated_once(w: Path, label: str, simulate: Callable[[Path], float]) -> tuple[Path, dict]:
    """``w``/site made once by ``simulate(site)`` (its seconds) and ``w``/cache.json, the record of what was made
    there (``simulate``: seconds and commit), read back on a later run. A benchmark's own cache under its
    ``--work`` folder, beside the shared site cache above: the site exists or is made, nothing else is checked."""
    from stamp import commit

    cache_file = w / "cache.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    site = w / "site"
    w.mkdir(parents=True, exist_ok=True)
    if not (site / "site.yaml").is_file():
        print(f"{label}: simulating ...", file=sys.stderr, flush=True)
        cache = {"simulate": {"seconds": round(simulate(site), 1), "commit": commit()}}
        cache_file.write_text(json.dumps(cache, indent=1) + "\n")
    return site, cache
