"""report.html: one self-contained page (inline CSS, figures as base64 PNG) rendered with jinja2.

The template lives here as a string rather than as package data so that it can never go missing from
an install.
"""

from __future__ import annotations

import base64

from .checks import placement_note
from .figures import CONTROL_STATUS

TEMPLATE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>Inspection report - {{ site or s.design.name }}</title>
<style>
 * { box-sizing: border-box; }
 body { font-family: "DejaVu Sans", Arial, Helvetica, sans-serif; margin: 0; color: #222; background: #f4f4f2; }
 header { background: #263238; color: #fff; padding: 18px 28px; }
 header h1 { margin: 0 0 4px 0; font-size: 24px; }
 header .sub { color: #cfd8dc; font-size: 13px; overflow-wrap: anywhere; }
 main { max-width: 1240px; margin: 0 auto; padding: 18px 28px 40px; }
 section { background: #fff; border-radius: 6px; padding: 14px 20px; margin: 16px 0; box-shadow: 0 1px 2px rgba(0,0,0,.12); }
 h2 { font-size: 18px; margin: 4px 0 12px; border-bottom: 1px solid #e0e0e0; padding-bottom: 6px; }
 h3 { font-size: 15px; margin: 14px 0 6px; }
 .verdict { display: inline-block; font-size: 20px; font-weight: bold; padding: 6px 18px; border-radius: 4px; color: #fff; }
 .v-pass { background: #2ca25f; } .v-fail { background: #c62828; } .v-inconclusive { background: #e69500; }
 .cards { display: grid; grid-template-columns: repeat(auto-fill, minmax(150px, 1fr)); gap: 10px; margin-top: 10px; }
 .card { background: #fafafa; border: 1px solid #e0e0e0; border-radius: 5px; padding: 8px 12px; min-width: 0; }
 .card .k { font-size: 12px; color: #666; } .card .v { font-size: 20px; font-weight: bold; } .card .a { font-size: 12px; color: #666; }
 .within { color: #2ca25f; } .above { color: #c62828; } .below { color: #1f5fa8; } .unc { color: #b07800; } .nodata { color: #757575; }
 .scroll { overflow-x: auto; max-width: 100%; }
 table { border-collapse: collapse; font-size: 13px; margin: 6px 0 10px; }
 th, td { border-bottom: 1px solid #e6e6e6; padding: 4px 10px; text-align: right; }
 th { background: #f0f0f0; } td.l, th.l { text-align: left; } td:not(.l) { white-space: nowrap; }
 .grid2 { display: flex; flex-wrap: wrap; gap: 18px; } .grid2 > div { flex: 1 1 420px; min-width: 0; }
 img { max-width: 100%; height: auto; }
 img.map { display: block; margin: 8px auto; max-height: 1100px; max-width: 100%; width: auto; }
 .reason { background: #fff3e0; border-left: 4px solid #c62828; padding: 6px 12px; margin: 6px 0; font-size: 14px; overflow-wrap: anywhere; }
 .v-pass ~ .reason { border-left-color: #2ca25f; }
 .warn { background: #fff8e1; border-left: 4px solid #e69500; padding: 6px 12px; margin: 6px 0; font-size: 13px; overflow-wrap: anywhere; }
 .mono { font-family: "DejaVu Sans Mono", monospace; font-size: 12px; word-break: break-all; }
 .note { font-size: 12px; color: #555; }
 dl.kv { display: grid; grid-template-columns: max-content minmax(0, 1fr); gap: 4px 14px; font-size: 13px; margin: 6px 0 10px; }
 dl.kv dt { color: #555; } dl.kv dd { margin: 0; overflow-wrap: anywhere; }
 .missing { color: #9e9e9e; font-style: italic; }
 @media (max-width: 600px) {
  header { padding: 12px 14px; } header h1 { font-size: 20px; }
  main { padding: 6px 8px 24px; }
  section { padding: 10px 12px; margin: 10px 0; }
  .cards { grid-template-columns: repeat(2, minmax(0, 1fr)); }
  dl.kv { grid-template-columns: minmax(0, 1fr); } dl.kv dd { margin-bottom: 6px; }
  th, td { padding: 4px 6px; }
 }
</style>
</head>
<body>
<header>
 <h1>As-built vs design inspection</h1>
 <div class="sub">site <b>{{ site or "not recorded" }}</b> &middot; surveyed {{ sv.surveyed_at or "(time not recorded)" }}
  &middot; design <b>{{ s.design.name }}</b> &middot; report {{ s.provenance.created_utc }}, inspect {{ s.provenance.tool_version }}</div>
</header>
<main>
<section id="verdict">
 <h2>Verdict</h2>
 <span class="verdict v-{{ s.verdict }}">{{ s.verdict | upper }}</span>
 {% for r in s.verdict_reasons %}<div class="reason">{{ r }}</div>{% endfor %}
 {% if pnote %}<p class="note">{{ pnote }}: the as-is elevation's 1-sigma from where the survey sits (appendix, placement error budget).</p>{% endif %}
 <p class="note">Tolerance {{ "%+.1f" | format(tol[0] * 100) }} / {{ "%+.1f" | format(tol[1] * 100) }} cm. A pass needs at most
 {{ s.parameters.max_out_pct }} % of the design out of tolerance (significant at {{ s.parameters.confidence_z }} sigma of the survey)
 and at least {{ s.parameters.min_coverage_pct }} % of it surveyed. Every share is of the whole design, {{ "%.2f" | format(a.design_area_m2) }} m&sup2;{% if a.design_area_off_grid_m2 %}
 ({{ "%.2f" | format(a.design_area_off_grid_m2) }} m&sup2; of it outside the survey grid: not surveyed){% endif %}.</p>
 <div class="cards">
  <div class="card"><div class="k">within tolerance</div><div class="v within">{{ pct(a.percent_within) }}</div><div class="a">{{ m2(a.within_area_m2) }}</div></div>
  <div class="card"><div class="k">cut remaining</div><div class="v above">{{ pct(a.percent_above) }}</div><div class="a">{{ m2(a.above_area_m2) }}</div></div>
  <div class="card"><div class="k">over-dug</div><div class="v below">{{ pct(a.percent_below) }}</div><div class="a">{{ m2(a.below_area_m2) }}</div></div>
  <div class="card"><div class="k">uncertain</div><div class="v unc">{{ pct(a.percent_uncertain) }}</div><div class="a">{{ m2(a.uncertain_area_m2) }}</div></div>
  <div class="card"><div class="k">not surveyed</div><div class="v nodata">{{ pct(a.percent_uncovered) }}</div><div class="a">{{ m2(a.uncovered_area_m2) }}</div></div>
 </div>
 <div class="cards">
  <div class="card"><div class="k">bias (mean deviation)</div><div class="v">{{ cm(st.mean_m) }}</div></div>
  <div class="card"><div class="k">volume cut remaining</div><div class="v above">{{ m3(v.cut_m3) }}</div></div>
  <div class="card"><div class="k">volume over-dug</div><div class="v below">{{ m3(v.fill_m3) }}</div></div>
 </div>
 {% for w in s.warnings %}<div class="warn">{{ w }}</div>{% endfor %}
</section>

<section id="map">
 <h2>Deviation map</h2>
 <p class="note">As-built minus design on every surveyed cell of {{ "%.3g" | format(a.cell_m * 100) }} cm. Green: within tolerance;
 red: cut remaining (as-built above design); blue: over-dug (below design); each further band is one more tolerance width;
 grey: design not surveyed (never filled in), also where the design lies beyond the survey grid; black line: the design's outline.
 Numbers mark the largest hotspots (table below).
 {% if origin[0] or origin[1] %}Map axes are metres from x = {{ "%.0f" | format(origin[0]) }}, y = {{ "%.0f" | format(origin[1]) }}{% if unit != "m" %} {{ unit }}{% endif %}.{% endif %}{% if unit != "m" %} Positions in the tables are in {{ unit }} ({{ s.asbuilt.units }}); lengths, areas, volumes and deviations in metres.{% endif %}</p>
 <div class="grid2">
  <div><img class="map" alt="deviation map" src="data:image/png;base64,{{ img.heatmap }}"></div>
  <div><img class="map" alt="class map" src="data:image/png;base64,{{ img.classes }}"></div>
 </div>
 <div class="grid2">
  <div><img alt="deviation histogram" src="data:image/png;base64,{{ img.histogram }}"></div>
  {% if img.sigma %}<div><img alt="survey sigma" src="data:image/png;base64,{{ img.sigma }}"></div>{% endif %}
 </div>
</section>

{% if s.stations %}{% set ms = s.stations %}
<section id="stations">
 <h2>Stations</h2>
 <p class="note">{{ ms.count }} station surveys merged into this DEM in {{ ms.crs }}{% if ms.crs_name %} ({{ ms.crs_name }}){% endif %}
 ({{ ms.merge_json }}). Before fusing, each station was corrected by a small rigid motion (shift dx, dy, dz; heading about its centre)
 estimated on the overlaps, each station's stated placement a prior of its sigma; a parameter the overlaps do not see keeps that prior.
 Dashed lines on the maps: each station's footprint{% if ms.stations | selectattr("outline", "equalto", "merged station band") | list %}
 (where a station's own survey was not found: the cells it weighs most in){% endif %}.
 Residuals: station minus the others on their overlaps, median / std.</p>
 <div class="scroll"><table>
  <tr><th class="l">station</th><th class="l">survey</th><th>dx</th><th>dy</th><th>dz</th><th>heading</th><th class="l">not observed</th><th>overlap m&sup2;</th><th>residual before</th><th>residual after</th></tr>
  {% for x in ms.stations %}{% set c, e = x.correction or {}, x.correction_sigma or {} %}<tr><td class="l">{{ x.name }}</td><td class="l mono">{{ x.survey }}</td>
  {% for k in ("dx_m", "dy_m", "dz_m") %}<td>{{ pm_cm(c[k], e[k]) }}</td>{% endfor %}
  <td>{{ pm_deg(c.heading_deg, e.heading_deg) }}</td><td class="l">{{ x.unobserved | join(", ") or "-" }}</td>
  <td>{{ "%.2f" | format(x.overlap_m2) if x.overlap_m2 is not none else "-" }}{% if not x.checked %} (not checked){% endif %}</td>
  <td>{{ res(x.residual_before) }}</td><td>{{ res(x.residual_after) }}</td></tr>{% endfor %}
 </table></div>
 {% if ms.overlaps %}
 <div class="scroll"><table>
  <tr><th class="l">overlap</th><th>area m&sup2;</th><th class="l">used</th><th>residual before</th><th>residual after</th></tr>
  {% for o in ms.overlaps %}<tr><td class="l">{{ o.name }}</td><td>{{ "%.2f" | format(o.area_m2) if o.area_m2 is not none else "-" }}</td><td class="l">{{ "yes" if o.used else "no (too small)" }}</td>
  <td>{{ res(o.residual_before) }}</td><td>{{ res(o.residual_after) }}</td></tr>{% endfor %}
 </table></div>
 {% else %}<p>The stations do not overlap: nothing was checked; they are merged as placed.</p>{% endif %}
 {% for w in ms.warnings %}<div class="warn">{{ w }}</div>{% endfor %}
</section>
{% endif %}

<section id="statistics">
 <h2>Statistics</h2>
 <div class="grid2">
 <div class="scroll">
 <table>
  <tr><th class="l">deviation (as-built - design)</th><th>value</th></tr>
  <tr><td class="l">cells compared</td><td>{{ st.count }}</td></tr>
  <tr><td class="l">mean (bias)</td><td>{{ cm(st.mean_m) }}</td></tr>
  <tr><td class="l">median</td><td>{{ cm(st.median_m) }}</td></tr>
  <tr><td class="l">standard deviation</td><td>{{ cmu(st.std_m) }}</td></tr>
  <tr><td class="l">RMSE</td><td>{{ cmu(st.rmse_m) }}</td></tr>
  <tr><td class="l">NMAD</td><td>{{ cmu(st.nmad_m) }}</td></tr>
  <tr><td class="l">5th / 95th percentile</td><td>{{ cm(st.p05_m) }} / {{ cm(st.p95_m) }}</td></tr>
  <tr><td class="l">minimum at (x, y)</td><td>{{ cm(st.min_m) }} at ({{ "%.2f" | format(st.min_at.x_m) }}, {{ "%.2f" | format(st.min_at.y_m) }})</td></tr>
  <tr><td class="l">maximum at (x, y)</td><td>{{ cm(st.max_m) }} at ({{ "%.2f" | format(st.max_at.x_m) }}, {{ "%.2f" | format(st.max_at.y_m) }})</td></tr>
  {% if st.sigma_median_m is defined and st.sigma_median_m is not none %}
  <tr><td class="l">survey sigma, median / 95th pct.</td><td>{{ cmu(st.sigma_median_m) }} / {{ cmu(st.sigma_p95_m) }}</td></tr>
  {% endif %}
 </table>
 </div>
 <div class="scroll">
 <table>
  <tr><th class="l">class</th><th>area m&sup2;</th><th>% of design</th></tr>
  <tr><td class="l within">within tolerance</td><td>{{ "%.2f" | format(a.within_area_m2) }}</td><td>{{ pct(a.percent_within) }}</td></tr>
  <tr><td class="l above">cut remaining (above)</td><td>{{ "%.2f" | format(a.above_area_m2) }}</td><td>{{ pct(a.percent_above) }}</td></tr>
  <tr><td class="l below">over-dug (below)</td><td>{{ "%.2f" | format(a.below_area_m2) }}</td><td>{{ pct(a.percent_below) }}</td></tr>
  <tr><td class="l unc">uncertain</td><td>{{ "%.2f" | format(a.uncertain_area_m2) }}</td><td>{{ pct(a.percent_uncertain) }}</td></tr>
  <tr><td class="l nodata">not surveyed</td><td>{{ "%.2f" | format(a.uncovered_area_m2) }}</td><td>{{ pct(a.percent_uncovered) }}</td></tr>
  {% if a.design_area_off_grid_m2 %}<tr><td class="l nodata">&nbsp; of it outside the survey grid</td><td>{{ "%.2f" | format(a.design_area_off_grid_m2) }}</td><td>{{ pct(100 * a.design_area_off_grid_m2 / a.design_area_m2) }}</td></tr>{% endif %}
  <tr><th class="l">whole design</th><th>{{ "%.2f" | format(a.design_area_m2) }}</th><th>100 %</th></tr>
 </table>
 <table>
  <tr><th class="l">volume</th><th>m&sup3;</th></tr>
  <tr><td class="l above">cut remaining (above design)</td><td>{{ "%.3f" | format(v.cut_m3) }}</td></tr>
  <tr><td class="l below">over-dug (below design)</td><td>{{ "%.3f" | format(v.fill_m3) }}</td></tr>
  <tr><td class="l">net (cut remaining - over-dug)</td><td>{{ "%.3f" | format(v.net_m3) }}</td></tr>
  <tr><td class="l">cut remaining beyond the upper tolerance</td><td>{{ "%.3f" | format(v.cut_beyond_tolerance_m3) }}</td></tr>
  <tr><td class="l">over-dug beyond the lower tolerance</td><td>{{ "%.3f" | format(v.fill_beyond_tolerance_m3) }}</td></tr>
  {% if v.net_sigma_independent_m3 is not none %}
  <tr><td class="l">net, 1 sigma (cells independent .. fully correlated)</td><td>{{ "%.3f" | format(v.net_sigma_independent_m3) }} .. {{ "%.3f" | format(v.net_sigma_correlated_m3) }}</td></tr>
  {% endif %}
 </table>
 </div>
 </div>
</section>

{% if s.checkpoints %}
<section id="checkpoints">
 <h2>Accuracy against checkpoints</h2>
 {% set c = s.checkpoints %}
 <p class="note">Survey DEM minus independently surveyed points ({{ c.file }}): {{ c.used }} of {{ c.points }} points on surveyed cells.</p>
 {% if c.rmse_m is not none %}
 <div class="scroll"><table>
  <tr><th>RMSE</th><th>mean</th><th>std</th><th>LE90 (empirical)</th><th>LE90 (1.6449 RMSE)</th><th>max |dz|</th></tr>
  <tr><td>{{ cmu(c.rmse_m) }}</td><td>{{ cm(c.mean_m) }}</td><td>{{ cmu(c.std_m) }}</td><td>{{ cmu(c.le90_m) }}</td><td>{{ cmu(c.le90_normal_m) }}</td><td>{{ cmu(c.max_abs_m) }}</td></tr>
 </table></div>
 {% endif %}
 <div class="scroll"><table>
  <tr><th class="l">point</th><th>x m</th><th>y m</th><th>z m</th><th>dz</th></tr>
  {% for r in c.residuals[:100] %}<tr><td class="l">{{ r.name }}</td><td>{{ "%.3f" | format(r.x_m) }}</td><td>{{ "%.3f" | format(r.y_m) }}</td><td>{{ "%.3f" | format(r.z_m) }}</td><td>{{ cm(r.dz_m) if r.dz_m is not none else "not surveyed" }}</td></tr>{% endfor %}
 </table></div>
</section>
{% endif %}

{% set ctl = sv.control %}{% if ctl %}
<section id="control">
 <h2>Control points the placement was adjusted to</h2>
 <p class="note">The survey's placement was {% if ctl.applied %}corrected to the control points of {{ ctl.file }} (fitted: {{ ctl.fitted | join(", ") }}; held: {{ ctl.held | join(", ") or "none" }}){% else %}checked against the control points of {{ ctl.file }} and kept ({{ ctl.reason or "reason not recorded" }}){% endif %}: {{ ctl.points_used if ctl.points_used is not none else "-" }} of {{ ctl.points | length }} used, RMS {{ "%.2f" | format(ctl.rms_before_cm) if ctl.rms_before_cm is not none else "-" }} cm before{% if ctl.rms_after_cm is not none %}, {{ "%.2f" | format(ctl.rms_after_cm) }} cm after{% endif %}{% if ctl.outliers %}; outliers left out: {{ ctl.outliers | join(", ") }}{% endif %}{% if ctl.off_area %}; off the survey: {{ ctl.off_area | join(", ") }}{% endif %}. They are marked on the deviation map by how the fit took them. Positions in the DEM's units; residuals point minus survey, cm; leave-one-out: the point against the fit of the others.{% if ctl.points | length > 100 %} The first 100 of {{ ctl.points | length }} are listed (all are in summary.json).{% endif %}</p>
 <div class="scroll"><table>
  <tr><th class="l">point</th><th>x</th><th>y</th><th>z</th><th class="l">status</th><th>before</th><th>after</th><th>leave-one-out</th></tr>
  {% for r in ctl.points[:100] %}<tr><td class="l">{{ r.name }}</td><td>{{ "%.3f" | format(r.x) }}</td><td>{{ "%.3f" | format(r.y) }}</td><td>{{ "%.3f" | format(r.z) }}</td><td class="l">{{ control_status.get(r.status, r.status) }}</td>{% for k in ("before_cm", "after_cm", "loo_cm") %}<td>{{ "%+.2f" | format(r[k]) if r[k] is not none else "-" }}</td>{% endfor %}</tr>{% endfor %}
 </table></div>
</section>
{% endif %}

<section id="sections">
 <h2>Cross-sections</h2>
 <p class="note">Along the design's main direction (fall line, or long axis when level) and across it, through the centre of the surveyed area{% if s.parameters.section %}, and along the requested line{% endif %}.
 The as-built profiles' polynomial fits are in the appendix.</p>
 <div class="scroll"><table>
  <tr><th class="l">section</th><th>start (x, y)</th><th>end (x, y)</th><th>length m</th><th>mean deviation</th><th>% within</th></tr>
  {% for x in s.sections %}<tr><td class="l">{{ x.name }}</td><td>{{ "%.2f, %.2f" | format(*x.start_m) }}</td><td>{{ "%.2f, %.2f" | format(*x.end_m) }}</td><td>{{ "%.2f" | format(x.length_m) }}</td>
  <td>{{ cm(x.mean_deviation_m) if x.mean_deviation_m is not none else "-" }}</td><td>{{ pct(x.percent_within) if x.percent_within is not none else "-" }}</td></tr>{% endfor %}
 </table></div>
 {% for p in img.sections %}<img alt="cross-section" src="data:image/png;base64,{{ p }}">{% endfor %}
</section>

<section id="hotspots">
 <h2>Hotspots</h2>
 <p class="note">{{ s.hotspots.count }} connected regions out of tolerance (at least {{ s.parameters.min_hotspot_area_m2 }} m&sup2;),
 largest volume first; all of them are in hotspots.csv and hotspots.geojson.{% if s.hotspots.count > hs | length %} The first {{ hs | length }} are listed.{% endif %}</p>
 {% if hs %}
 <div class="scroll"><table>
  <tr><th>id</th><th class="l">kind</th><th>area m&sup2;</th><th>mean dev.</th><th>extreme dev.</th><th>volume m&sup3;</th><th>at x</th><th>at y</th><th>extreme at x</th><th>y</th></tr>
  {% for h in hs %}<tr><td>{{ h.id }}</td><td class="l {{ h.kind }}">{{ "cut remaining" if h.kind == "above" else "over-dug" }}</td><td>{{ "%.3f" | format(h.area_m2) }}</td>
  <td>{{ cm(h.mean_deviation_m) }}</td><td>{{ cm(h.max_deviation_m) }}</td><td>{{ "%.4f" | format(h.volume_m3) }}</td><td>{{ "%.2f" | format(h.inside_x_m) }}</td><td>{{ "%.2f" | format(h.inside_y_m) }}</td>
  <td>{{ "%.2f" | format(h.extreme_x_m) }}</td><td>{{ "%.2f" | format(h.extreme_y_m) }}</td></tr>{% endfor %}
 </table></div>
 <p class="note">"at x, y": the region's cell nearest its centroid, where the map puts its number.</p>
 {% else %}<p>No region out of tolerance.</p>{% endif %}
</section>

<section id="inputs">
 <h2>Survey and inputs</h2>
 <dl class="kv">
  <dt>site</dt><dd>{% if site %}{{ site }}{% else %}<span class="missing">not recorded</span>{% endif %}</dd>
  <dt>surveyed at</dt><dd>{% if sv.surveyed_at %}{{ sv.surveyed_at }}{% else %}<span class="missing">not recorded</span>{% endif %}</dd>
  {% for role in ("rig", "prior") %}{% set f = sv[role] %}
  <dt>{{ role }} file</dt><dd>{% if f %}<span class="mono">{{ f.path }}</span><br><span class="mono">sha256 {{ f.sha256 or "not recorded" }}</span>{% else %}<span class="missing">not recorded</span>{% endif %}</dd>
  {% endfor %}
  <dt>survey record</dt><dd>{% if sv.survey_json %}<span class="mono">{{ sv.survey_json }}</span>{% else %}<span class="missing">not recorded (no survey.json beside the DEM)</span>{% endif %}</dd>
  {% for i in s.provenance.inputs %}
  <dt>{{ i.role }}</dt><dd><span class="mono">{{ i.path }}</span><br><span class="mono">sha256 {{ i.sha256 }}</span></dd>
  {% endfor %}
  <dt>frame</dt><dd>{{ s.asbuilt.crs or "vehicle frame (x forward, y left, metres)" }}{% if s.design.crs and s.design.crs != s.asbuilt.crs %}; design: {{ s.design.crs }}{% endif %}</dd>
  <dt>created (UTC)</dt><dd>{{ s.provenance.created_utc }} by inspect {{ s.provenance.tool_version }}</dd>
 </dl>
</section>

<section id="appendix">
 <h2>Appendix</h2>
 <h3>Cross-section fits</h3>
 <p class="note">Second-order fit of each as-built profile, z = a2 s&sup2; + a1 s + a0 (s in metres from the section's start).</p>
 <div class="scroll"><table>
  <tr><th class="l">section</th><th>a2 [1/m]</th><th>a1</th><th>a0 [m]</th><th>fit rms</th></tr>
  {% for x in s.sections %}<tr><td class="l">{{ x.name }}</td>
  {% if x.fit %}<td>{{ "%.5g" | format(x.fit.a2) }}</td><td>{{ "%.5g" | format(x.fit.a1) }}</td><td>{{ "%.5g" | format(x.fit.a0) }}</td><td>{{ cmu(x.fit.rms_m) }}</td>{% else %}<td colspan="4">too few surveyed samples</td>{% endif %}</tr>{% endfor %}
 </table></div>
 {% set pb = sv.placement_budget %}{% if pb %}
 <h3>Placement error budget</h3>
 <p class="note">Each link of the chain that places the survey ({{ pb.coordinates }} coordinates{% if not pb.placement_applicable %}; vehicle frame: the site placement is not applicable{% endif %}),
 as cm of elevation over {{ pb.cells }} cells: RMS, its part common to every cell (bias) and the part that varies. Total (root-sum-square) {{ "%.2f" | format(pb.total_cm) }} cm.{% if pb.get("control") %} The placement was then corrected to {{ pb.control.points }} control points: its sigma is the fit's, {{ "%.2f" | format(pb.control.sigma_cm) }} cm.{% endif %}</p>
 <div class="scroll"><table>
  <tr><th class="l">link</th><th>sigma</th><th class="l">unit</th><th class="l">source</th><th>RMS [cm]</th><th>bias [cm]</th><th>varying [cm]</th></tr>
  {% for x in pb.links %}<tr><td class="l">{{ x.name }}</td><td>{% if x.sigma is none %}-{% else %}{{ "%.4g" | format(x.sigma) }}{% endif %}</td><td class="l">{{ x.unit }}</td><td class="l">{{ x.source }}</td>
  {% if x.sigma is none %}<td colspan="3">{{ x.note }}</td>{% else %}<td>{{ "%.2f" | format(x.elevation_rms_cm) }}</td><td>{{ "%.2f" | format(x.bias_cm) }}</td><td>{{ "%.2f" | format(x.varying_cm) }}</td>{% endif %}</tr>{% endfor %}
 </table></div>{% endif %}
 <h3>Parameters</h3>
 <div class="scroll"><table>
  <tr><th class="l">parameter</th><th class="l">value</th></tr>
  {% for k, val in s.parameters.items() %}<tr><td class="l">{{ k }}</td><td class="l mono">{{ val }}</td></tr>{% endfor %}
  <tr><td class="l">design</td><td class="l mono">{{ s.design.name }}: {{ s.design.source }}, {{ s.design.units }}, CRS {{ s.design.crs }}</td></tr>
  <tr><td class="l">as-built DEM</td><td class="l mono">{{ s.asbuilt.nx }} x {{ s.asbuilt.ny }} cells of {{ s.asbuilt.cell_m }} m, bands {{ s.asbuilt.bands | join(", ") }}, CRS {{ s.asbuilt.crs }}</td></tr>
 </table></div>
 <h3>Run</h3>
 <dl class="kv">
  <dt>tool</dt><dd>inspect {{ s.provenance.tool_version }} (Python {{ s.provenance.python }}, numpy {{ s.provenance.numpy }})</dd>
  <dt>command</dt><dd class="mono">{{ s.provenance.command }}</dd>
 </dl>
 <div class="scroll"><table>
  <tr><th class="l">step</th><th>seconds</th></tr>
  {% for k, t in s.provenance.timings_s.items() %}<tr><td class="l">{{ k }}</td><td>{{ "%.3f" | format(t) }}</td></tr>{% endfor %}
 </table></div>
</section>
</main>
</body>
</html>
"""


def render_html(summary: dict, images: dict, origin: tuple[float, float], unit: str = "m") -> str:
    """Fill the template; ``images`` maps names to PNG bytes (``sections`` to a list of them).

    ``origin`` (what the maps subtract) and the tables' positions are in the DEM's ``unit``."""
    import jinja2

    def b64(v):
        return base64.b64encode(v).decode("ascii")

    img = {
        k: ([b64(x) for x in v] if isinstance(v, list) else (b64(v) if v else None))
        for k, v in images.items()
    }
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    t = env.from_string(TEMPLATE)
    return t.render(
        s=summary,
        a=summary["areas"],
        st=summary["statistics"],
        v=summary["volumes"],
        tol=summary["parameters"]["tolerance_m"],
        hs=summary["hotspots"]["list"][: summary["parameters"]["max_hotspots_listed"]],
        img=img,
        origin=origin,
        unit=unit,
        sv=summary["survey"],
        control_status=CONTROL_STATUS,
        pnote=placement_note(summary["survey"]),
        site=summary["survey"]["site"],
        m2=lambda m: f"{m:.2f} m²",
        cm=lambda m: "-" if m is None else f"{m * 100:+.2f} cm",
        cmu=lambda m: "-" if m is None else f"{m * 100:.2f} cm",
        m3=lambda m: f"{m:.3f} m³",
        pct=lambda p: "-" if p is None or p != p else f"{p:.1f} %",
        pm_cm=lambda v, e: "-" if v is None else f"{v * 100:+.2f} ± {(e or 0) * 100:.2f} cm",
        pm_deg=lambda v, e: "-" if v is None else f"{v:+.3f} ± {e or 0:.3f} deg",
        res=lambda d: "-" if d["median_cm"] is None else f"{d['median_cm']:+.2f} / {d['std_cm']:.2f} cm",
    )
