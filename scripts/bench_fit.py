#!/usr/bin/env python
"""Table-1-shaped benchmark of the three-stage fit on a synthetic suite.

    python scripts/bench_fit.py --suite SUITE_ROOT --out DIR [--fits FITS] [--recordings A,B] [--no-variants]
    python scripts/bench_fit.py --tables-from DIR/bench_fit.json --out DIR   (tables only, no fitting)

``SUITE_ROOT`` is a ``lemo-phys synth-suite`` output (PROX layout with ``gt.npz``): the
**test** suite (``--suite test``, test split) is the one the project reports; the **tuning**
suite (``--suite tuning``, val split) is the one settings are chosen on (``docs/fit.md``,
"Benchmark suites"). The suite's name and splits are read from its ``suite.json``.

Per recording: LEMO's stages 1, 2, 3 (rows Stage 1, S2, S3), and unless ``--no-variants``
Stage 1 followed by a temporal stage with another smoothness term and no friction (rows DCT,
L2-A, L2-V and Ours-SP = Stage 1 + the learned smoothness prior only). Every fit is
resumable, so a rerun only evaluates; LEMO's stages are fitted into ``FITS/<rec>/`` (default
``DIR/<rec>/ours/``; with ``--stage1-from BENCH`` they start from BENCH's saved Stage 1, whose
flip repair and later stages are rerun, and the Stage-1 seconds are the repair's). Metrics (``lemo_phys.fit.evaluate``) are averaged over recordings (mean
of per-recording values), except PSKL in the mean table: it is the set-level PSKL of the
common implementation (power summed over all recordings, then normalised; LEMO's Table 1
scores all PROX sequences at once). The mean of per-recording PSKL is kept in the JSON as
``PSKL_*_recmean``. Seconds are per stage.

Besides the stage table: a per-recording table (MPJPE S1/S2/S3, occluded-joint MPJPE S2/S3
and Stage 3's gain over Stage 2, PSKL-J(P,A) S1/S3 and their ratio, LEMO's skating rule and
the per-foot rule, frames facing > 60 deg wrong, ankles crossed), the mean, median, standard
deviation, minimum and maximum over recordings of every column, and the issue's targets
with pass/fail (:data:`TARGETS`).

Writes ``DIR/bench_fit.json`` and ``DIR/bench_fit.md`` and prints the tables.
"""

from __future__ import annotations

import argparse
import logging
import platform
import shutil
import time
from pathlib import Path

import numpy as np
import torch

VARIANTS = {  # row name -> (smooth term, friction)
    "DCT": ("dct", False),
    "L2-A": ("l2_acceleration", False),
    "L2-V": ("l2_velocity", False),
    "Ours-SP": ("latent", False),
}
ROW_ORDER = ["Stage 1", "DCT", "L2-A", "L2-V", "Ours-SP", "S2", "S3", "gt"]

#: per-recording columns: key -> (header, format, (stage row, metric) or None for derived)
REC_COLUMNS: dict[str, tuple[str, str]] = {
    "MPJPE_S1_mm": ("MPJPE S1 mm", "{:.1f}"),
    "MPJPE_S2_mm": ("MPJPE S2 mm", "{:.1f}"),
    "MPJPE_S3_mm": ("MPJPE S3 mm", "{:.1f}"),
    "occl_S2_mm": ("occl. S2 mm", "{:.1f}"),
    "occl_S3_mm": ("occl. S3 mm", "{:.1f}"),
    "occl_gain_pct": ("occl. gain S3 vs S2 %", "{:.1f}"),
    "PSKL_J_PA_S1": ("PSKL-J(P,A) S1", "{:.3f}"),
    "PSKL_J_PA_S3": ("PSKL-J(P,A) S3", "{:.3f}"),
    "PSKL_ratio_S3_S1": ("PSKL-J S3/S1", "{:.3f}"),
    "skating_S1": ("skating S1", "{:.3f}"),
    "skating_S3": ("skating S3", "{:.3f}"),
    "skating_gt": ("skating GT", "{:.3f}"),
    "foot_skating_S1": ("skating/foot S1", "{:.3f}"),
    "foot_skating_S3": ("skating/foot S3", "{:.3f}"),
    "foot_skating_gt": ("skating/foot GT", "{:.3f}"),
    "facing_wrong_S1": ("facing >60° S1", "{:.0f}"),
    "facing_wrong_S3": ("facing >60° S3", "{:.0f}"),
    "ankles_crossed_S3": ("ankles crossed S3", "{:.3f}"),
    "ankles_crossed_gt": ("ankles crossed GT", "{:.3f}"),
}
_SOURCES = {  # per-recording column -> (stage row, metric, scale)
    "MPJPE_S1_mm": ("Stage 1", "MPJPE_m", 1e3), "MPJPE_S2_mm": ("S2", "MPJPE_m", 1e3), "MPJPE_S3_mm": ("S3", "MPJPE_m", 1e3),
    "occl_S2_mm": ("S2", "MPJPE_occluded_m", 1e3), "occl_S3_mm": ("S3", "MPJPE_occluded_m", 1e3),
    "PSKL_J_PA_S1": ("Stage 1", "PSKL_J_PA", 1.0), "PSKL_J_PA_S3": ("S3", "PSKL_J_PA", 1.0),
    "skating_S1": ("Stage 1", "skating_ratio", 1.0), "skating_S3": ("S3", "skating_ratio", 1.0),
    "skating_gt": ("gt", "skating_ratio", 1.0),
    "foot_skating_S1": ("Stage 1", "foot_skating_ratio", 1.0), "foot_skating_S3": ("S3", "foot_skating_ratio", 1.0),
    "foot_skating_gt": ("gt", "foot_skating_ratio", 1.0),
    "facing_wrong_S1": ("Stage 1", "facing_wrong_frames", 1.0), "facing_wrong_S3": ("S3", "facing_wrong_frames", 1.0),
    "ankles_crossed_S3": ("S3", "ankles_crossed_ratio", 1.0), "ankles_crossed_gt": ("gt", "ankles_crossed_ratio", 1.0),
}  # fmt: skip
STATISTICS = ("mean", "median", "std", "min", "max")
#: the issue's targets on the test suite: (name, description)
TARGETS: tuple[tuple[str, str], ...] = (
    ("occluded_gain", "S3 occluded-joint MPJPE >= 20 % below S2 (gain of the set means)"),
    ("pskl_ratio", "PSKL-J(P,A) S3 <= 1/3 of Stage 1 (set-level PSKL)"),
    ("skating", "skating S3 <= 0.10 (LEMO's rule, mean over recordings)"),
    ("foot_skating", "skating/foot S3 <= 0.10 (per-foot rule, mean over recordings)"),
    ("mpjpe", "S3 MPJPE <= Stage 1 MPJPE (means)"),
    ("facing", "0 frames facing > 60 deg wrong at S3 (sum over recordings)"),
)


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) and x is not None else float("nan")


def recording_row(name: str, rows: dict[str, dict], info: dict | None = None) -> dict:
    """The per-recording summary of one recording's stage rows (``rows[stage][metric]``)."""
    out: dict = {"recording": name}
    if info:
        out["category"] = info.get("category")
        out["occlusion"] = (info.get("occlusion_achieved") or {}).get("level", info.get("occlusion_requested"))
        out["source_clip"] = info.get("source_clip")
    out["frames"] = _num(rows.get("S3", rows.get("Stage 1", {})).get("frames"))
    for key, (stage, metric, scale) in _SOURCES.items():
        out[key] = _num(rows.get(stage, {}).get(metric)) * scale
    s2, s3 = out["occl_S2_mm"], out["occl_S3_mm"]
    out["occl_gain_pct"] = 100.0 * (1.0 - s3 / s2) if np.isfinite(s2) and np.isfinite(s3) and s2 > 0 else float("nan")
    p1, p3 = out["PSKL_J_PA_S1"], out["PSKL_J_PA_S3"]
    out["PSKL_ratio_S3_S1"] = p3 / p1 if np.isfinite(p1) and np.isfinite(p3) and p1 > 0 else float("nan")
    return out


def summary_rows(rec_rows: list[dict]) -> list[dict]:
    """Mean, median, std (population), min and max over recordings of every column (NaN ignored)."""
    out = []
    for stat in STATISTICS:
        row: dict = {"recording": stat}
        for key in REC_COLUMNS:
            vals = np.array([_num(r.get(key)) for r in rec_rows], dtype=float)
            vals = vals[np.isfinite(vals)]
            row[key] = float(getattr(np, stat)(vals)) if vals.size else float("nan")
        out.append(row)
    return out


def target_rows(rec_rows: list[dict], set_pskl_j_pa: dict[str, float] | None = None) -> list[dict]:
    """The :data:`TARGETS` judged on the set (``measured``, ``passed``) and per recording
    (``recordings_passing`` of ``recordings_judged``). ``set_pskl_j_pa``: set-level PSKL-J(P,A)
    by stage row (``{"Stage 1": .., "S3": ..}``); without it the mean of per-recording ratios."""

    def col(key):
        v = np.array([_num(r.get(key)) for r in rec_rows], dtype=float)
        return v

    def mean(key):
        v = col(key)
        return float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")

    def count(mask_ok, defined):
        return int(np.sum(mask_ok & defined)), int(np.sum(defined))

    out = []
    occl2, occl3 = mean("occl_S2_mm"), mean("occl_S3_mm")
    gain = col("occl_gain_pct")
    for name, text in TARGETS:
        if name == "occluded_gain":
            measured = 100.0 * (1.0 - occl3 / occl2) if occl2 > 0 else float("nan")
            ok = measured >= 20.0
            n_ok, n = count(gain >= 20.0, np.isfinite(gain))
            shown = f"{measured:.1f} % ({occl2:.1f} -> {occl3:.1f} mm)"
        elif name == "pskl_ratio":
            if set_pskl_j_pa and set_pskl_j_pa.get("Stage 1"):
                measured = set_pskl_j_pa["S3"] / set_pskl_j_pa["Stage 1"]
                shown = f"{measured:.3f} ({set_pskl_j_pa['Stage 1']:.3f} -> {set_pskl_j_pa['S3']:.3f}, set level)"
            else:
                measured = mean("PSKL_ratio_S3_S1")
                shown = f"{measured:.3f} (mean of per-recording ratios)"
            ok = measured <= 1.0 / 3.0
            r = col("PSKL_ratio_S3_S1")
            n_ok, n = count(r <= 1.0 / 3.0, np.isfinite(r))
        elif name in ("skating", "foot_skating"):
            key = "skating_S3" if name == "skating" else "foot_skating_S3"
            measured = mean(key)
            ok = measured <= 0.10
            v = col(key)
            n_ok, n = count(v <= 0.10, np.isfinite(v))
            shown = f"{measured:.3f}"
        elif name == "mpjpe":
            m1, m3 = mean("MPJPE_S1_mm"), mean("MPJPE_S3_mm")
            measured = m3 - m1
            ok = m3 <= m1
            a, b = col("MPJPE_S1_mm"), col("MPJPE_S3_mm")
            n_ok, n = count(b <= a, np.isfinite(a) & np.isfinite(b))
            shown = f"{m1:.1f} -> {m3:.1f} mm"
        elif name == "facing":
            v = col("facing_wrong_S3")
            measured = float(np.nansum(v))
            ok = measured == 0
            n_ok, n = count(v == 0, np.isfinite(v))
            shown = f"{measured:.0f} frames"
        else:  # pragma: no cover - TARGETS and this function go together
            raise ValueError(name)
        out.append({"target": name, "description": text, "measured": float(measured), "shown": shown,
                    "passed": bool(ok) if np.isfinite(measured) else False, "recordings_passing": n_ok, "recordings_judged": n})  # fmt: skip
    return out


def _cell(v, fmt: str) -> str:
    if isinstance(v, str):
        return v
    if v is None or not np.isfinite(_num(v)):
        return "-"
    return fmt.format(float(v))


def recording_tables(rec_rows: list[dict], summaries: list[dict], targets: list[dict]) -> str:
    """Markdown: per-recording rows, then the statistics rows; then the targets table."""
    keys = list(REC_COLUMNS)
    head = "| recording | category | occlusion | frames | " + " | ".join(REC_COLUMNS[k][0] for k in keys) + " |"
    lines = [head, "|" + "---|" * (len(keys) + 4)]
    for r in rec_rows + summaries:
        lines.append(f"| {r['recording']} | {r.get('category') or ''} | {r.get('occlusion') or ''} | {_cell(r.get('frames'), '{:.0f}')} | "
                     + " | ".join(_cell(r.get(k), REC_COLUMNS[k][1]) for k in keys) + " |")  # fmt: skip
    lines += ["", "| target | measured | pass | recordings passing |", "|---|---|---|---|"]
    for t in targets:
        lines.append(f"| {t['description']} | {t['shown']} | {'PASS' if t['passed'] else 'FAIL'} | {t['recordings_passing']}/{t['recordings_judged']} |")
    return "\n".join(lines)


def render(result: dict) -> str:
    """The whole ``bench_fit.md`` of a ``bench_fit.json`` dict."""
    from lemo_phys.fit.evaluate import markdown_table

    suite = result.get("suite") or {}
    title = f"# bench_fit: {suite.get('name', 'suite')} suite ({', '.join(suite.get('splits', [])) or 'splits unknown'} split), {result.get('machine', '')}"
    return (f"{title}\n\nSuite: `{suite.get('root', '')}`; {len(result['recording_rows'])} recordings; {result.get('date', '')}.\n\n"
            f"## Per recording (mean, median, std, min, max over recordings below)\n\n"
            f"{recording_tables(result['recording_rows'], result['summary_rows'], result['targets'])}\n\n"
            f"## Stages, mean over recordings (PSKL set-level)\n\n{markdown_table(result['mean'])}\n")  # fmt: skip


def tables(per_rec: dict[str, dict[str, dict]], mean_rows: list[dict], suite_info: dict[str, dict]) -> dict:
    """The per-recording, statistics and target rows of a benchmark result."""
    rec_rows = [recording_row(name, rows, suite_info.get(name)) for name, rows in per_rec.items()]
    set_pskl = {r["name"]: r["PSKL_J_PA"] for r in mean_rows if "PSKL_J_PA" in r}
    return {"recording_rows": rec_rows, "summary_rows": summary_rows(rec_rows), "targets": target_rows(rec_rows, set_pskl)}


def set_level_pskl(features: list[tuple[np.ndarray, np.ndarray]], reference, row: dict) -> dict[str, float]:
    """Set-level PSKL-J / PSKL-M of one table row over all recordings (see the module doc); the
    row's per-recording means move to ``PSKL_*_recmean``."""
    from lemo_phys.fit.metrics import pskl

    out = {f"{k}_recmean": row[k] for k in ("PSKL_J_PA", "PSKL_J_AP", "PSKL_M_PA", "PSKL_M_AP") if k in row}
    if features:
        out["PSKL_J_PA"], out["PSKL_J_AP"] = pskl([j for j, _ in features], reference.joints, reference.config)
        out["PSKL_M_PA"], out["PSKL_M_AP"] = pskl([m for _, m in features], reference.markers, reference.config)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, help="suite root (lemo-phys synth-suite --out)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fits", type=Path, default=None, help="fit LEMO's stages into FITS/<rec>/ (default OUT/<rec>/ours/)")
    ap.add_argument("--stage1-from", type=Path, default=None,
                    help="a bench_fit.py output: LEMO's stages start from its REC/ours/stage1.npz (flip repair and Stages 2-3 rerun; "
                         "the same fits as scripts/sweep_stage3.py --from-stage1, which this then only evaluates)")
    ap.add_argument("--tables-from", type=Path, default=None, help="a bench_fit.json: rewrite its tables into OUT, fit nothing")
    ap.add_argument("--recordings", default=None, help="comma-separated names (default: all)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-variants", action="store_true", help="only LEMO's stages")
    ap.add_argument("--no-stage3", action="store_true", help="skip Stage 3 (e.g. without infiller weights)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)

    from lemo_phys.body import load_body_model
    from lemo_phys.fit.evaluate import EvalConfig, evaluate_fit, markdown_table
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.io.prox import scene_from_recording
    from lemo_phys.fit.metrics import PSKLReference
    from lemo_phys.utils.atomic import write_json, write_text

    if args.tables_from is not None:
        import json

        result = json.loads(args.tables_from.read_text())
        result.update(tables(result["per_recording"], result["mean"], result.get("suite_recordings", {})))
        write_json(args.out / "bench_fit.json", result)
        write_text(args.out / "bench_fit.md", render(result))
        print(render(result))
        return
    if args.suite is None:
        raise SystemExit("--suite is needed (or --tables-from)")
    import json

    suite_file = args.suite / "suite.json"
    suite_json = json.loads(suite_file.read_text()) if suite_file.is_file() else {}
    suite_info = {r["name"]: r for r in suite_json.get("recordings", [])}
    recs = sorted(p for p in (args.suite / "recordings").iterdir() if (p / "gt.npz").is_file())
    if args.recordings:
        wanted = set(args.recordings.split(","))
        recs = [r for r in recs if r.name in wanted]
    if not recs:
        raise SystemExit(f"no recordings with gt.npz under {args.suite / 'recordings'}")
    model = load_body_model("anny")
    reference = PSKLReference.load()
    per_rec: dict[str, dict[str, dict]] = {}
    features: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}  # row -> per recording (joints, markers)
    for rec in recs:
        scene_path = args.suite / "scenes" / f"{scene_from_recording(rec.name)}.ply"
        sdf = load_scene_field(scene_path)
        base = args.out / rec.name
        rows: dict[str, dict] = {}
        files: dict[str, Path] = {"gt": rec / "gt.npz"}
        ours = args.fits / rec.name if args.fits is not None else base / "ours"
        stages = (1, 2) if args.no_stage3 else (1, 2, 3)
        start = args.stage1_from / rec.name / "ours" / "stage1.npz" if args.stage1_from is not None else None
        fit_recording(rec, ours, scene_path, config=FitConfig(stages=stages), model=model, scene_field=sdf, stage1_from=start)
        ev = evaluate_fit(ours, rec, sdf, model, EvalConfig(files=tuple(f"stage{s}.npz" for s in stages)))
        rows["Stage 1"], rows["S2"] = ev["stages"]["stage1"], ev["stages"]["stage2"]
        if "stage3" in ev["stages"]:
            rows["S3"] = ev["stages"]["stage3"]
        rows["gt"] = ev["stages"]["gt"]
        files.update({"Stage 1": ours / "stage1.npz", "S2": ours / "stage2.npz", "S3": ours / "stage3.npz"})
        if not args.no_variants:
            for row, (smooth, friction) in VARIANTS.items():
                d = base / row.lower().replace("-", "_")
                d.mkdir(parents=True, exist_ok=True)
                if not (d / "stage1.npz").is_file():
                    shutil.copy2(ours / "stage1.npz", d / "stage1.npz")
                fit_recording(rec, d, scene_path, config=FitConfig(stages=(1, 2), smooth=smooth, friction=friction), model=model, scene_field=sdf)
                rows[row] = evaluate_fit(d, rec, sdf, model, EvalConfig(files=("stage2.npz",), include_gt=False))["stages"]["stage2"]
                files[row] = d / "stage2.npz"
        per_rec[rec.name] = rows
        for row, path in files.items():
            if row in rows:
                with np.load(path) as z:
                    features.setdefault(row, []).append((z["joints"].astype(np.float64), z["markers"].astype(np.float64)))
        print(f"\n## {rec.name}\n" + markdown_table([{"name": k, **rows[k]} for k in ROW_ORDER if k in rows]), flush=True)
    # mean over recordings
    mean_rows = []
    for name in ROW_ORDER:
        present = [per_rec[r][name] for r in per_rec if name in per_rec[r]]
        if not present:
            continue
        keys = sorted({k for p in present for k, v in p.items() if isinstance(v, (int, float))})
        row = {"name": name, **{k: float(np.nanmean([p.get(k, np.nan) for p in present])) for k in keys}}
        row.update(set_level_pskl(features.get(name, []), reference, row))
        mean_rows.append(row)
    machine = f"{platform.machine()} {platform.processor() or ''} {torch.get_num_threads()} torch thread(s), {len(recs)} recording(s)"
    result = {
        "machine": machine, "date": time.strftime("%Y-%m-%d %H:%M"),
        "suite": {"root": str(args.suite), "name": suite_json.get("suite", "default"), "splits": suite_json.get("splits", []),
                  "version": suite_json.get("version"), "skipped": suite_json.get("skipped", [])},
        "suite_recordings": {k: {f: v.get(f) for f in ("category", "occlusion_achieved", "occlusion_requested", "source_clip")}
                             for k, v in suite_info.items() if k in per_rec},
        "recordings": list(per_rec), "per_recording": per_rec, "mean": mean_rows,
    }  # fmt: skip
    result.update(tables(per_rec, mean_rows, result["suite_recordings"]))
    write_json(args.out / "bench_fit.json", result)
    write_text(args.out / "bench_fit.md", render(result))
    print("\n" + render(result))


if __name__ == "__main__":
    main()
