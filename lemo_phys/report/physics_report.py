"""Plausibility report of physics checks: ``report.json`` + a self-contained ``report.html``.

:func:`write_report` takes one or more :class:`~lemo_phys.physics.checks.CheckResult`
(e.g. ``{"stage1": r1, "stage3": r3, "refined": r4}``) and writes

* ``report.json``: conventions (z-up, metres, seconds, quaternion order wxyz), and per
  motion: thresholds, pass/fail per check, summary metrics, per-frame series, details
  (penetration by part / scene geom, normal force by part, solver); with several motions
  a ``comparison`` table (metric -> value per motion);
* ``report.html``: one file, no network: inline CSS, plots as inline SVG (matplotlib),
  rendered frames as base64 PNG (MuJoCo offscreen, contacts drawn), for each simulated
  motion the simulated body at the same frames and an animated view
  (:mod:`lemo_phys.report.simulated`) with the tracking numbers, a summary table, a
  side-by-side comparison when several motions are given, and a small inline script
  (sortable tables) that logs ``lemo-phys report ready: errors=N`` to the console, N
  counting script/resource errors on the page (the browser test reads it).
"""

from __future__ import annotations

import base64
import html
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


from lemo_phys.physics.checks import CHECK_NAMES, CONVENTIONS, CheckResult, Criterion
from lemo_phys.report.frames import pick_frames, render_frames, strip_png
from lemo_phys.report.plots import PLOTS, plot_svg
from lemo_phys.report.simulated import animation_bytes, has_simulation, render_simulated, tracking_facts
from lemo_phys.utils.atomic import write_json, write_text

log = logging.getLogger(__name__)

#: (summary key, label, scale, unit, lower is better) shown in the summary/comparison tables
METRICS: tuple[tuple[str, str, float, str, bool], ...] = (
    ("mean_contact_penetration_m", "mean penetration while in contact", 1000.0, "mm", True),
    ("mean_penetration_m", "mean penetration (all frames)", 1000.0, "mm", True),
    ("max_penetration_m", "max penetration", 1000.0, "mm", True),
    ("median_ghost_force", "median ghost force", 1.0, "m g", True),
    ("p95_ghost_force", "95th pct ghost force", 1.0, "m g", True),
    ("peak_ghost_force", "peak ghost force (held 0.1 s)", 1.0, "m g", True),
    ("median_ghost_torque_m", "median ghost torque", 1.0, "m g * m", True),
    ("mean_ls_cone_violation", "LS friction-cone violation", 1.0, "m g", True),
    ("mean_ls_negative_normal", "LS negative normal force", 1.0, "m g", True),
    ("skating_ratio", "skating frames", 100.0, "%", True),
    ("median_slide_speed_m_per_s", "median foot slide speed in contact", 100.0, "cm/s", True),
    ("floating_ratio", "weight-bearing feet hovering", 100.0, "%", True),
    ("median_floating_gap_m", "median hover height", 1000.0, "mm", True),
    ("unsupported_ratio", "unsupported frames", 100.0, "%", True),
    ("unbalanced_ratio", "unbalanced quasi-static frames", 100.0, "%", True),
    ("mean_tracking_error_m", "simulated tracking: mean joint error", 1000.0, "mm", True),
    ("median_residual_force_m_g", "simulated tracking: median residual root force", 1.0, "m g", True),
    ("time_to_fall_s", "simulated tracking: time to fall", 1.0, "s", False),
    ("mass_kg", "mass", 1.0, "kg", False),
)

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #ddd;padding-bottom:4px}
h3{font-size:14px;margin:16px 0 6px}.note{color:#666;font-size:12px}
table{border-collapse:collapse;font-size:12px;margin:6px 0 12px;background:#fff}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#eee;cursor:pointer}
td.l,th.l{text-align:left}.pass{background:#d6f5d6;color:#135d13;font-weight:600}
.fail{background:#f8d4d4;color:#8a1111;font-weight:600}.best{font-weight:700;text-decoration:underline}
.verdict{font-size:14px;margin:4px 0;padding:6px 10px;border-radius:4px}
.verdict.ok{background:#d6f5d6;color:#135d13}.verdict.bad{background:#f8d4d4;color:#8a1111}
.verdict ul{margin:4px 0 2px 18px;padding:0}.verdict li{margin:2px 0;font-size:13px}
.warn{background:#fff3cd;color:#6b4e00;border:1px solid #e6c96b;padding:6px 10px;border-radius:4px;margin:6px 0;font-size:13px}
.nj{background:#eee;color:#555}
.plot{background:#fff;border:1px solid #ddd;margin:6px 0;display:inline-block}
img.strip{max-width:100%;border:1px solid #ccc;background:#fff}img.anim{border:1px solid #ccc;background:#fff;display:block}
"""

SCRIPT = """
(function(){
  var errors = 0;
  window.addEventListener('error', function(){ errors += 1; }, true);
  function sortTable(table, col){
    var body = table.tBodies[0]; if(!body) return;
    var rows = Array.prototype.slice.call(body.rows);
    var asc = table.getAttribute('data-sort') !== col + 'a';
    rows.sort(function(a, b){
      var x = a.cells[col].getAttribute('data-v') || a.cells[col].textContent;
      var y = b.cells[col].getAttribute('data-v') || b.cells[col].textContent;
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : String(x).localeCompare(String(y));
      return asc ? c : -c;
    });
    rows.forEach(function(r){ body.appendChild(r); });
    table.setAttribute('data-sort', col + (asc ? 'a' : 'd'));
  }
  document.querySelectorAll('table.sortable').forEach(function(t){
    Array.prototype.forEach.call(t.tHead.rows[0].cells, function(th, i){
      th.addEventListener('click', function(){ sortTable(t, i); });
    });
  });
  window.addEventListener('load', function(){
    var imgs = document.querySelectorAll('img');
    Array.prototype.forEach.call(imgs, function(im){ if(!im.complete || im.naturalWidth === 0){ errors += 1; } });
    document.querySelectorAll('.verdict > b').forEach(function(b){ console.log('lemo-phys verdict: ' + b.textContent); });
    console.log('lemo-phys report ready: motions=' + document.querySelectorAll('section.motion').length + ' errors=' + errors);
  });
})();
"""


def _fmt(value: Any, scale: float = 1.0) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    v = float(value) * scale
    if not math.isfinite(v):
        return "–"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def comparison_table(results: Mapping[str, CheckResult]) -> dict[str, dict[str, Any]]:
    """``{metric: {motion: value}}`` of :data:`METRICS` present in any result (raw units)."""
    table: dict[str, dict[str, Any]] = {}
    for key, *_ in METRICS:
        row = {name: r.summary.get(key) for name, r in results.items()}
        if any(v is not None for v in row.values()):
            table[key] = row
    return table


def _num(v: float) -> str:
    """A measured value for a reader: 3 significant digits, tiny values as 0."""
    if not math.isfinite(v):
        return "–"
    a = abs(v)
    if a < 5e-4:
        return "0"
    return f"{v:.0f}" if a >= 100 else f"{v:.1f}" if a >= 10 else f"{v:.2f}" if a >= 1 else f"{v:.3f}"


def _criterion_text(c: Criterion) -> str:
    op = "≤" if c.passed else ">"
    return f"{_num(c.value)} {op} {_num(c.limit)} {c.unit}"


def _verdict_html(results: Mapping[str, CheckResult]) -> str:
    """One line per motion (plausible or not) and, per failed check, its values and reason."""
    out = []
    for name, r in results.items():
        fails = r.failures()
        if not fails:
            judged = [v.check for v in r.verdicts.values() if v.status == "pass"]
            out.append(f'<div class="verdict ok"><b>{html.escape(name)}: physically plausible</b> '
                       f'({html.escape(", ".join(judged))} pass)</div>')  # fmt: skip
            continue
        items = []
        for v in fails:
            crit = "; ".join(html.escape(f"{c.label} {_criterion_text(c)}") for c in v.criteria if not c.passed)
            items.append(f"<li><b>{html.escape(v.check)}</b>: {html.escape(v.reason)} <span class=\"note\">({crit})</span></li>")
        out.append(f'<div class="verdict bad"><b>{html.escape(name)}: NOT physically plausible</b> — '
                   f'{len(fails)} of {len(r.passed)} checks fail<ul>{"".join(items)}</ul></div>')  # fmt: skip
    return "".join(out)


def _warnings_html(results: Mapping[str, CheckResult], extra: Mapping[str, Any] | None) -> str:
    """Warnings a reader must not miss: unsound ground truth, a refinement that made things worse."""
    warns = []
    gt = results.get("ground_truth")
    if gt is not None and gt.failures():
        why = "; ".join(f"{v.check}: {v.reason}" for v in gt.failures())
        warns.append(f"This recording's ground truth is not physically sound: {why}. Verdicts on the fits are judged against "
                     "physics, not against this ground truth, but a fit that copies it inherits these failures.")  # fmt: skip
    ref = (extra or {}).get("refinement")
    if ref and "before_after" in ref:
        labels = {k: (label, scale, unit) for k, label, scale, unit, _ in METRICS}
        worse = []
        for key, v in ref["before_after"].items():
            b, a = v.get("before"), v.get("after")
            if b is None or a is None or not (math.isfinite(float(b)) and math.isfinite(float(a))):
                continue
            label, scale, unit = labels.get(key, (key, 1.0, ""))
            tol = 1e-3 * max(abs(float(b)), 1e-3)
            if float(a) > float(b) + tol:
                worse.append(f"{label} {_fmt(b, scale)} → {_fmt(a, scale)} {unit}")
        if worse:
            warns.append(f"Refinement of {ref.get('input', '')} made these worse: " + "; ".join(worse) + ".")
    return "".join(f'<div class="warn">⚠ {html.escape(w)}</div>' for w in warns)


def _summary_html(results: Mapping[str, CheckResult]) -> str:
    extra_checks = [c for r in results.values() for c in r.verdicts if c not in CHECK_NAMES]  # e.g. a robot's own checks
    checks = [c for c in CHECK_NAMES if any(c in r.verdicts for r in results.values())] + list(dict.fromkeys(extra_checks))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in checks)
    rows = []
    for name, r in results.items():
        cells = []
        for c in checks:
            v = r.verdicts.get(c)
            if v is None:
                cells.append("<td>–</td>")
                continue
            label = {"pass": "PASS", "fail": "FAIL", "not judged": "not judged"}[v.status]
            cls = {"pass": "pass", "fail": "fail", "not judged": "nj"}[v.status]
            vals = "<br>".join(f'<span class="note">{html.escape(_criterion_text(k))}</span>' for k in v.criteria)
            cells.append(f'<td class="{cls}" data-v="{int(v.status == "pass")}" title="{html.escape(v.reason)}">{label}<br>{vals}</td>')
        rows.append(f'<tr><td class="l">{html.escape(name)}</td><td>{r.n_frames}</td><td>{_fmt(r.fps)}</td>{"".join(cells)}</tr>')
    return (
        '<table class="sortable"><thead><tr><th class="l">motion</th><th>frames</th><th>fps</th>'
        f"{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
        '<p class="note">Each cell: the verdict, then every value judged against its threshold in the unit shown. '
        "Hover a cell for the reason.</p>"
    )


def _metrics_html(results: Mapping[str, CheckResult]) -> str:
    names = list(results)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for key, label, scale, unit, lower in METRICS:
        vals = [results[n].summary.get(key) for n in names]
        if all(v is None for v in vals):
            continue
        finite = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
        best = (min(finite) if lower else max(finite)) if len(finite) > 1 and len(set(finite)) > 1 else None
        cells = []
        for v in vals:
            cls = ' class="best"' if best is not None and v is not None and float(v) == best else ""
            cells.append(f'<td{cls} data-v="{_fmt(v, scale)}">{_fmt(v, scale)}</td>')
        rows.append(f'<tr><td class="l">{html.escape(label)}</td><td class="l">{unit}</td>{"".join(cells)}</tr>')
    return (
        f'<table class="sortable"><thead><tr><th class="l">metric</th><th class="l">unit</th>{head}</tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def _thresholds_html(results: Mapping[str, CheckResult]) -> str:
    """Every criterion with its limit and unit, per check (from the first motion's verdicts)."""
    first = next(iter(results.values()))
    rows = []
    for v in first.verdicts.values():
        for c in v.criteria:
            note = " (reported, not judged)" if v.status == "not judged" else ""
            rows.append(f'<tr><td class="l">{html.escape(v.check)}{note}</td><td class="l">{html.escape(c.label)}</td>'
                        f"<td>≤ {_fmt(c.limit)}</td><td class=\"l\">{html.escape(c.unit)}</td></tr>")  # fmt: skip
    return ('<table><thead><tr><th class="l">check</th><th class="l">criterion</th><th>limit</th><th class="l">unit</th></tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table>"
            '<p class="note">All settings (SI units) are in report.json under each motion\'s "thresholds"; '
            "docs/physics_checks.md says how they were chosen.</p>")


def _qp_text(qp: Mapping[str, Any]) -> str:
    """The contact QP's solver and per-frame return statuses in words."""
    status = str(qp.get("status", ""))
    if not status or status == "no contacts":
        return f"contact forces: {qp.get('solver', '?')} QP, no frame with contacts"
    parts = []
    for item in status.split(", "):
        k, _, n = item.partition(": ")
        word = {"1": "optimal", "True": "solved", "2": "optimal (soft)"}.get(k, f"status {k}")
        parts.append(f"{n} {word}")
    return f"contact forces: {qp.get('solver', '?')} QP per frame ({', '.join(parts)}), friction μ = {qp.get('mu')}"


def _table_html(title: str, table: Mapping[str, Mapping[str, Any]]) -> str:
    if not table:
        return f'<p class="note">{html.escape(title)}: none</p>'
    rows = "".join(
        f'<tr><td class="l">{html.escape(k)}</td><td>{v["frames"]}</td><td>{_fmt(v["max_depth_m"], 1000)}</td></tr>'
        for k, v in sorted(table.items(), key=lambda kv: -kv[1]["max_depth_m"])
    )
    return (
        f'<h3>{html.escape(title)}</h3><table class="sortable"><thead><tr><th class="l">name</th><th>frames</th>'
        f"<th>max depth [mm]</th></tr></thead><tbody>{rows}</tbody></table>"
    )


def _frames_html(name: str, r: CheckResult, frames_to_render: int | Sequence[int], animate: bool = True) -> str:
    if r.model is None or r.qpos is None:
        return '<p class="note">no model attached to this result: frames not rendered</p>'
    if isinstance(frames_to_render, int):
        if frames_to_render <= 0:
            return ""
        frames = pick_frames(r.n_frames, frames_to_render, r.series)
    else:
        frames = sorted({int(f) for f in frames_to_render if 0 <= int(f) < r.n_frames})
    if not frames:
        return ""
    try:
        weight = float(r.summary.get("mass_kg", 0.0)) * 9.81 or None
        images = render_frames(r.model, r.qpos, frames, r.contacts, weight=weight)
    except Exception as exc:  # noqa: BLE001 - offscreen GL may be missing; the report still has everything else
        log.warning("could not render frames of %s (%s: %s); set MUJOCO_GL=egl", name, type(exc).__name__, exc)
        return f'<p class="note">frames not rendered: {html.escape(type(exc).__name__)}: {html.escape(str(exc))}</p>'
    png = strip_png(images, [f"t={f / r.fps:.2f}s (#{f})" for f in frames])
    b64 = base64.b64encode(png).decode("ascii")
    kinematic = (
        f'<img class="strip" alt="frames of {html.escape(name)}" src="data:image/png;base64,{b64}">'
        '<p class="note">green: contacts within the margin; red: penetrating contacts; orange: QP contact '
        "forces (1 m = body weight).</p>"
    )
    return kinematic + _simulated_html(name, r, frames, animate)


def _tracking_facts_text(r: CheckResult) -> str:
    """The tracking numbers of one motion in words (controller, verdict, error, residual, fall)."""
    f = tracking_facts(r)
    fall = f"falls at {f['time_to_fall_s']:.2f} s ({f['fall_reason']})" if f["time_to_fall_s"] is not None else "no fall"
    return (f"controller: {f['controller']}; tracking verdict: {f['status']}; mean joint error {_fmt(f['mean_joint_error_mm'])} mm; "
            f"median residual root force {_fmt(f['median_residual_force_m_g'])} m g; {fall}; "
            f"{f['frames_simulated']} of {r.n_frames} frames simulated in {_fmt(f['seconds'])} s")  # fmt: skip


def _simulated_html(name: str, r: CheckResult, frames: Sequence[int], animate: bool) -> str:
    """The simulated body at the kinematic strip's frames (kinematic ghost), its numbers and an animation."""
    if not has_simulation(r):
        return ""
    try:
        images, labels = render_simulated(r, frames)
        png = strip_png(images, labels)
        anim = animation_bytes(r) if animate else None
    except Exception as exc:  # noqa: BLE001 - offscreen GL may be missing; the report still has everything else
        log.warning("could not render the simulated body of %s (%s: %s); set MUJOCO_GL=egl", name, type(exc).__name__, exc)
        return f'<p class="note">simulated body not rendered: {html.escape(type(exc).__name__)}: {html.escape(str(exc))}</p>'
    b64 = base64.b64encode(png).decode("ascii")
    out = (
        f'<h3>Simulated body ({html.escape(str(tracking_facts(r)["controller"]))} tracking)</h3>'
        f'<p class="note sim-facts">{html.escape(_tracking_facts_text(r))}.</p>'
        f'<img class="strip sim" alt="simulated body of {html.escape(name)}" src="data:image/png;base64,{b64}">'
        '<p class="note">The body MuJoCo simulated with joint torques (and the reported residual root force), at the frames '
        "of the strip above; grey ghost: the kinematic motion at the same frame. After a fall the last simulated frame is shown.</p>"
    )
    if anim is not None:
        data, mime = anim
        out += (f'<img class="anim" alt="kinematic and simulated {html.escape(name)}, animated" '
                f'src="data:{mime};base64,{base64.b64encode(data).decode("ascii")}">'
                '<p class="note">Animated: kinematic (left), simulated with the kinematic ghost (right), real time.</p>')  # fmt: skip
    return out


def _simulations_html(results: Mapping[str, CheckResult], extra: Mapping[str, Any] | None = None) -> str:
    """One row per simulated motion: which controller made the simulated body, its numbers and
    (``extra["simulated"]``: ``{label: file beside the report}``) its trajectory file."""
    files = dict((extra or {}).get("simulated") or {})
    rows = []
    for name, r in results.items():
        if getattr(r, "simulation", None) is None:
            continue
        f = tracking_facts(r)
        fall = _fmt(f["time_to_fall_s"]) + (f" ({html.escape(str(f['fall_reason']))})" if f["fall_reason"] else "") if f["time_to_fall_s"] is not None else "no fall"
        rows.append(f'<tr><td class="l"><a href="#motion-{html.escape(name)}">{html.escape(name)}</a></td><td class="l">{html.escape(str(f["controller"]))}</td>'
                    f'<td class="l">{html.escape(str(f["status"]))}</td><td>{_fmt(f["mean_joint_error_mm"])}</td>'
                    f'<td>{_fmt(f["median_residual_force_m_g"])}</td><td class="l">{fall}</td>'
                    f'<td>{f["frames_simulated"]} / {r.n_frames}</td><td>{_fmt(f["seconds"])}</td>'
                    f'<td class="l">{_file_link(files.get(name))}</td></tr>')  # fmt: skip
    if not rows:
        return ""
    return ('<h2>Simulated bodies</h2><table class="sortable" id="simulations"><thead><tr><th class="l">motion</th><th class="l">controller</th>'
            '<th class="l">tracking verdict</th><th>mean joint error [mm]</th><th>median residual root force [m g]</th>'
            '<th class="l">time of fall [s]</th><th>frames simulated</th><th>tracking [s]</th><th class="l">trajectory</th></tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table>"
            '<p class="note">Each motion was tracked in MuJoCo by the controller named (feedforward: inverse dynamics with '
            "friction-cone contact forces plus PD feedback; mpc: sampling-based model-predictive tracking, docs/tracking.md); "
            "each motion's section shows the simulated body beside the kinematic one. Trajectory: what the simulated body "
            "performed, as a motion npz (AMASS-style, frames after a fall left out).</p>")  # fmt: skip


def _file_link(name: str | None) -> str:
    if not name:
        return "–"
    s = html.escape(str(name), quote=True)
    return f'<a href="{s}">{s}</a>'


def _video_html(extra: Mapping[str, Any] | None) -> str:
    """A ``<video>`` of ``extra["video"]`` (a file beside the report: H.264 mp4 or WebM)."""
    src = (extra or {}).get("video")
    if not src:
        return ""
    mime = "video/webm" if str(src).lower().endswith(".webm") else "video/mp4"
    s = html.escape(str(src), quote=True)
    return (f'<h2>Video</h2><video controls muted loop playsinline preload="metadata" style="max-width:100%">'
            f'<source src="{s}" type="{mime}"><a href="{s}">{s}</a></video>')


def _refinement_html(ref: Mapping[str, Any] | None) -> str:
    if not ref or "before_after" not in ref:
        return ""
    labels = {k: (label, scale, unit) for k, label, scale, unit, _ in METRICS}
    rows = []
    for key, v in ref["before_after"].items():
        label, scale, unit = labels.get(key, (key, 1.0, ""))
        rows.append(f'<tr><td class="l">{html.escape(label)}</td><td class="l">{unit}</td><td>{_fmt(v.get("before"), scale)}</td><td>{_fmt(v.get("after"), scale)}</td></tr>')
    disp = _fmt(ref.get("mean_joint_displacement_m"), 1000)
    return (
        f'<h2>Refinement of {html.escape(str(ref.get("input", "")))}</h2>'
        f'<p class="note">mean joint displacement from the input {disp} mm (max {_fmt(ref.get("max_joint_displacement_m"), 1000)} mm), '
        f'{_fmt(ref.get("seconds"))} s.</p>'
        '<table><thead><tr><th class="l">metric</th><th class="l">unit</th><th>before</th><th>after</th></tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def render_html(
    results: Mapping[str, CheckResult],
    frames_to_render: int | Sequence[int] = 6,
    title: str = "Physics plausibility report",
    extra: Mapping[str, Any] | None = None,
    animate: bool = True,
) -> str:
    """The report page as one HTML string (see module doc); ``animate``: an animated view of
    each simulated motion (kinematic | simulated)."""
    runs = {n: (r.series["time_s"], r.series, r.thresholds) for n, r in results.items()}
    plots = []
    for spec in PLOTS:
        svg = plot_svg(spec, runs)
        if svg is not None:
            plots.append(f'<div class="plot" id="plot-{spec.key}">{svg}</div>')
    sections = []
    for name, r in results.items():
        sections.append(
            f'<section class="motion" id="motion-{html.escape(name)}"><h2>Motion: {html.escape(name)}</h2>'
            f'<p class="note">{r.n_frames} frames at {_fmt(r.fps)} fps, mass {_fmt(r.summary.get("mass_kg"))} kg, '
            f'{html.escape(_qp_text(r.details.get("qp", {})))}, checks took {_fmt(r.summary.get("seconds_total"))} s.</p>'
            f"{_frames_html(name, r, frames_to_render, animate)}"
            f'{_table_html("Penetration by body part", r.details.get("penetration_by_part", {}))}'
            f'{_table_html("Penetration by scene geom", r.details.get("penetration_by_scene_geom", {}))}'
            "</section>"
        )
    conv = ", ".join(f"{k}: {v}" for k, v in CONVENTIONS.items())
    compare = (
        f"<h2>Side-by-side comparison</h2>{_metrics_html(results)}" if len(results) > 1 else f"<h2>Metrics</h2>{_metrics_html(results)}"
    )
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><p class=\"note\">lemo-phys physics checks. Conventions: {html.escape(conv)}.</p>"
        f"<h2>Verdict</h2>{_verdict_html(results)}{_warnings_html(results, extra)}"
        f"<h2>Checks</h2>{_summary_html(results)}{compare}{_simulations_html(results, extra)}{_video_html(extra)}"
        f"{_refinement_html((extra or {}).get('refinement'))}"
        f"<h2>Time series</h2>{''.join(plots)}"
        f"{''.join(sections)}"
        f"<h2>Thresholds</h2>{_thresholds_html(results)}"
        f"<script>{SCRIPT}</script></body></html>"
    )


def write_report(
    results: Mapping[str, CheckResult] | CheckResult,
    out_dir: str | Path,
    *,
    frames_to_render: int | Sequence[int] = 6,
    title: str = "Physics plausibility report",
    extra: Mapping[str, Any] | None = None,
    animate: bool = True,
) -> tuple[Path, Path]:
    """Write ``out_dir/report.json`` and ``out_dir/report.html`` (atomically).

    Args:
        results: ``{label: CheckResult}`` (one or several motions; order kept) or one result.
        out_dir: output folder (created).
        frames_to_render: number of frames spread over each motion (the worst penetration
            frame included), or explicit frame indices; 0 renders none.
        title: page title.
        extra: more JSON-able data stored under ``"extra"`` in report.json (e.g. the
            refinement's before/after table).
        animate: with each simulated motion (a result whose tracking check ran) an animated
            image of the kinematic and the simulated body, besides the strip of the simulated body.

    Returns:
        (path of report.json, path of report.html).
    """
    if isinstance(results, CheckResult):
        results = {results.name: results}
    if not results:
        raise ValueError("write_report needs at least one CheckResult")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {
        "generator": "lemo-phys physics checks",
        "conventions": CONVENTIONS,
        "motions": {name: r.to_json() for name, r in results.items()},
        "passed": {name: r.ok for name, r in results.items()},
        "verdicts": {name: r.headline() for name, r in results.items()},
    }
    if len(results) > 1:
        doc["comparison"] = comparison_table(results)
    if extra:
        doc["extra"] = dict(extra)
    json_path = write_json(out / "report.json", doc)
    html_path = write_text(out / "report.html", render_html(results, frames_to_render, title, extra, animate))
    log.info("wrote %s and %s", json_path, html_path)
    return json_path, html_path


def load_report(path: str | Path) -> dict[str, Any]:
    """Read a report.json back (plain JSON)."""
    import json

    return json.loads(Path(path).read_text(encoding="utf-8"))


__all__ = ["METRICS", "comparison_table", "load_report", "render_html", "write_report"]
