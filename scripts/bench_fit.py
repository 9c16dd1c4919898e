#!/usr/bin/env python
"""Table-1-shaped benchmark of the three-stage fit on the synthetic suite.

    python scripts/bench_fit.py --suite SUITE_ROOT --out DIR [--recordings A,B] [--jobs 1]

``SUITE_ROOT`` is a ``lemo-phys synth-suite`` output (PROX layout with ``gt.npz``). Per
recording: LEMO's stages 1, 2, 3 (rows Stage 1, S2, S3), and Stage 1 followed by a
temporal stage with another smoothness term and no friction (rows DCT, L2-A, L2-V and
Ours-SP = Stage 1 + the learned smoothness prior only). Every fit is resumable, so a rerun
only evaluates. Metrics (``lemo_phys.fit.evaluate``) are averaged over recordings (mean of
per-recording values), except PSKL in the mean table: it is the set-level PSKL of the common
implementation (power summed over all recordings, then normalised; LEMO's Table 1 scores all
PROX sequences at once). The mean of per-recording PSKL is kept in the JSON as
``PSKL_*_recmean``. Seconds are per stage.

Writes ``DIR/bench_fit.json`` and ``DIR/bench_fit.md`` and prints the table.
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
    ap.add_argument("--suite", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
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
        ours = base / "ours"
        stages = (1, 2) if args.no_stage3 else (1, 2, 3)
        fit_recording(rec, ours, scene_path, config=FitConfig(stages=stages), model=model, scene_field=sdf)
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
    table = markdown_table(mean_rows)
    machine = f"{platform.machine()} {platform.processor() or ''} {torch.get_num_threads()} torch thread(s), {len(recs)} recording(s)"
    write_json(args.out / "bench_fit.json", {"machine": machine, "recordings": list(per_rec), "per_recording": per_rec, "mean": mean_rows, "date": time.strftime("%Y-%m-%d %H:%M")})
    write_text(args.out / "bench_fit.md", f"# bench_fit ({machine})\n\n{table}\n")
    print(f"\n## mean over {len(recs)} recordings, PSKL set-level ({machine})\n{table}")


if __name__ == "__main__":
    main()
