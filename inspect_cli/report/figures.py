"""Report figures with matplotlib's Agg backend, returned as PNG bytes (embedded in the HTML as base64)."""

from __future__ import annotations

import io

import numpy as np

from .analysis import Deviation
from .config import CLASS_ABOVE, CLASS_BELOW, CLASS_NAMES, CLASS_NO_DATA, CLASS_UNCERTAIN, CLASS_WITHIN

GREEN = "#2ca25f"
GREY = "#bdbdbd"
UNCERTAIN = "#fec44f"
#: Light to dark, for 1-2, 2-3, 3-4 and > 4 tolerances beyond the limit (ColorBrewer Reds / Blues).
REDS = ("#fcae91", "#fb6a4a", "#de2d26", "#a50f15")
BLUES = ("#bdd7e7", "#6baed6", "#3182bd", "#08519c")
CLASS_COLOURS = {
    CLASS_NO_DATA: GREY,
    CLASS_WITHIN: GREEN,
    CLASS_ABOVE: "#de2d26",
    CLASS_BELOW: "#3182bd",
    CLASS_UNCERTAIN: UNCERTAIN,
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def _extent(dv: Deviation, origin: tuple[float, float]) -> list[float]:
    g = dv.grid
    x0, y0 = g.x0_m - origin[0], g.y0_m - origin[1]
    return [x0, x0 + g.nx * g.cell_m, y0, y0 + g.ny * g.cell_m]


def _crop(dv: Deviation) -> tuple[slice, slice]:
    """Rows/cols of the design's footprint on the grid, with a small margin, so the plot shows the job."""
    r = np.flatnonzero(dv.in_design.any(axis=1))
    c = np.flatnonzero(dv.in_design.any(axis=0))
    m = 3
    return slice(max(r[0] - m, 0), min(r[-1] + 1 + m, dv.grid.ny)), slice(
        max(c[0] - m, 0), min(c[-1] + 1 + m, dv.grid.nx)
    )


def band_edges(tolerance_m: tuple[float, float]) -> np.ndarray:
    """Colour-band edges: 3 blue bands below, one green band within, 3 red bands above the tolerance, each
    one tolerance width wide (a one-sided tolerance such as -0.05,0 borrows the other side's width)."""
    lo, hi = tolerance_m
    w_lo = -lo if lo < 0 else hi
    w_hi = hi if hi > 0 else -lo
    return np.array(
        [lo - 3 * w_lo, lo - 2 * w_lo, lo - w_lo, lo, hi, hi + w_hi, hi + 2 * w_hi, hi + 3 * w_hi]
    )


def _figsize(dv: Deviation, rs: slice, cs: slice, extra_w: float = 2.4) -> tuple[float, float]:
    """Figure size that follows the mapped area's aspect, so tall and wide sites both fill the figure."""
    a = (rs.stop - rs.start) / max(cs.stop - cs.start, 1)
    w, h = (8.0 / a, 8.0) if a >= 1 else (8.0, 8.0 * a)
    return (max(w, 3.5) + extra_w, max(h, 3.0) + 1.2)


def _map_axes(ax, dv: Deviation, origin, rs, cs, title):
    g = dv.grid
    ext = _extent(dv, origin)
    x_lo = ext[0] + cs.start * g.cell_m
    x_hi = ext[0] + cs.stop * g.cell_m
    y_hi = ext[3] - rs.start * g.cell_m
    y_lo = ext[3] - rs.stop * g.cell_m
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=11, loc="left")
    sx = f" - {origin[0]:.0f}" if origin[0] else ""
    sy = f" - {origin[1]:.0f}" if origin[1] else ""
    ax.set_xlabel(f"x{sx} [m]")
    ax.set_ylabel(f"y{sy} [m]")
    ax.grid(color="k", alpha=0.08)
    return ext


def heatmap(dv: Deviation, tolerance_m, sections=(), hotspots=(), origin=(0.0, 0.0), title=None) -> bytes:
    """Deviation map: discrete bands centred on the tolerance (green within, reds above, blues below), grey = no data."""
    plt = _plt()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    edges = band_edges(tolerance_m) * 100.0
    cmap = ListedColormap([*BLUES[:3][::-1], GREEN, *REDS[:3]]).with_extremes(under=BLUES[-1], over=REDS[-1])
    norm = BoundaryNorm(edges, cmap.N)
    rs, cs = _crop(dv)
    fig, ax = plt.subplots(figsize=_figsize(dv, rs, cs))
    ext = _map_axes(ax, dv, origin, rs, cs, title or "As-built minus design")
    nodata = np.where(dv.cls == CLASS_NO_DATA, 1.0, np.nan)
    ax.imshow(nodata, extent=ext, cmap=ListedColormap([GREY]), vmin=0, vmax=1, interpolation="nearest")
    im = ax.imshow(dv.deviation_m * 100.0, extent=ext, cmap=cmap, norm=norm, interpolation="nearest")
    cb = fig.colorbar(im, ax=ax, extend="both", ticks=edges, shrink=0.85, pad=0.02)
    cb.set_label("as-built - design [cm]  (red: cut remaining, blue: over-dug)")
    cb.ax.set_yticklabels([f"{e:+.1f}" for e in edges])
    for s in sections:
        (x1, y1), (x2, y2) = s["start_m"], s["end_m"]
        ax.plot([x1 - origin[0], x2 - origin[0]], [y1 - origin[1], y2 - origin[1]], "k--", lw=1)
        ax.annotate(
            s["name"],
            # inside the axes: an annotation anchored off the axes is not drawn
            (x1 + 0.92 * (x2 - x1) - origin[0], y1 + 0.92 * (y2 - y1) - origin[1]),
            fontsize=9,
            ha="center",
            va="center",
            bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8, "lw": 0},
        )
    _label_hotspots(ax, hotspots, origin)
    ax.legend(
        handles=[
            Patch(color=GREEN, label="within tolerance"),
            Patch(color=REDS[2], label="cut remaining"),
            Patch(color=BLUES[2], label="over-dug"),
            Patch(color=GREY, label="no survey data"),
        ],
        loc="upper left",
        bbox_to_anchor=(0.0, -0.09),
        ncol=4 if fig.get_size_inches()[0] >= 9 else 2,
        fontsize=9,
        frameon=False,
    )
    return _png(fig)


def _label_hotspots(ax, hotspots, origin, n=15):
    for h in list(hotspots)[:n]:
        ax.annotate(
            str(h["id"]),
            (h["inside_x_m"] - origin[0], h["inside_y_m"] - origin[1]),
            fontsize=8,
            ha="center",
            va="center",
            weight="bold",
            bbox={"boxstyle": "circle,pad=0.2", "fc": "white", "ec": "k", "lw": 0.6, "alpha": 0.85},
        )


def class_map(dv: Deviation, hotspots=(), origin=(0.0, 0.0)) -> bytes:
    """Cell classes after the significance test, with the hotspot ids."""
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    codes = sorted(CLASS_COLOURS)
    cmap = ListedColormap([CLASS_COLOURS[c] for c in codes])
    rs, cs = _crop(dv)
    fig, ax = plt.subplots(figsize=_figsize(dv, rs, cs, 0.5))
    ext = _map_axes(ax, dv, origin, rs, cs, "Classes (deviation against tolerance and survey sigma)")
    ax.imshow(
        np.where(dv.cls >= 0, dv.cls, np.nan),
        extent=ext,
        cmap=cmap,
        vmin=-0.5,
        vmax=len(codes) - 0.5,
        interpolation="nearest",
    )
    _label_hotspots(ax, hotspots, origin)
    ax.legend(
        handles=[Patch(color=CLASS_COLOURS[c], label=CLASS_NAMES[c]) for c in codes],
        loc="upper left",
        bbox_to_anchor=(0.0, -0.09),
        ncol=5 if fig.get_size_inches()[0] >= 9 else 2,
        fontsize=9,
        frameon=False,
    )
    return _png(fig)


def histogram(dv: Deviation, tolerance_m) -> bytes:
    plt = _plt()
    d = dv.deviation_m[dv.covered] * 100.0
    lo, hi = (t * 100.0 for t in tolerance_m)
    fig, ax = plt.subplots(figsize=(7, 3.4))
    span = max(abs(np.percentile(d, 0.5)), abs(np.percentile(d, 99.5)), 1.5 * max(-lo, hi))
    bins = np.linspace(-span, span, 81)
    n, b, patches = ax.hist(np.clip(d, -span, span), bins=bins, color=GREEN, edgecolor="none")
    mids = 0.5 * (b[1:] + b[:-1])
    for m, p in zip(mids, patches, strict=True):
        p.set_facecolor(REDS[2] if m > hi else BLUES[2] if m < lo else GREEN)
    ax.axvline(lo, color="k", ls="--", lw=1)
    ax.axvline(hi, color="k", ls="--", lw=1)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("as-built - design [cm] (values beyond the axis are piled at its ends)")
    ax.set_ylabel("cells")
    ax.set_title("Distribution of the deviation", fontsize=11, loc="left")
    return _png(fig)


def sigma_map(dv: Deviation, origin=(0.0, 0.0)) -> bytes:
    plt = _plt()
    rs, cs = _crop(dv)
    fig, ax = plt.subplots(figsize=_figsize(dv, rs, cs, 1.5))
    ext = _map_axes(ax, dv, origin, rs, cs, "Survey uncertainty (1 sigma)")
    s = np.where(dv.covered, dv.sigma_m, np.nan) * 100.0
    vmax = np.nanpercentile(s, 99) if np.isfinite(s).any() else 1.0
    im = ax.imshow(s, extent=ext, cmap="viridis", vmin=0, vmax=vmax, interpolation="nearest")
    fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02).set_label("sigma [cm]")
    return _png(fig)


def section_plot(sec: dict, tolerance_m) -> bytes:
    """Design, tolerance envelope, as-built and its second-order fit along one section; below, the deviation
    itself against the tolerance band (on a slope the profile alone hides centimetres)."""
    plt = _plt()
    lo, hi = tolerance_m
    s, za, zd = sec["_s"], sec["_asbuilt"], sec["_design"]
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(9, 5.2), sharex=True, gridspec_kw={"height_ratios": [3, 2], "hspace": 0.08}
    )
    ax.fill_between(
        s,
        zd + lo,
        zd + hi,
        color=GREEN,
        alpha=0.25,
        lw=0,
        label=f"tolerance {lo * 100:+.1f}/{hi * 100:+.1f} cm",
    )
    ax.plot(s, zd, color="k", lw=1.2, label="design")
    ax.plot(s, za, color="#d95f02", lw=1.4, label="as-built")
    f = sec["fit"]
    if f is not None:
        ss = s[np.isfinite(za)]
        ax.plot(
            ss,
            np.polyval([f["a2"], f["a1"], f["a0"]], ss),
            color="#7570b3",
            ls=":",
            lw=1.4,
            label=f"fit a2={f['a2']:.4g}, a1={f['a1']:.4g}, a0={f['a0']:.4g}",
        )
    ax.set_ylabel("z [m]")
    ax.set_title(f"Section '{sec['name']}' (azimuth {sec['azimuth_deg']:.1f} deg)", fontsize=11, loc="left")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.2)
    d = (za - zd) * 100.0
    ax2.axhspan(lo * 100, hi * 100, color=GREEN, alpha=0.25, lw=0)
    ax2.axhline(0, color="k", lw=0.8)
    ax2.plot(s, d, color="#d95f02", lw=1.2)
    ax2.fill_between(s, hi * 100, d, where=d > hi * 100, color=REDS[2], alpha=0.6, lw=0, interpolate=True)
    ax2.fill_between(s, lo * 100, d, where=d < lo * 100, color=BLUES[2], alpha=0.6, lw=0, interpolate=True)
    ax2.set_ylabel("as-built - design [cm]")
    ax2.set_xlabel("distance along section [m]")
    ax2.grid(alpha=0.2)
    return _png(fig)
