#!/usr/bin/env python
"""Why the infiller's hidden legs are worse inside the fit than in its offline score (issue 20, fifth round).

No fit is run. Two parts, each printing a markdown table of mean errors (mm):

``--suite SUITE --fits DIR``: per recording with hidden markers, per Stage-3 window (100 frames, stride 70), Stage 2's
and Stage 3's markers and the infiller fed ground-truth or Stage 2's markers (``DIR/REC[/ours]/stage2.npz``) under the fit's mask (Stage 3's
depth test, ``stage3.npz``'s ``marker_occluded``, after the window rule) or the learning curve's mask, scored on the
entries both the ground truth and the fit hide (E) or on a mask's own entries; then the steps from the offline
score's setting to the fit's.

``--clips INGEST --split SPLIT``: the same steps on clean ingested clips (``priors.evaluate.eval_windows``), per
source, ground-truth input.

    python scripts/infill_gap.py --suite /tmp/suites/tuning --fits FITS_DIR
    python scripts/infill_gap.py --clips INGEST --split val
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

FOOT_PARTS = ("HEE", "TOE", "MT1", "MT5", "RSTBEEF")


def marker_groups() -> dict[str, np.ndarray]:
    """``(67,)`` bool masks of SSM2_67: ``legs`` (the learning curve's hidden shank and foot markers of both legs),
    ``rstbeef`` (the foot marker those masks leave visible), ``feet`` (the 10 foot markers), ``lower`` (the
    Table-3 lower-body markers)."""
    from lemo_phys.body.markers import SSM2_67
    from lemo_phys.priors.infill import LEG_MARKERS, LOWER_BODY_MARKERS

    names = np.array(SSM2_67)
    return {"legs": np.isin(np.arange(len(names)), np.concatenate([LEG_MARKERS["L"], LEG_MARKERS["R"]])),
            "rstbeef": np.isin(names, ["LRSTBEEF", "RRSTBEEF"]),
            "feet": np.array([n[0] in "LR" and n[1:] in FOOT_PARTS for n in names]),
            "lower": np.isin(names, LOWER_BODY_MARKERS)}


def _err_mm(pred: np.ndarray, truth: np.ndarray, entries: np.ndarray) -> np.ndarray:
    return 1000.0 * np.linalg.norm(np.asarray(pred) - truth, axis=-1)[entries]


def window_conditions(infiller, gt: np.ndarray, s2: np.ndarray, unobserved: np.ndarray, gt_hidden: np.ndarray,
                      s3: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-entry errors (mm) of one window: ``gt``, ``s2`` ``(T, 67, 3)`` world metres (truth, Stage 2),
    ``unobserved`` ``(T, 67)`` the fit's mask after the window rule, ``gt_hidden`` the truth's occlusion;
    ``s3`` (optional, the same layout): Stage 3's markers, scored on E last.
    ``infiller.infill(markers, visible, finetune_steps=0).markers`` is the prediction."""
    g = marker_groups()
    e_fit = unobserved & gt_hidden
    legs_lc = np.broadcast_to(g["legs"], gt.shape[:2]).copy()
    legs_beef = np.broadcast_to(g["legs"] | g["rstbeef"], gt.shape[:2]).copy()
    feet = np.broadcast_to(g["feet"], gt.shape[:2])

    def run(markers, hidden):
        return infiller.infill(markers, ~hidden, finetune_steps=0).markers

    p_lc, p_beef = run(gt, legs_lc), run(gt, legs_beef)
    p_fit_gt, p_fit_s2 = run(gt, unobserved), run(s2, unobserved)
    extra = {} if s3 is None else {"Stage 3 on E": _err_mm(s3, gt, e_fit)}
    return {
        "Stage 2 on E": _err_mm(s2, gt, e_fit),
        "LC mask, its entries": _err_mm(p_lc, gt, legs_lc),
        "+ RSTBEEF hidden": _err_mm(p_beef, gt, legs_beef),
        "+ scored on the feet": _err_mm(p_beef, gt, legs_beef & feet),
        "+ scored on E": _err_mm(p_beef, gt, e_fit),
        "fit mask, GT input, on E": _err_mm(p_fit_gt, gt, e_fit),
        "fit mask, S2 input, on E (the fit)": _err_mm(p_fit_s2, gt, e_fit),
    } | extra


def clip_conditions(infiller, gt: np.ndarray) -> dict[str, float]:
    """Mean errors (mm) on one clean clip window ``gt (T >= 100, 67, 3)``: the offline score's setting on T and on
    100 frames, then one change at a time (see the module doc)."""
    g = marker_groups()
    t, g100 = len(gt), gt[:100]

    def run(markers, hidden, scored=None):
        p = infiller.infill(markers, ~hidden, finetune_steps=0).markers
        return float(_err_mm(p, markers, hidden & (hidden if scored is None else scored)).mean())

    full = lambda cols, n: np.broadcast_to(cols, (n, cols.size)).copy()  # noqa: E731
    out = {"LC score (legs hidden, all frames)": run(gt, full(g["legs"], t)),
           "same, 100 frames": run(g100, full(g["legs"], 100)),
           "+ RSTBEEF hidden": run(g100, full(g["legs"] | g["rstbeef"], 100)),
           "+ scored on the feet": run(g100, full(g["legs"] | g["rstbeef"], 100), full(g["feet"], 100)),
           "only the feet hidden (ankles, shins seen)": run(g100, full(g["feet"], 100))}
    end, mid = np.zeros((100, g["feet"].size), bool), np.zeros((100, g["feet"].size), bool)
    end[70:, g["feet"]] = True
    mid[35:65, g["feet"]] = True
    out["feet hidden in frames 70-99 (per frame)"] = run(g100, end)
    out["feet hidden in frames 35-64 (per frame)"] = run(g100, mid)
    out["frames 70-99 after the window rule, scored there"] = run(g100, end | (end.mean(0, keepdims=True) > 0.1), end)
    return out


def _table(rows: dict[str, dict[str, float]]) -> str:
    cols = list(next(iter(rows.values())))
    lines = ["| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    lines += [f"| {name} | " + " | ".join(f"{v[c]:.0f}" for c in cols) + " |" for name, v in rows.items()]
    return "\n".join(lines)


def suite_part(suite: Path, fits: Path, infiller) -> str:
    from lemo_phys.body.markers import SSM2_67, SSM2_81
    from lemo_phys.fit.stage3 import window_unobserved
    from lemo_phys.fit.windows import make_windows

    idx = [SSM2_81.index(n) for n in SSM2_67]
    rows = {}
    for s3 in sorted(list(fits.glob("*/stage3.npz")) + list(fits.glob("*/ours/stage3.npz"))):
        name = s3.parent.parent.name if s3.parent.name == "ours" else s3.parent.name
        g = np.load(suite / "recordings" / name / "gt.npz")
        gt, gt_hidden = g["markers"][:, idx].astype(np.float32), g["marker_occluded"][:, idx]
        s2 = np.load(s3.parent / "stage2.npz")["markers"][:, idx].astype(np.float32)
        s3_markers = np.load(s3)["markers"][:, idx].astype(np.float32)
        occ = np.load(s3)["marker_occluded"][:, idx]
        if not (gt_hidden & occ).any():
            continue
        acc: dict[str, list] = {}
        for w in make_windows(len(gt)):
            sl = slice(w.start, w.stop)
            for k, v in window_conditions(infiller, gt[sl], s2[sl], window_unobserved(occ[sl], 0.1), gt_hidden[sl], s3_markers[sl]).items():
                acc.setdefault(k, []).append(v)
        rows[name] = {k: float(np.concatenate(v).mean()) if sum(map(len, v)) else float("nan") for k, v in acc.items()}
    return _table(rows)


def clips_part(clips: Path, split: str, infiller) -> str:
    from lemo_phys.io.amass import read_amass
    from lemo_phys.priors.evaluate import eval_windows
    from lemo_phys.priors.infill import IDX_67_IN_81

    acc: dict[str, dict[str, list]] = {}
    for w in eval_windows(clips, split, per_source=12):
        gt = read_amass(w["file"]).markers[w["start"] : w["start"] + w["frames"]][:, IDX_67_IN_81].astype(np.float32)
        if len(gt) < 100:
            continue
        for k, v in clip_conditions(infiller, gt).items():
            acc.setdefault(f"{w['source']} ({split})", {}).setdefault(k, []).append(v)
    rows = {f"{src}, {len(next(iter(r.values())))} windows": {k: float(np.mean(v)) for k, v in r.items()} for src, r in acc.items()}
    return _table(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, help="suite with recordings/REC/gt.npz")
    ap.add_argument("--fits", type=Path, help="REC[/ours]/stage2.npz and stage3.npz of that suite")
    ap.add_argument("--clips", type=Path, help="ingest folder (manifest) for the clean-clip part")
    ap.add_argument("--split", default="val")
    ap.add_argument("--infiller", type=Path, default=None, help="weights (default: the shipped infiller)")
    args = ap.parse_args(argv)
    if (args.suite is None) != (args.fits is None) or (args.suite is None and args.clips is None):
        ap.error("give --suite with --fits, and/or --clips")
    import torch

    from lemo_phys.priors.infill import MotionInfiller

    torch.set_num_threads(1)
    infiller = MotionInfiller.load(args.infiller)
    if args.suite is not None:
        print(suite_part(args.suite, args.fits, infiller), flush=True)
    if args.clips is not None:
        print(clips_part(args.clips, args.split, infiller))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
