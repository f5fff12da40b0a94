"""Shared pieces of the calibration steps: report files (JSON + PNG plots) and small conversions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path
from ..jsonutil import to_jsonable


def write_json(path: Path, data: dict) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(data), indent=1) + "\n")
    return path


def _save(fig, path: Path) -> Path:
    """Write a figure as PNG atomically and free it."""
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    _plt().close(fig)
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_bars(
    path: Path, labels: list[str], series: dict[str, np.ndarray], ylabel: str, title: str, threshold=None
) -> Path:
    """Grouped bar chart of one value per view (e.g. reprojection RMS per camera)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(labels) + 2), 3.5))
    x = np.arange(len(labels))
    w = 0.8 / max(1, len(series))
    for k, (name, vals) in enumerate(series.items()):
        ax.bar(x + (k - (len(series) - 1) / 2) * w, np.asarray(vals, float), w, label=name)
    if threshold is not None:
        ax.axhline(threshold, color="r", ls="--", lw=1, label="outlier threshold")
    ax.set_xticks(x, labels, rotation=90, fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_coverage(
    path: Path, corners: dict[str, list[np.ndarray]], sizes: dict[str, tuple[int, int]]
) -> Path:
    """Every detected corner over the image frame, one panel per camera."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(corners), figsize=(5 * len(corners), 3.6), squeeze=False)
    for ax, (name, views) in zip(axes[0], corners.items(), strict=True):
        w, h = sizes[name]
        for c in views:
            ax.plot(c[:, 0], c[:, 1], ".", ms=1.5)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: corners of {len(views)} views")
    return _save(fig, path)


def plot_hist(path: Path, values: dict[str, np.ndarray], xlabel: str, title: str) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, v in values.items():
        v = np.asarray(v, float)
        if v.size:
            ax.hist(v, bins=60, histtype="step", label=f"{name} (rms {np.sqrt(np.mean(v**2)):.4f})")
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def mat_list(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T)]


def sigma_summary(cov: np.ndarray | None) -> dict | None:
    """1-sigma per axis of a 6x6 [rotvec rad, translation m] covariance, in degrees and metres."""
    if cov is None:
        return None
    s = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"rotation_deg": np.degrees(s[:3]).tolist(), "translation_m": s[3:].tolist()}
