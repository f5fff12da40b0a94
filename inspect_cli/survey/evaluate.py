"""`inspect evaluate`: elevation error of a survey against a reference DEM or surveyed checkpoints.

Two views of the same comparison:

- as-is: the survey DEM's valid cells against the reference sampled at the cell centres (or the
  survey sampled at the checkpoints), so placement errors (the swing encoder's yaw above all) count;
- ``aligned``: after a best-fit rigid motion of the survey onto the reference (a 6-DoF Gauss-Newton on
  the elevation residuals, with the reference's slopes giving the horizontal terms), as any comparison
  with a separately placed total station needs; what is left is the shape error.

Errors are survey minus reference, in centimetres.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from ..geometry import from_rotvec
from ..io.dem import Dem, Grid, read_dem
from ..io.points import read_points

STAT_KEYS = ("count", "median_abs_cm", "mean_cm", "std_cm", "rmse_cm", "p95_abs_cm", "coverage")
DEM_SUFFIXES = (".tif", ".tiff", ".npz")
CHECKPOINT_SUFFIXES = (".csv", ".txt")
DESIGN_SUFFIXES = (".xml", ".landxml")
REFERENCE_KINDS = "a DEM .tif/.npz (e.g. truth/asbuilt.tif) or a checkpoints .csv with columns x, y, z"


def _stats(err_m: np.ndarray, coverage: float) -> dict:
    e = err_m[np.isfinite(err_m)] * 100.0
    if e.size == 0:
        return {
            "count": 0,
            "median_abs_cm": None,
            "mean_cm": None,
            "std_cm": None,
            "rmse_cm": None,
            "p95_abs_cm": None,
            "coverage": coverage,
        }
    a = np.abs(e)
    return {
        "count": int(e.size),
        "median_abs_cm": float(np.median(a)),
        "mean_cm": float(e.mean()),
        "std_cm": float(e.std()),
        "rmse_cm": float(np.sqrt(np.mean(e * e))),
        "p95_abs_cm": float(np.percentile(a, 95)),
        "coverage": float(coverage),
    }


def _georeferenced_dem(path: Path, expected: str) -> Dem:
    """``read_dem`` of a file that must be a DEM; an image without georeferencing is named as such.

    rasterio opens a PNG or a camera TIFF too (identity transform, no CRS); read as a DEM it would give
    a "grid" of pixels one metre wide at the origin, which no survey overlaps.
    """
    suf = path.suffix.lower()
    if suf != ".npz":
        import warnings

        import rasterio
        from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

        try:
            with warnings.catch_warnings():
                warnings.simplefilter(
                    "ignore", NotGeoreferencedWarning
                )  # the point of this check: said below
                with rasterio.open(path) as ds:
                    bare = ds.crs is None and ds.transform.is_identity
        except RasterioIOError as err:
            if suf in DEM_SUFFIXES:
                raise InputDataError(f"{path}: not a readable GeoTIFF ({err})") from err
            raise InputDataError(f"{path}: not a DEM ({suf or 'no suffix'}); {expected}") from err
        if bare:
            raise InputDataError(f"{path}: not a DEM (no georeferencing); {expected}")
        if suf not in DEM_SUFFIXES:
            raise InputDataError(f"{path}: not a DEM ({suf}); {expected}")
    return read_dem(path)


def _load_survey(out_or_dem) -> Dem:
    if isinstance(out_or_dem, Dem):
        return out_or_dem
    p = Path(out_or_dem)
    if p.is_dir():
        f = p / "dem.tif"
        if not f.is_file():
            raise InputDataError(f"{p}: no dem.tif (is it an `inspect survey` output folder?)")
        return read_dem(f)
    if not p.is_file():
        raise InputDataError(f"survey not found: {p} (an `inspect survey` output folder or its dem.tif)")
    return _georeferenced_dem(p, "the survey must be an `inspect survey` output folder or its dem.tif")


def _reference_kind(path: Path) -> str:
    """``dem`` or ``checkpoints``; a design, an image or anything else is an InputDataError that says what to pass."""
    if not path.is_file():
        raise InputDataError(f"reference not found: {path} (pass {REFERENCE_KINDS})")
    suf = path.suffix.lower()
    if suf in DESIGN_SUFFIXES:
        raise InputDataError(
            f"{path}: a LandXML design, not a reference surface: designs go to `inspect report` "
            f"(as-built against design, with tolerances); the reference must be {REFERENCE_KINDS}"
        )
    if suf in CHECKPOINT_SUFFIXES:
        return "checkpoints"
    return "dem"


def _surface_sampler(dem: Dem):
    band = dem.elevation
    g = dem.grid

    def z(x, y):
        return g.sample(band, x, y)

    def grad(x, y):
        e = g.cell_m
        return (z(x + e, y) - z(x - e, y)) / (2 * e), (z(x, y + e) - z(x, y - e)) / (2 * e)

    return z, grad


def align_rigid(
    points: np.ndarray, z_of, grad_of, iterations: int = 10, damping: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid motion (R, t) about the points' centroid that puts ``points`` (N, 3) onto the surface ``z_of(x, y)``.

    Gauss-Newton on r = z'(p) - z_of(x'(p), y'(p)) with p' = c + R (p - c) + t; the horizontal terms are
    seen only through the surface slopes, so a little Levenberg damping keeps them at zero on flat ground.
    Returns the 4x4 transform and the final mask of points that stayed on the surface and were used.
    """
    p = np.asarray(points, float)
    c = p.mean(axis=0)
    q = p - c
    T = np.eye(4)
    use = np.ones(len(p), bool)
    for _ in range(iterations):
        pt = q @ T[:3, :3].T + T[:3, 3] + c
        zr = z_of(pt[:, 0], pt[:, 1])
        gx, gy = grad_of(pt[:, 0], pt[:, 1])
        r = pt[:, 2] - zr
        ok = np.isfinite(r) & np.isfinite(gx) & np.isfinite(gy)
        # Robust: ignore gross residuals (outlier cells) beyond 5 x the median absolute residual.
        if ok.sum() < 6:
            break
        mad = np.median(np.abs(r[ok]))
        ok &= np.abs(r) <= max(5 * 1.4826 * mad, 1e-4)
        use = ok
        # d r / d [w, t] for p' = exp(w) (p' - c) + c + t (left increment about the centroid)
        v = pt - c
        dz_dp = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)  # gradient of r w.r.t. p'
        J = np.concatenate([np.cross(v, dz_dp), dz_dp], axis=1)  # (d/dw) = v x grad, (d/dt) = grad
        Jo, ro = J[ok], r[ok]
        H = Jo.T @ Jo
        H += damping * np.trace(H) / 6 * np.eye(6)
        dx = -np.linalg.solve(H, Jo.T @ ro)
        D = np.eye(4)
        D[:3, :3] = from_rotvec(dx[:3])
        D[:3, 3] = dx[3:]
        T = D @ T
        if np.abs(dx).max() < 1e-7:
            break
    # Express about the vehicle origin: p' = R (p - c) + t + c = R p + (t + c - R c).
    out = np.eye(4)
    out[:3, :3] = T[:3, :3]
    out[:3, 3] = T[:3, 3] + c - T[:3, :3] @ c
    return out, use


def _read_checkpoints(path: Path) -> np.ndarray:
    return read_points(path, None, "reference").xyz


def evaluate(out_or_dem, reference: str | os.PathLike | Dem) -> dict:
    """Elevation error of a survey DEM against a reference DEM or a checkpoints CSV (x,y,z).

    Parameters
    ----------
    out_or_dem : an ``inspect survey`` output folder, a DEM file, or a ``Dem``.
    reference : a DEM (e.g. the simulator's truth/asbuilt.tif) or a CSV with columns x, y, z.

    Returns
    -------
    dict
        ``count, median_abs_cm, mean_cm, std_cm, rmse_cm, p95_abs_cm, coverage`` as-is, and under
        ``aligned`` the same after the best-fit rigid alignment (plus ``rotation_deg``,
        ``translation_m`` of that alignment, survey to reference, about the survey's centroid ``about``),
        and ``frame``: the survey's CRS or ``vehicle``.
    """
    from ..georef import metric_view

    # A survey in a feet CRS (a state plane) is evaluated in metres: centimetres of error are centimetres.
    view = metric_view(_load_survey(out_or_dem), "the survey DEM's CRS")
    survey, kh, kv = view.dem, view.metres_per_unit, view.metres_per_vertical_unit
    sg = survey.grid
    z_s = survey.elevation
    valid = np.isfinite(z_s)
    if "filled" in survey.bands:
        # Gap-filled cells (the prior's interpolation for seeding) are not measurements.
        valid &= ~(np.nan_to_num(survey.bands["filled"]) > 0)
    if not valid.any():
        raise InputDataError("the survey DEM has no valid (measured, not gap-filled) elevation cell")
    X, Y = sg.centers()
    pts = np.stack([X[valid], Y[valid], z_s[valid]], axis=1)
    kind = "dem" if isinstance(reference, Dem) else _reference_kind(Path(reference))
    if kind == "dem":
        ref = (
            reference
            if isinstance(reference, Dem)
            else _georeferenced_dem(Path(reference), f"the reference must be {REFERENCE_KINDS}")
        )
        ref = metric_view(ref, "the reference DEM's CRS").dem
        _check_frames(
            survey,
            ref,
            str(out_or_dem),
            str(reference) if not isinstance(reference, Dem) else "the reference",
        )
        z_ref, g_ref = _surface_sampler(ref)
        # Coverage: reference cells inside the survey's grid (its ROI) that have a survey elevation.
        rX, rY = ref.grid.centers()
        rvalid = np.isfinite(ref.elevation) & _in_surveyed_roi(
            out_or_dem, survey, rX / kh, rY / kh, ref.elevation / kv
        )
        row, col, inside = sg.index(rX[rvalid], rY[rvalid])
        in_roi = inside.sum()
        covered = (inside & valid[row, col]).sum()
        coverage = float(covered / in_roi) if in_roi else 0.0
        err = pts[:, 2] - z_ref(pts[:, 0], pts[:, 1])
        out = _stats(err, coverage)
        T, _ = align_rigid(pts, z_ref, g_ref)
        pa = pts @ T[:3, :3].T + T[:3, 3]
        err_a = pa[:, 2] - z_ref(pa[:, 0], pa[:, 1])
    else:
        cp = _read_checkpoints(Path(reference)) * np.array([kh, kh, kv])  # in the survey's units
        z_sv, g_sv = _surface_sampler(survey)
        row, col, inside = sg.index(cp[:, 0], cp[:, 1])
        zs = z_sv(cp[:, 0], cp[:, 1])
        coverage = float(np.isfinite(zs[inside]).mean()) if inside.any() else 0.0
        err = zs - cp[:, 2]
        if not np.isfinite(err).any():
            frame = f"site coordinates ({survey.crs})" if survey.crs else "the vehicle frame"
            raise InputDataError(
                f"{reference}: none of its {len(cp)} checkpoints lies on the survey, which is in {frame}; "
                "give checkpoints in the survey's frame"
            )
        out = _stats(err, coverage)
        # Align the checkpoints onto the survey, then express the result as survey -> reference.
        Tc, _ = align_rigid(cp, z_sv, g_sv)
        T = np.linalg.inv(Tc)
        ca = cp @ Tc[:3, :3].T + Tc[:3, 3]
        err_a = -(ca[:, 2] - z_sv(ca[:, 0], ca[:, 1]))
    aligned = _stats(err_a, out["coverage"])
    from ..geometry import rotvec

    # The shift about the survey's centroid, not the frame origin: in site coordinates the origin is
    # hundreds of km away and a tiny rotation about it reads as a large translation.
    c = pts.mean(axis=0)
    aligned["rotation_deg"] = [float(v) for v in np.degrees(rotvec(T[:3, :3]))]
    aligned["translation_m"] = [float(v) for v in T[:3, 3] + T[:3, :3] @ c - c]
    aligned["about"] = [float(v) for v in c / np.array([kh, kh, kv])]  # a position: in the CRS's units
    out["aligned"] = aligned
    out["frame"] = survey.crs or "vehicle"
    if view.is_scaled:
        out["units"] = f"{view.crs.units_note}; errors in metres and centimetres"
    return out


def _in_surveyed_roi(out_or_dem, survey: Dem, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Reference cells inside the survey's ROI (survey.json ``roi``, vehicle frame), where a survey folder
    records it; else every cell (the survey grid's extent decides).

    In site coordinates the survey's grid is the north-up box around the turned ROI, most of which lies
    outside it: coverage counted over the box would be far too low."""
    if isinstance(out_or_dem, Dem) or not Path(out_or_dem).is_dir():
        return np.ones(X.shape, bool)
    f = Path(out_or_dem) / "survey.json"
    try:
        rec = json.loads(f.read_text())
    except (OSError, ValueError):
        return np.ones(X.shape, bool)
    roi = rec.get("roi")
    if not (isinstance(roi, list) and len(roi) == 4):
        return np.ones(X.shape, bool)
    x, y = X, Y
    T = (rec.get("placement") or {}).get("T_site_vehicle")
    if survey.crs and T is not None:
        from ..georef import load_crs
        from ..site_frame import apply, invert_similarity, similarity

        k = 1.0 / load_crs(survey.crs, str(f)).metres_per_unit
        v = apply(
            invert_similarity(similarity(np.asarray(T, float), k)),
            np.c_[X.ravel(), Y.ravel(), np.nan_to_num(Z.ravel())],
        )
        x, y = v[:, 0].reshape(X.shape), v[:, 1].reshape(X.shape)
    elif survey.crs:
        return np.ones(X.shape, bool)
    return (x >= roi[0]) & (x <= roi[1]) & (y >= roi[2]) & (y <= roi[3])


def _check_frames(survey: Dem, ref: Dem, survey_name: str, ref_name: str) -> None:
    """Survey and reference DEMs must be in one frame: both in the vehicle frame, or in the same CRS."""
    from ..georef import same_crs

    def name(d: Dem) -> str:
        return f"site coordinates ({d.crs})" if d.crs else "the vehicle frame (no CRS)"

    if bool(survey.crs) != bool(ref.crs) or (survey.crs and not same_crs(survey.crs, ref.crs)):
        raise InputDataError(
            f"{survey_name} is in {name(survey)} but {ref_name} is in {name(ref)}: compare a survey with a "
            "reference in the same frame (a simulated site in a CRS has its truth in that CRS)"
        )


def summary_rows(result: dict) -> list[tuple[str, str, str]]:
    """``evaluate``'s figures as (quantity, as-is, aligned) rows of text, errors in cm, for a terminal table."""
    a = result["aligned"]

    def cm(v, signed=False):
        return "-" if v is None else (f"{v:+.2f} cm" if signed else f"{v:.2f} cm")

    rows = [
        ("cells compared", str(result["count"]), str(a["count"])),
        ("coverage", f"{100 * result['coverage']:.1f} %", f"{100 * a['coverage']:.1f} %"),
        ("median |error|", cm(result["median_abs_cm"]), cm(a["median_abs_cm"])),
        ("mean error", cm(result["mean_cm"], True), cm(a["mean_cm"], True)),
        ("std", cm(result["std_cm"]), cm(a["std_cm"])),
        ("RMSE", cm(result["rmse_cm"]), cm(a["rmse_cm"])),
        ("95th pct |error|", cm(result["p95_abs_cm"]), cm(a["p95_abs_cm"])),
    ]
    r, t = a.get("rotation_deg"), a.get("translation_m")
    if r is not None and t is not None:
        rows.append(("alignment rotation", "-", ", ".join(f"{v:+.3f}" for v in r) + " deg"))
        rows.append(("alignment shift", "-", ", ".join(f"{100 * v:+.2f}" for v in t) + " cm"))
    return rows


def reference_grid_error(survey: Dem, reference: Dem) -> np.ndarray:
    """Per-cell error (survey - reference) in metres on the survey grid, NaN where either is missing."""
    X, Y = survey.grid.centers()
    return survey.elevation - reference.grid.sample(reference.elevation, X, Y)


__all__ = ["STAT_KEYS", "align_rigid", "evaluate", "reference_grid_error", "summary_rows", "Grid"]
