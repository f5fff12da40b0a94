"""L2L: the cabin LiDAR to boom LiDAR transform at every boom angle of a boom sweep.

Per step (:func:`~inspect_cli.calibrate.registration.register`): planar patches are extracted from both
scans (:mod:`~inspect_cli.calibrate.patches`), associated through the starting estimate (normals within
``match_angle_deg``, patches overlapping), and the transform is solved in closed form from the matched
planes (normals by Kabsch/SVD, translation by least squares on the plane offsets:
:func:`~inspect_cli.calibrate.planes.solve_plane_pairs`). That estimate is refined by open3d ICP
(point-to-plane, Tukey robust kernel) on the whole shared scene. Without usable planes (``global_init=True``
or too few matches) the start comes from FPFH features + RANSAC (as in the EGTN terrain-sensing paper,
section 3.1.1), then ICP.

The starting estimate of the first step is the rig's kinematics at the IMU reading; later steps start
from the previous solution turned by the IMU's angle change about the rig's boom axis
(:func:`~inspect_cli.calibrate.sweep.register_sweep`).

Both LiDARs' range offsets are then re-estimated from the sweep's shared planar patches (transform, one
plane per patch and the two offsets jointly, on the range residual of every point: the maximum-likelihood
problem for noise along the rays), and the ICP runs again with them
(:func:`~inspect_cli.calibrate.sweep.sweep_range_offsets`). Last, each step takes the transform of its
scene's planar patches where they pin it (:func:`~inspect_cli.calibrate.sweep.scene_transform_steps`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import CalibrationError
from ..geometry import pose_error
from ..rig import V1_SWEEP_LIDARS, Rig, Transform, save_rig
from . import _report
from .l2l_config import L2LConfig
from .range_offset import OffsetMAP, OffsetPrior, map_offset, prior_sigma_m, why
from .repeatable import open3d_repeatable
from .sweep import StepResult, Sweep, load_sweep, register_sweep, scene_transform_steps, sweep_range_offsets

__all__ = ["L2LConfig", "L2LResult", "StepResult", "kept_sweep_offsets", "run", "transforms_from_result"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class L2LResult:
    steps: tuple[StepResult, ...]
    warnings: tuple[str, ...]
    rig: Rig
    rig_path: Path | None
    report_path: Path | None
    source: str = V1_SWEEP_LIDARS[0]
    """The boom LiDAR registered at every step."""
    target: str = V1_SWEEP_LIDARS[1]
    """The cabin LiDAR it is registered onto."""
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {
            "name": f"T_{self.target}_{self.source}",
            "steps": [
                {
                    "step": s.step,
                    "boom_deg": s.boom_reading_deg,
                    "matrix": _report.mat_list(s.T),
                    "sigma": _report.sigma_summary(s.covariance),
                    "planes_matched": s.planes_matched,
                    "icp_rmse_m": s.icp_rmse_m,
                    "icp_fitness": s.icp_fitness,
                    "init": s.init,
                    "planes_vs_icp": None
                    if s.T_planes is None
                    else dict(
                        zip(
                            ("rotation_deg", "translation_m"),
                            map(float, pose_error(s.T_planes, s.T)),
                            strict=True,
                        )
                    ),
                }
                for s in self.steps
            ],
            "range_offsets": self.extra.get("range_offsets"),
            "warnings": list(self.warnings),
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


def run(
    capture_dir: str | Path,
    rig: Rig,
    source: str | None = None,
    target: str | None = None,
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
    config: L2LConfig = L2LConfig(),
) -> L2LResult:
    """``T_<target>_<source>`` at every step of a boom sweep (``sweep.csv`` with ``scan_<lidar>`` and joint columns).

    The per-angle transforms are the input of s2v, kept in the result and the report ``l2l.json``. With
    ``scene_offsets`` (default) both LiDARs' range offsets are re-estimated from the sweep's planar
    patches (:func:`~inspect_cli.calibrate.sweep.sweep_range_offsets`); their MAP estimates under a prior
    at the rig's values replace the rig's, the ICP runs again with them, and the result's rig (written
    to ``out_rig``) carries them. ``source`` and ``target`` default to the rig's LiDAR on the boom and
    the one on the cabin (:meth:`~inspect_cli.rig.Rig.sweep_lidars`).
    """
    if source is None or target is None:
        boom, cabin = rig.sweep_lidars("l2l")
        source, target = source or boom, target or cabin
    rig.needs("l2l", lidars=2, sensors=(source, target))
    sweep = load_sweep(capture_dir, rig, source, target)
    warnings: list[str] = []
    extra: dict = {}
    # RANSAC plane segmentation and FPFH registration, ICP: same input, same result.
    with open3d_repeatable():
        steps = register_sweep(sweep, rig, config)
        if config.scene_offsets:
            sweep, steps, rig, extra["range_offsets"] = _sweep_range_offsets(
                sweep, steps, rig, config, warnings
            )
        if config.scene_transform:
            steps = _scene_transform(sweep, steps, config, warnings)
    warnings += _step_warnings(steps, sweep.boom_deg)
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(rig, out_rig) if out_rig is not None else None
    res = L2LResult(
        tuple(sorted(steps, key=lambda s: s.step)),
        tuple(warnings),
        rig,
        rig_path,
        None,
        source,
        target,
        extra,
    )
    if report_dir is not None:
        res = _write_report(res, Path(report_dir))
    if not steps:
        raise CalibrationError(f"{sweep.capture_dir}: no sweep steps could be registered")
    return res


def _sweep_range_offsets(
    sweep: Sweep, steps: list[StepResult], rig: Rig, config: L2LConfig, warnings: list[str]
) -> tuple[Sweep, list[StepResult], Rig, dict | None]:
    """The range offsets from the sweep's planes, kept as their MAP estimate under a prior at the rig's
    values; the sweep registered again with them and the rig carrying them. Returns (sweep, steps, rig,
    the estimate with both fits and the decision, or None when the sweep's planes give no estimate)."""
    source, target = sweep.source, sweep.target
    est = sweep_range_offsets(steps, sweep.scans, config, sweep.sigma_m)
    if est is None:
        return sweep, steps, rig, None
    offsets = sweep.offsets_m
    kept, whys = kept_sweep_offsets(
        {n: offsets[n] for n in (source, target)}, est["correction_m"], est["sigma_m"], config
    )
    d_s, d_t = (k.offset_m - offsets[n] for k, n in zip(kept, (source, target), strict=True))
    before = steps
    sweep = sweep.with_range_offsets(d_s, d_t)
    steps = register_sweep(sweep, rig, config, steps)
    rig = replace(
        rig,
        lidars={
            **rig.lidars,
            source: replace(rig.lidars[source], range_offset_m=float(sweep.offsets_m[source])),
            target: replace(rig.lidars[target], range_offset_m=float(sweep.offsets_m[target])),
        },
    )
    apart = [pose_error(a.T, b.T) for a, b in zip(before, steps, strict=True)]
    est |= {
        "applied": True,
        "rule": "map",
        "prior_sigma_m": [
            prior_sigma_m(n, config.range_offset_prior_sigma_m, config.range_offset_prior_sigma_by_lidar_m)
            for n in (source, target)
        ],
        "kept_correction_m": [float(d_s), float(d_t)],
        "kept_sigma_m": [k.sigma_m for k in kept],
        "weight": [k.weight for k in kept],
        # The sweep registered without (at the rig's offsets) and with the kept offsets.
        "without_offset": {"icp_rmse_m": _median_rmse(before)},
        "with_offset": {"icp_rmse_m": _median_rmse(steps)},
        "with_vs_without": {
            "rotation_deg": float(max(a[0] for a in apart)),
            "translation_m": float(max(a[1] for a in apart)),
        },
        "why": whys,
    }
    text = (
        f"l2l: range offsets from the sweep's planes, {'; '.join(whys)}; ICP again: median RMSE with / without "
        f"{100 * est['with_offset']['icp_rmse_m']:.2f} / {100 * est['without_offset']['icp_rmse_m']:.2f} cm, "
        f"steps up to {est['with_vs_without']['rotation_deg']:.3f} deg / "
        f"{100 * est['with_vs_without']['translation_m']:.2f} cm apart"
    )
    if max(est["sigma_m"]) > config.max_offset_sigma_m:
        warnings.append(f"{text}. The sweep does not pin the range offsets well (poorly determined)")
    else:
        log.info(text)
    return sweep, steps, rig, est


def kept_sweep_offsets(
    offsets_m: dict[str, float], correction_m: list[float], sigma_m: list[float], config: L2LConfig
) -> tuple[list[OffsetMAP], list[str]]:
    """The range offsets kept from the sweep's estimate: per LiDAR (``offsets_m``: the rig's, in the order
    of ``correction_m``), the MAP of ``rig's + correction`` (1-sigma ``sigma_m``) under a prior at the
    rig's value with ``config``'s 1-sigma; and one sentence each saying why."""
    kept, whys = [], []
    for (lid, off), d, s in zip(offsets_m.items(), correction_m, sigma_m, strict=True):
        prior = OffsetPrior(
            off,
            prior_sigma_m(lid, config.range_offset_prior_sigma_m, config.range_offset_prior_sigma_by_lidar_m),
        )
        kept.append(map_offset(off + d, s, prior))
        whys.append(f"{lid}: {why(kept[-1], off + d, s, prior)}")
    return kept, whys


def _median_rmse(steps: list[StepResult]) -> float | None:
    """Median ICP inlier RMSE of the steps (None without ICP)."""
    v = np.array([s.icp_rmse_m for s in steps], float)
    return float(np.nanmedian(v)) if np.isfinite(v).any() else None


def _scene_transform(
    sweep: Sweep, steps: list[StepResult], config: L2LConfig, warnings: list[str]
) -> list[StepResult]:
    """Each step's transform from the scene's planes where they pin it; a warning counts the others."""
    steps = scene_transform_steps(steps, sweep.scans, config, sweep.sigma_m)
    n_sc = sum(s.init.endswith("+scene-planes") for s in steps)
    if n_sc < len(steps):
        warnings.append(
            f"l2l: the scene's planes pin the transform at {n_sc} of {len(steps)} steps; ICP kept at the others "
            "(vertical faces in several directions in both LiDARs' view help: docs/calibration.md, capture guidance)"
        )
    return steps


def _step_warnings(steps: list[StepResult], boom_deg: np.ndarray) -> list[str]:
    """Steps the planes did not constrain, and a sweep whose boom did not move."""
    out = [
        f"l2l step {s.step}: planes do not constrain the transform ({s.planes_matched} matched); used {s.init} + ICP"
        for s in steps
        if s.T_planes is None
    ]
    if len(steps) >= 2 and boom_deg.max() - boom_deg.min() < 1e-6:
        out.append("l2l: all sweep steps have the same boom reading; s2v needs the boom moved")
    return out


def _write_report(res: L2LResult, rd: Path) -> L2LResult:
    """``l2l_steps.png`` and ``l2l.json`` in ``rd``; the result with its report path."""
    rd.mkdir(parents=True, exist_ok=True)
    labels = [str(s.step) for s in res.steps]
    _report.plot_bars(
        rd / "l2l_steps.png",
        labels,
        {
            "ICP inlier RMSE (m)": np.array([s.icp_rmse_m for s in res.steps]),
            "planes vs ICP (m)": np.array(
                [0 if s.T_planes is None else pose_error(s.T_planes, s.T)[1] for s in res.steps]
            ),
        },
        "m",
        "L2L per boom step",
    )
    return replace(res, report_path=_report.write_json(rd / "l2l.json", res.summary()))


def transforms_from_result(res: L2LResult) -> list[Transform]:
    """The per-step transforms as rig Transforms (not stored in rig.yaml: they depend on the boom angle)."""
    return [
        Transform(f"T_{res.target}_{res.source}", s.T, s.covariance, s.icp_rmse_m, "m", "l2l")
        for s in res.steps
    ]
