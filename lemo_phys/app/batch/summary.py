"""The table across the items of a batch: ``summary.csv`` and a self-contained ``summary.html``.

One row per item: name, kind, status (``pass`` / ``fail`` / ``error``), seconds, the key
metrics (MPJPE in mm when the recording has ground truth, PSKL-J, NonColl, median ghost
force, penetration in mm, skating), the failed checks and the error message. Both files are
written atomically. Units: metres in the results, millimetres where a column says ``mm``.
"""

from __future__ import annotations

import csv
import html
import io
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lemo_phys.utils.atomic import write_text

#: (column header, metric key, scale) of the metric columns
METRIC_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("MPJPE_mm", "MPJPE_m", 1000.0),
    ("PSKL_J_PA", "PSKL_J_PA", 1.0),
    ("PSKL_J_AP", "PSKL_J_AP", 1.0),
    ("NonColl", "NonColl", 1.0),
    ("ghost_force", "median_ghost_force", 1.0),
    ("mean_penetration_mm", "mean_penetration_m", 1000.0),
    ("max_penetration_mm", "max_penetration_m", 1000.0),
    ("skating_ratio", "skating_ratio", 1.0),
    ("tracking_error_mm", "mean_tracking_error_m", 1000.0),
)
COLUMNS: tuple[str, ...] = ("name", "kind", "status", "skipped", "seconds", *(c for c, _, _ in METRIC_COLUMNS), "checks_failed", "error")


def _value(metrics: dict[str, Any], key: str, scale: float) -> float | None:
    v = metrics.get(key)
    if v is None or isinstance(v, bool):
        return None
    try:
        v = float(v) * scale
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def summary_rows(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Flat rows (:data:`COLUMNS`) of item results, sorted by name."""
    rows = []
    for r in sorted(results, key=lambda r: r["name"]):
        metrics = r.get("metrics") or {}
        row: dict[str, Any] = {
            "name": r["name"], "kind": r.get("kind", ""), "status": r.get("status", "error"),
            "skipped": bool(r.get("skipped", False)), "seconds": round(float(r.get("seconds") or 0.0), 3),
        }  # fmt: skip
        for col, key, scale in METRIC_COLUMNS:
            row[col] = _value(metrics, key, scale)
        row["checks_failed"] = " ".join(r.get("checks_failed") or [])
        row["error"] = (r.get("error") or "").splitlines()[0][:300] if r.get("error") else ""
        rows.append(row)
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


_CSS = """body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;font-size:13px}th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}
th{background:#f0f0f0}td.t{text-align:left}tr.pass td.s{background:#d8f5d8}tr.fail td.s{background:#fff0c0}
tr.error td.s{background:#ffd0d0}td.e{text-align:left;max-width:40em;color:#900}"""


def write_summary(results: Sequence[dict[str, Any]], out_dir: str | Path, title: str = "lemo-phys batch") -> tuple[Path, Path]:
    """Write ``out_dir/summary.csv`` and ``out_dir/summary.html`` (atomically).

    Args:
        results: item results (:func:`lemo_phys.app.batch.worker.process_item`).
        out_dir: the batch output folder.
        title: heading of the HTML page.

    Returns:
        (csv path, html path).
    """
    out = Path(out_dir)
    rows = summary_rows(results)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row[k] is None else row[k]) for k in COLUMNS})
    csv_path = write_text(out / "summary.csv", buf.getvalue())

    counts = {s: sum(r["status"] == s for r in rows) for s in ("pass", "fail", "error")}
    head = "".join(f"<th>{html.escape(c)}</th>" for c in COLUMNS)
    body = []
    for row in rows:
        cells = []
        for c in COLUMNS:
            cls = {"name": "t", "kind": "t", "status": "s t", "checks_failed": "t", "error": "e"}.get(c, "")
            cells.append(f'<td class="{cls}">{html.escape(_fmt(row[c]))}</td>')
        body.append(f'<tr class="{html.escape(row["status"])}">{"".join(cells)}</tr>')
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{_CSS}</style></head>
<body><h1>{html.escape(title)}</h1>
<p>{len(rows)} items: {counts['pass']} pass, {counts['fail']} fail (a physics or robot check failed), {counts['error']} error.
Written {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}. Units: mm where the column says so, ghost force as a
fraction of body weight, NonColl and skating as fractions. Per-item reports: <code>&lt;name&gt;/physics/report.html</code>;
errors: <code>&lt;name&gt;/error.txt</code>.</p>
<table><thead><tr>{head}</tr></thead><tbody>
{chr(10).join(body)}
</tbody></table></body></html>
"""
    html_path = write_text(out / "summary.html", page)
    return csv_path, html_path
