"""Report figures with matplotlib's Agg backend, returned as PNG bytes (embedded in the HTML as base64)."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np

from ..design import Surface
from ..io.dem import Grid
from .analysis import Deviation
from .config import CLASS_ABOVE, CLASS_BELOW, CLASS_NAMES, CLASS_NO_DATA, CLASS_UNCERTAIN, CLASS_WITHIN
from .stations import StationOutline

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


#: Cells of the coarse raster that shows the design's footprint beyond the survey grid.
MAX_FOOTPRINT_CELLS = 250_000
#: Longer side of a map figure, inches (at 110 dpi about 700 px: a phone shows it at half size, still legible).
MAP_INCHES = 6.5
VEHICLE_FRAME = "vehicle frame (x forward, y left)"
#: Station outlines, one colour each in turn (ColorBrewer Paired's darker purple, brown, pink: apart from
#: the deviation's reds, blues and green).
STATION_COLOURS = ("#6a3d9a", "#b15928", "#e7298a")


@dataclass(frozen=True)
class MapFrame:
    """What every map of one report shares: the area shown, the design's outline, the frame's label."""

    origin: tuple[float, float]
    """Subtracted from x and y on the axes (projected coordinates are ~1e6 m)."""
    view_m: tuple[float, float, float, float]
    """xmin, xmax, ymin, ymax shown: the whole design (off the survey grid too) with a small margin."""
    outline: np.ndarray
    """(K, 2, 2) boundary edges of the design, absolute x y; empty for a plane."""
    footprint: np.ndarray | None
    """(ny, nx) float, 1 where the design lies off the survey grid (drawn as not surveyed), NaN elsewhere."""
    footprint_extent_m: tuple[float, float, float, float] | None
    """xmin, xmax, ymin, ymax of ``footprint``."""
    label: str
    """The CRS, or the vehicle frame, written on every map."""
    north_up: bool
    """y is northing (a CRS is known): the arrow is a north arrow; else it shows +y of the vehicle frame."""
    origin_text: tuple[str, str] | None = None
    """``origin`` as written on the axes when it is not in metres (a CRS in feet), e.g. ``2130000 ftUS``."""
    stations: tuple[StationOutline, ...] = ()
    """A merged survey's stations, outlined and labelled on every map (report/stations.py); empty for one."""


def _crop(dv: Deviation) -> tuple[slice, slice]:
    """Rows/cols of the design's footprint on the grid, with a small margin."""
    r = np.flatnonzero(dv.in_design.any(axis=1))
    c = np.flatnonzero(dv.in_design.any(axis=0))
    m = 3
    return slice(max(r[0] - m, 0), min(r[-1] + 1 + m, dv.grid.ny)), slice(
        max(c[0] - m, 0), min(c[-1] + 1 + m, dv.grid.nx)
    )


def map_frame(
    dv: Deviation,
    design: Surface,
    crs: str | None,
    origin=(0.0, 0.0),
    origin_text: tuple[str, str] | None = None,
    stations: tuple[StationOutline, ...] = (),
) -> MapFrame:
    """The view of the maps: the design's footprint on the grid and, for a TIN, its whole extent.

    The part of the design beyond the survey grid has no cells; it is sampled on a coarse raster aligned
    with the grid (at most ``MAX_FOOTPRINT_CELLS`` cells) so that the maps show it as not surveyed.
    """
    g = dv.grid
    rs, cs = _crop(dv)
    gx = (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
    view = [
        gx[0] + cs.start * g.cell_m,
        gx[0] + cs.stop * g.cell_m,
        gx[3] - rs.stop * g.cell_m,
        gx[3] - rs.start * g.cell_m,
    ]
    footprint, fext = None, None
    e = design.extent
    if e is not None:
        # a margin, so that the outline is not drawn on the axes' frame
        m = max(3 * g.cell_m, 0.03 * max(e[1] - e[0], e[3] - e[2]))
        view = [
            min(view[0], e[0] - m),
            max(view[1], e[1] + m),
            min(view[2], e[2] - m),
            max(view[3], e[3] + m),
        ]
        if e[0] < gx[0] or e[1] > gx[1] or e[2] < gx[2] or e[3] > gx[3]:
            area = (view[1] - view[0]) * (view[3] - view[2])
            cell = g.cell_m * max(1, math.ceil(math.sqrt(area / MAX_FOOTPRINT_CELLS) / g.cell_m))
            x0 = g.x0_m - math.ceil((g.x0_m - view[0]) / cell) * cell
            y0 = g.y0_m - math.ceil((g.y0_m - view[2]) / cell) * cell
            fg = Grid(x0, y0, cell, math.ceil((view[1] - x0) / cell), math.ceil((view[3] - y0) / cell))
            xc, yc = fg.centers()
            on_grid = (xc > gx[0]) & (xc < gx[1]) & (yc > gx[2]) & (yc < gx[3])
            inside = np.isfinite(design.sample_grid(fg)) & ~on_grid
            footprint = np.where(inside, 1.0, np.nan)
            fext = (fg.x0_m, fg.x0_m + fg.nx * cell, fg.y0_m, fg.y0_m + fg.ny * cell)
    return MapFrame(
        origin,
        tuple(view),
        design.outline_segments(),
        footprint,
        fext,
        crs or VEHICLE_FRAME,
        crs is not None,
        origin_text,
        tuple(stations),
    )


def _shift(ext, origin) -> list[float]:
    return [ext[0] - origin[0], ext[1] - origin[0], ext[2] - origin[1], ext[3] - origin[1]]


def _grid_extent(dv: Deviation, origin) -> list[float]:
    g = dv.grid
    return _shift((g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m), origin)


def _nice(length: float) -> float:
    """The largest 1, 2 or 5 times a power of ten not above ``length``."""
    p = 10 ** math.floor(math.log10(length))
    return max(k * p for k in (1, 2, 5) if k * p <= length)


def band_edges(tolerance_m: tuple[float, float]) -> np.ndarray:
    """Colour-band edges: 3 blue bands below, one green band within, 3 red bands above the tolerance, each
    one tolerance width wide (a one-sided tolerance such as -0.05,0 borrows the other side's width)."""
    lo, hi = tolerance_m
    w_lo = -lo if lo < 0 else hi
    w_hi = hi if hi > 0 else -lo
    return np.array(
        [lo - 3 * w_lo, lo - 2 * w_lo, lo - w_lo, lo, hi, hi + w_hi, hi + 2 * w_hi, hi + 3 * w_hi]
    )


def _figsize(frame: MapFrame, extra_w: float = 2.0) -> tuple[float, float]:
    """Figure size that follows the mapped area's aspect, so tall and wide sites both fill the figure."""
    v = frame.view_m
    a = (v[3] - v[2]) / max(v[1] - v[0], 1e-9)
    w, h = (MAP_INCHES / a, MAP_INCHES) if a >= 1 else (MAP_INCHES, MAP_INCHES * a)
    return (max(w, 3.5) + extra_w, max(h, 3.0) + 1.2)


def _map_axes(ax, dv: Deviation, frame: MapFrame, title: str) -> list[float]:
    """Limits, labels and the design's footprint off the grid (grey: not surveyed); returns the grid's extent."""
    from matplotlib.colors import ListedColormap

    o = frame.origin
    v = _shift(frame.view_m, o)
    ax.set_xlim(v[0], v[1])
    ax.set_ylim(v[2], v[3])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=11, loc="left")
    ox, oy = frame.origin_text or (f"{o[0]:.0f}", f"{o[1]:.0f}")
    sx = f" - {ox}" if o[0] else ""
    sy = f" - {oy}" if o[1] else ""
    ax.set_xlabel(f"x{sx} [m]")
    ax.set_ylabel(f"y{sy} [m]")
    ax.grid(color="k", alpha=0.08)
    if frame.footprint is not None:
        ax.imshow(
            frame.footprint,
            extent=_shift(frame.footprint_extent_m, o),
            cmap=ListedColormap([GREY]),
            vmin=0,
            vmax=1,
            interpolation="nearest",
            zorder=0.5,
        )
    return _grid_extent(dv, o)


def _map_furniture(ax, frame: MapFrame) -> None:
    """Design outline, north (or +y) arrow, scale bar and the frame's label, drawn over the data."""
    from matplotlib.collections import LineCollection
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    if len(frame.outline):
        seg = frame.outline - np.asarray(frame.origin)
        ax.add_collection(LineCollection(seg, colors="k", linewidths=0.9, zorder=4))
    for k, st in enumerate(frame.stations):
        colour = STATION_COLOURS[k % len(STATION_COLOURS)]
        seg = st.segments - np.asarray(frame.origin)
        ax.add_collection(LineCollection(seg, colors=colour, linewidths=1.1, linestyles="--", zorder=4.5))
        ax.annotate(
            st.label,
            (st.centre_xy[0] - frame.origin[0], st.centre_xy[1] - frame.origin[1]),
            fontsize=8, ha="center", va="center", color=colour, weight="bold", zorder=5, clip_on=True,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.7, "lw": 0},
        )  # fmt: skip
    ax.annotate(
        "N" if frame.north_up else "+y",
        xy=(0.94, 0.97),
        xytext=(0.94, 0.86),
        xycoords="axes fraction",
        ha="center",
        va="center",
        fontsize=10,
        weight="bold",
        arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.4},
        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.8, "lw": 0},
        zorder=6,
    )
    v = frame.view_m
    length = _nice(0.25 * (v[1] - v[0]))
    label = f"{length:g} m" if length >= 1 else f"{length * 100:g} cm"
    bar = AnchoredSizeBar(
        ax.transData, length, label, "lower right", pad=0.4, borderpad=0.5, sep=3, size_vertical=0,
        frameon=True, fontproperties={"size": 9},
    )  # fmt: skip
    bar.patch.set_alpha(0.8)
    bar.zorder = 6
    ax.add_artist(bar)
    ax.text(
        0.01, 0.01, frame.label, transform=ax.transAxes, fontsize=8, ha="left", va="bottom", zorder=6,
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.8, "lw": 0},
    )  # fmt: skip


def heatmap(
    dv: Deviation, tolerance_m, frame: MapFrame, sections=(), hotspots=(), title=None, control=()
) -> bytes:
    """Deviation map: discrete bands centred on the tolerance (green within, reds above, blues below), grey = not
    surveyed; ``control``: the control points the survey was adjusted to (dicts with ``x_m``, ``y_m`` in metres,
    ``name``, ``status``), marked by how the fit took them."""
    plt = _plt()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    edges = band_edges(tolerance_m) * 100.0
    cmap = ListedColormap([*BLUES[:3][::-1], GREEN, *REDS[:3]]).with_extremes(under=BLUES[-1], over=REDS[-1])
    norm = BoundaryNorm(edges, cmap.N)
    fig, ax = plt.subplots(figsize=_figsize(frame))
    ext = _map_axes(ax, dv, frame, title or "As-built minus design")
    origin = frame.origin
    nodata = np.where(dv.cls == CLASS_NO_DATA, 1.0, np.nan)
    ax.imshow(nodata, extent=ext, cmap=ListedColormap([GREY]), vmin=0, vmax=1, interpolation="nearest")
    im = ax.imshow(dv.deviation_m * 100.0, extent=ext, cmap=cmap, norm=norm, interpolation="nearest")
    cb = fig.colorbar(im, ax=ax, extend="both", ticks=edges, shrink=0.85, pad=0.02)
    cb.set_label("as-built - design [cm]  (red: cut remaining, blue: over-dug)")
    cb.ax.set_yticklabels([f"{e:+.1f}" for e in edges])
    for s in sections:
        (x1, y1), (x2, y2) = s["start_m"], s["end_m"]
        ax.plot([x1 - origin[0], x2 - origin[0]], [y1 - origin[1], y2 - origin[1]], "k--", lw=1, zorder=5)
        ax.annotate(
            s["name"],
            # inside the axes: an annotation anchored off the axes is not drawn
            (x1 + 0.92 * (x2 - x1) - origin[0], y1 + 0.92 * (y2 - y1) - origin[1]),
            fontsize=9,
            ha="center",
            va="center",
            bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8, "lw": 0},
            zorder=5,
        )
    _label_hotspots(ax, hotspots, origin)
    marked = _mark_control(ax, control, origin)
    _map_furniture(ax, frame)
    handles = [
        Patch(color=GREEN, label="within tolerance"),
        Patch(color=REDS[2], label="cut remaining"),
        Patch(color=BLUES[2], label="over-dug"),
        Patch(color=GREY, label="not surveyed"),
    ]
    if len(frame.outline):
        handles.append(Line2D([], [], color="k", lw=0.9, label="design outline"))
    if frame.stations:
        handles.append(Line2D([], [], color=STATION_COLOURS[0], lw=1.1, ls="--", label="station footprints"))
    handles += [
        Line2D([], [], ls="", label=f"control point: {CONTROL_STYLE[k][2]}", **_control_marker(k))
        for k in marked
    ]
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.09), ncol=3, fontsize=9, frameon=False
    )
    return _png(fig)


CONTROL_STATUS = {"used": "fitted", "outlier": "outlier, left out", "off_area": "off the survey"}
"""A control point's status in the fit (survey.json ``control.points[].status``) as the report words it."""
CONTROL_STYLE = {
    "used": ("^", "k", CONTROL_STATUS["used"]),
    "outlier": ("X", "#c00000", CONTROL_STATUS["outlier"]),
    "off_area": ("^", "none", CONTROL_STATUS["off_area"]),
}
"""A control point's marker, face colour and legend text by its status in the fit."""


def _control_marker(status: str) -> dict:
    marker, face, _ = CONTROL_STYLE[status]
    edge = "k" if face == "none" else "white"
    return {"marker": marker, "markerfacecolor": face, "markeredgecolor": edge, "markersize": 8}


def _mark_control(ax, control, origin) -> list[str]:
    """Control points on a map, by status, each named; the statuses drawn, in ``CONTROL_STYLE`` order."""
    drawn = []
    for status in CONTROL_STYLE:
        pts = [p for p in control if p.get("status") == status]
        if not pts:
            continue
        drawn.append(status)
        x = np.array([p["x_m"] for p in pts]) - origin[0]
        y = np.array([p["y_m"] for p in pts]) - origin[1]
        ax.plot(x, y, ls="", zorder=6, **_control_marker(status))
        for xi, yi, p in zip(x, y, pts, strict=True):
            ax.annotate(str(p.get("name", "")), (xi, yi), xytext=(4, 4), textcoords="offset points", fontsize=7,
                        zorder=6, bbox={"boxstyle": "round,pad=0.1", "fc": "white", "alpha": 0.6, "lw": 0})  # fmt: skip
    return drawn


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
            zorder=5,
        )


def class_map(dv: Deviation, frame: MapFrame, hotspots=()) -> bytes:
    """Cell classes after the significance test, with the hotspot ids."""
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    codes = sorted(CLASS_COLOURS)
    cmap = ListedColormap([CLASS_COLOURS[c] for c in codes])
    fig, ax = plt.subplots(figsize=_figsize(frame, 0.3))
    ext = _map_axes(ax, dv, frame, "Classes (deviation against tolerance and survey sigma)")
    ax.imshow(
        np.where(dv.cls >= 0, dv.cls, np.nan),
        extent=ext,
        cmap=cmap,
        vmin=-0.5,
        vmax=len(codes) - 0.5,
        interpolation="nearest",
    )
    _label_hotspots(ax, hotspots, frame.origin)
    _map_furniture(ax, frame)
    handles = [Patch(color=CLASS_COLOURS[c], label=CLASS_NAMES[c]) for c in codes]
    if len(frame.outline):
        handles.append(Line2D([], [], color="k", lw=0.9, label="design outline"))
    if frame.stations:
        handles.append(Line2D([], [], color=STATION_COLOURS[0], lw=1.1, ls="--", label="station footprints"))
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.09), ncol=2, fontsize=9, frameon=False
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


def sigma_map(dv: Deviation, frame: MapFrame) -> bytes:
    """The survey's 1-sigma elevation uncertainty on the surveyed cells (grey: not surveyed)."""
    plt = _plt()
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=_figsize(frame, 1.3))
    ext = _map_axes(ax, dv, frame, "Survey uncertainty (1 sigma)")
    nodata = np.where(dv.cls == CLASS_NO_DATA, 1.0, np.nan)
    ax.imshow(nodata, extent=ext, cmap=ListedColormap([GREY]), vmin=0, vmax=1, interpolation="nearest")
    s = np.where(dv.covered, dv.sigma_m, np.nan) * 100.0
    vmax = np.nanpercentile(s, 99) if np.isfinite(s).any() else 1.0
    im = ax.imshow(s, extent=ext, cmap="viridis", vmin=0, vmax=vmax, interpolation="nearest")
    fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02).set_label("sigma [cm]")
    _map_furniture(ax, frame)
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
            label="as-built, 2nd-order fit (appendix)",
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
