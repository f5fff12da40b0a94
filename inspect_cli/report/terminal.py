"""The verdict as the few lines a site engineer reads on the terminal (``inspect report``, ``inspect demo``)."""

from __future__ import annotations

from .checks import placement_note
from .config import ReportResult

#: Exit code of ``inspect report --fail-on`` when the verdict is one it was told to fail on (1 is a user error).
VERDICT_EXIT_CODE = 3
#: Verdicts each ``fail_on`` level exits non-zero for.
FAIL_ON = {"fail": ("fail",), "inconclusive": ("fail", "inconclusive")}


def verdict_lines(result: ReportResult | dict) -> list[str]:
    """The verdict block: the verdict, its reasons, the design's shares, volumes, hotspots, where the report is.

    Parameters
    ----------
    result
        What ``report.run`` returned, or the summary.json content.

    Returns
    -------
    list of str
        Plain text lines (no markup), the first ``verdict: PASS|FAIL|INCONCLUSIVE``; every share is of the
        whole design, in the report's words (cut remaining, over-dug, not surveyed).
    """
    s = result.summary if isinstance(result, ReportResult) else result
    a, v = s["areas"], s["volumes"]
    lo, hi = s["parameters"]["tolerance_m"]
    lines = [f"verdict: {s['verdict'].upper()}"]
    lines += [f"  - {r}" for r in s["verdict_reasons"]]
    lines.append(
        f"  design {a['design_area_m2']:.2f} m², tolerance {lo * 100:+.1f} / {hi * 100:+.1f} cm: "
        f"{a['percent_within']:.1f} % within, {a['percent_above']:.1f} % cut remaining, "
        f"{a['percent_below']:.1f} % over-dug, {a['percent_uncertain']:.1f} % uncertain, "
        f"{a['percent_uncovered']:.1f} % not surveyed"
    )
    lines.append(f"  volume: {v['cut_m3']:.3f} m³ cut remaining, {v['fill_m3']:.3f} m³ over-dug")
    pb = placement_note(s.get("survey") or {})
    if pb:
        lines.append(f"  {pb}")
    hs = s["hotspots"]
    if hs["count"]:
        h = hs["list"][0]
        kind = "cut remaining" if h["kind"] == "above" else "over-dug"
        lines.append(
            f"  hotspots: {hs['count']}; the largest, #1, {kind} {abs(h['volume_m3']):.3f} m³ "
            f"({h['area_m2']:.2f} m², extreme {h['max_deviation_m'] * 100:+.1f} cm) at x {h['inside_x_m']:.2f}, y {h['inside_y_m']:.2f}"
        )
    ms = s.get("stations")
    if ms:
        res = [
            (x["residual_before"]["std_cm"], x["residual_after"]["std_cm"])
            for x in ms["stations"]
            if x["residual_after"]["std_cm"] is not None
        ]
        spread = (
            f"; overlap residual std {max(b for b, _ in res):.2f} -> {max(a for _, a in res):.2f} cm (worst station)"
            if res
            else "; no overlap checked"
        )
        lines.append(f"  {ms['count']} stations merged in {ms['crs']}{spread} (report, section Stations)")
    n = len(s["warnings"])
    if n:
        lines.append(f"  {n} warning{'s' if n > 1 else ''} (in the report, section Verdict)")
    lines.append(f"  report: {s['report_dir']}/report.html")
    return lines


def exit_code(verdict: str, fail_on: str | None) -> int:
    """``VERDICT_EXIT_CODE`` when ``verdict`` is one ``fail_on`` (None, ``fail`` or ``inconclusive``) names, else 0."""
    return VERDICT_EXIT_CODE if fail_on is not None and verdict in FAIL_ON[fail_on] else 0
