"""Surveying a job: every station of a job folder surveyed on its own, then merged (docs/merge.md, "A job").

    job      = load_job(JOB)                          # inspect_cli/job.py: the stations, checked
    per station, in a process pool:
      prior  = prior.run(station, rig)                # its own LiDAR scans (or the given DIR/<station>.tif)
      survey = survey.run(station, rig, prior)        # OUT/stations/<station>/
    merged   = merge.run(surveyed stations)           # OUT/dem.tif, cloud.las, merge.json
    job.json                                          # what each station did, failures named

OUT is written atomically; a station whose prior or survey fails is named in job.json (and a warning)
and the others are merged; when every station fails nothing is written. The pool is
``concurrent.futures.ProcessPoolExecutor``: one machine, its cores shared between the stations (each
station's survey gets ``threads // workers`` of them, at least one). Given a Dask scheduler, the
stations are tasks on its workers instead (survey/cluster.py; a shared filesystem), each survey with
``threads`` threads and its keyframe runs in threads, not forked: a Dask worker cannot fork.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..errors import InputDataError, InspectError, ParameterError
from ..io.atomic import atomic_dir
from ..job import Job, load_job
from ..jsonutil import to_jsonable
from ..merge import MergeConfig, MergeResult
from ..merge import run as merge_run
from ..prior import PriorConfig
from ..prior import run as prior_run
from .config import SurveyConfig
from .run import run as survey_run

log = logging.getLogger(__name__)

JOB_SCHEMA_VERSION = 1
MERGED_FILES = ("dem.tif", "cloud.las", "merge.json")
"""What merge.run writes, moved to OUT/ so that OUT reads as one survey (`inspect report OUT`)."""


@dataclass(frozen=True)
class StationTask:
    """One station's work, as sent to a worker process."""

    name: str
    site_dir: Path
    rig_path: Path
    prior_path: Path
    """The prior to read (given), or to write first (``make_prior``)."""
    make_prior: bool
    out_dir: Path
    """The station's survey folder (OUT/stations/<name>, inside the temporary OUT)."""
    survey: SurveyConfig
    prior: PriorConfig
    refine_mount: bool | None = None
    """``survey.run``'s: None refines the camera's place by the sweep where its rule says (site coordinates, a
    CAD cabin x, y), True always, False never."""


@dataclass(frozen=True)
class StationOutcome:
    """What became of one station."""

    name: str
    ok: bool
    seconds: float
    error: str | None = None
    """``ErrorType: message`` of a failed station."""
    traceback: str | None = None
    """The traceback of an unexpected (non-InspectError) failure: a bug to report."""
    prior_seconds: float = 0.0
    survey_seconds: float = 0.0


@dataclass(frozen=True)
class JobSurveyResult:
    """What ``survey_job`` wrote into ``out_dir``."""

    out_dir: Path
    stations: tuple[StationOutcome, ...]
    merge: MergeResult
    """The merge of the surveyed stations (its ``out_dir`` is where it was written before the move)."""
    summary: dict
    """The content of job.json."""

    @property
    def failed(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stations if not s.ok)


def survey_station(task: StationTask) -> StationOutcome:
    """Prior (when asked) and survey of one station; a failure is returned, not raised."""
    t0 = time.perf_counter()
    t_prior = 0.0
    try:
        from ..rig import load_rig

        rig = load_rig(task.rig_path)
        if task.make_prior:
            prior_run(task.site_dir, rig, task.prior, task.prior_path)
            t_prior = time.perf_counter() - t0
        survey_run(
            task.site_dir, rig, task.prior_path, task.out_dir, task.survey, refine_mount=task.refine_mount
        )
    except InspectError as err:
        log.warning("station %s failed: %s", task.name, err)
        return StationOutcome(task.name, False, time.perf_counter() - t0, f"{type(err).__name__}: {err}")
    except Exception as err:  # a bug: kept with its traceback in job.json, the other stations go on
        log.exception("station %s failed unexpectedly", task.name)
        return StationOutcome(
            task.name,
            False,
            time.perf_counter() - t0,
            f"{type(err).__name__}: {err}",
            traceback.format_exc(),
        )
    secs = time.perf_counter() - t0
    return StationOutcome(task.name, True, secs, prior_seconds=t_prior, survey_seconds=secs - t_prior)


def lost_station(task: StationTask, err: BaseException) -> StationOutcome:
    """A station whose task the cluster lost (a worker died, the scheduler went away), as a failure."""
    log.warning("station %s: its Dask task failed: %s: %s", task.name, type(err).__name__, err)
    return StationOutcome(task.name, False, 0.0, f"the cluster lost its task: {type(err).__name__}: {err}")


def _check(job: Job, out: Path, rig: Path | None, prior_dir: Path | None, workers: int, force: bool) -> None:
    if out.exists() and not force:
        raise ParameterError(f"output folder exists: {out} (pass `force=True` to replace it)", "force")
    o, r = out.resolve(), job.root.resolve()
    if o == r or r in o.parents or o in r.parents:
        raise InputDataError(f"output folder {out} and the job {job.root} hold one another; choose another")
    if not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"`workers` must be a whole number >= 1, got {workers}", "workers")
    if rig is not None and not rig.is_file():
        raise InputDataError(f"rig {rig} does not exist")
    for name, d in zip(job.stations, job.station_dirs, strict=True):
        if rig is None and not (d / "rig.yaml").is_file():
            raise InputDataError(f"station {name} has no rig.yaml ({d / 'rig.yaml'}); give a rig")
    if prior_dir is not None:
        if not prior_dir.is_dir():
            raise InputDataError(f"prior folder {prior_dir} does not exist")
        missing = [n for n in job.stations if not (prior_dir / f"{n}.tif").is_file()]
        if missing:
            raise InputDataError(
                f"prior folder {prior_dir} has no {', '.join(f'{n}.tif' for n in missing)} "
                "(one <station>.tif per station)"
            )


def survey_job(
    job: Job | str | os.PathLike,
    out_dir: str | os.PathLike,
    rig: str | os.PathLike | None = None,
    config: SurveyConfig = SurveyConfig(),
    prior_dir: str | os.PathLike | None = None,
    prior_config: PriorConfig = PriorConfig(),
    merge_config: MergeConfig = MergeConfig(),
    workers: int = 2,
    force: bool = False,
    scheduler: str | None = None,
    scheduler_timeout_s: float = 10.0,
    refine_mount: bool | None = None,
) -> JobSurveyResult:
    """Survey every station of ``job`` and merge them into ``out_dir``.

    Parameters
    ----------
    job : a ``Job`` or job folder.
    out_dir : folder to write: stations/<name>/ (each station's survey), priors/<name>.tif (the priors
        made here), dem.tif, cloud.las and merge.json (the merge), job.json.
    rig : one rig.yaml for every station; None: each station's own rig.yaml.
    config : the survey's configuration (``threads`` shared out between the workers).
    prior_dir : a folder with one ``<station>.tif`` prior per station; None makes each station's prior
        from its LiDAR scans with ``prior_config``.
    workers : stations surveyed at once, each in its own process (without ``scheduler``).
    force : replace ``out_dir`` if it exists.
    scheduler : address of a Dask distributed scheduler (``tcp://HOST:8786``): each station a task on
        its workers, which must see the job and ``out_dir``'s parent at the same paths; None: this
        machine's process pool.
    scheduler_timeout_s : how long to wait for the scheduler to answer and to have a worker.
    refine_mount : each station's ``survey.run(refine_mount=)`` (None: where its rule says).

    Raises
    ------
    InputDataError
        The job, the rig or a prior is missing; every station failed (each named).
    ParameterError
        ``out_dir`` exists without ``force``; ``workers`` below 1; the scheduler cannot be reached, has
        no worker, or dask.distributed is not installed (parameter ``scheduler``); nothing is written.
    """
    t0 = time.perf_counter()
    job = job if isinstance(job, Job) else load_job(job)
    out = Path(out_dir)
    rig_path = Path(rig) if rig is not None else None
    pdir = Path(prior_dir) if prior_dir is not None else None
    _check(job, out, rig_path, pdir, workers, force)
    config.validate()  # a bad option is one error before the pool, not a failure of every station
    n = len(job.stations)
    pool_size = min(workers, n)
    station_config = replace(config, threads=max(1, config.threads // pool_size))
    with contextlib.ExitStack() as stack:
        client = None
        if scheduler is not None:
            from .cluster import scheduler_client

            # Connected before OUT is begun: an unreachable scheduler leaves nothing behind.
            client = stack.enter_context(scheduler_client(scheduler, scheduler_timeout_s))
            station_config = replace(config, processes=False)
        tmp = stack.enter_context(atomic_dir(out, force=force))
        if client is not None:
            # A worker's working folder is not ours: it is sent absolute paths only.
            tmp = tmp.resolve()
            job = replace(job, station_dirs=tuple(d.resolve() for d in job.station_dirs))
            rig_path = rig_path.resolve() if rig_path else None
            pdir = pdir.resolve() if pdir else None
        (tmp / "stations").mkdir()
        if pdir is None:
            (tmp / "priors").mkdir()
        tasks = [
            StationTask(
                name,
                d,
                rig_path or d / "rig.yaml",
                pdir / f"{name}.tif" if pdir else tmp / "priors" / f"{name}.tif",
                pdir is None,
                tmp / "stations" / name,
                station_config,
                prior_config,
                refine_mount,
            )
            for name, d in zip(job.stations, job.station_dirs, strict=True)
        ]
        if client is not None:
            from .cluster import map_on_cluster

            log.info("surveying %d stations of %s on the Dask scheduler %s", n, job.root, scheduler)
            outcomes = map_on_cluster(client, survey_station, tasks, lost_station)
        elif pool_size == 1:
            log.info("surveying %d stations of %s, one at a time", n, job.root)
            outcomes = [survey_station(t) for t in tasks]
        else:
            log.info("surveying %d stations of %s, %d at a time", n, job.root, pool_size)
            with ProcessPoolExecutor(max_workers=pool_size) as pool:
                outcomes = list(pool.map(survey_station, tasks))
        ok = [t for t, o in zip(tasks, outcomes, strict=True) if o.ok]
        if not ok:
            raise InputDataError(
                f"every station of {job.root} failed: " + "; ".join(f"{o.name}: {o.error}" for o in outcomes)
            )
        merged = merge_run([t.out_dir for t in ok], tmp / ".merged", merge_config)
        for f in MERGED_FILES:
            os.replace(tmp / ".merged" / f, tmp / f)
        shutil.rmtree(tmp / ".merged")
        _final_paths(tmp / "merge.json", tmp, out)
        summary = _summary(
            job, out, tasks, outcomes, merged, pool_size, station_config, time.perf_counter() - t0
        )
        summary["scheduler"] = scheduler
        if client is not None:
            summary["workers"] = len(client.scheduler_info()["workers"])
        (tmp / "job.json").write_text(json.dumps(to_jsonable(summary), indent=2) + "\n")
    failed = [o.name for o in outcomes if not o.ok]
    if failed:
        log.warning("merged %d of %d stations; failed: %s (job.json)", len(ok), n, ", ".join(failed))
    log.info("surveyed and merged %s into %s in %.1f s", job.root, out, summary["seconds"])
    return JobSurveyResult(out, tuple(outcomes), merged, summary)


def _final_paths(merge_json: Path, tmp: Path, out: Path) -> None:
    """merge.json names each station's survey folder by where it will be once OUT is in place."""
    doc = json.loads(merge_json.read_text())
    for s in doc.get("stations", []):
        p = Path(s["survey"])
        if p.is_relative_to(tmp):
            s["survey"] = str(out / p.relative_to(tmp))
    merge_json.write_text(json.dumps(doc, indent=2) + "\n")


def _summary(
    job: Job,
    out: Path,
    tasks: list[StationTask],
    outcomes: list[StationOutcome],
    merged: MergeResult,
    pool_size: int,
    station_config: SurveyConfig,
    seconds: float,
) -> dict:
    """The content of job.json."""
    m = merged.summary
    return {
        "schema_version": JOB_SCHEMA_VERSION,
        "job": str(job.root),
        "name": job.name,
        "crs": m["crs"],
        "output": {"dem": "dem.tif", "cloud": "cloud.las", "merge": "merge.json"},
        "stations": [
            {
                "name": o.name,
                "status": "surveyed" if o.ok else "failed",
                "site": str(t.site_dir),
                "survey": f"stations/{o.name}" if o.ok else None,
                "prior": f"priors/{o.name}.tif" if t.make_prior else str(t.prior_path),
                "prior_made": t.make_prior,
                "rig": str(t.rig_path),
                "seconds": round(o.seconds, 2),
                "prior_seconds": round(o.prior_seconds, 2),
                "survey_seconds": round(o.survey_seconds, 2),
                "error": o.error,
                "traceback": o.traceback,
            }
            for t, o in zip(tasks, outcomes, strict=True)
        ],
        "surveyed": [o.name for o in outcomes if o.ok],
        "failed": [o.name for o in outcomes if not o.ok],
        "merge": {
            "overlaps": [
                {"stations": o["stations"], "area_m2": o["area_m2"], "used": o["used"]} for o in m["overlaps"]
            ],
            "shared_cells": m["shared_cells"],
            "cells": m["cells"],
            "warnings": m["warnings"],
        },
        "workers": pool_size,
        "survey_config": asdict(station_config),
        "seconds": round(seconds, 2),
    }
