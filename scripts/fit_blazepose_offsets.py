"""Fit (and check) the landmark-definition offsets between BlazePose's BODY_25 keypoints and the
body model's BODY_25 joints (``lemo_phys/prepare/landmark_offsets.py``).

Given synthetic recordings with ground truth (``gt.npz``: the true 2D projections of the body
model's BODY_25 joints, which of them are visible) and the keypoints ``prepare`` detected for them
with the raw BlazePose mapping (``--set detector.landmark_offsets=false``, or a prepared root from
before the offsets existed), this script

1. fits the per-keypoint coefficients on the *tuning* recordings (Huber-reweighted least squares,
   visible keypoints detected with confidence > 0.1 whose basis keypoints are detected too);
2. prints, per keypoint, the bias (the norm of the median residual vector, px) and the median
   2D error (px) before and after the correction, on the tuning and on the *test* recordings.

With ``--write`` the table goes to ``lemo_phys/data/prepare/blazepose_body25_offsets.json``.
Usage::

    python scripts/fit_blazepose_offsets.py --tuning SRC_ROOT:REC:PREP_ROOT ... [--test ...] [--write] [--json J]

``PREP_ROOT`` is what ``scripts/bench_prepare.py --keep DIR`` leaves at ``DIR/out_REC``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lemo_phys.io.keypoints import BODY25_NAMES  # noqa: E402
from lemo_phys.prepare.landmark_offsets import SEGMENTS, LandmarkOffsets, basis_keypoints, fit_offsets  # noqa: E402

MIN_CONFIDENCE = 0.1


def load_case(spec: str) -> dict:
    """Detected and true BODY_25 keypoints of one recording and which to use."""
    from lemo_phys.io.prox import ProxRecording

    src, rec, prep = spec.split(":")
    gt = np.load(Path(src) / "recordings" / rec / "gt.npz")
    det = ProxRecording.open(Path(prep), rec)
    detected = np.stack([det.read_keypoints(i).body for i in range(det.num_frames)])
    visible = gt["keypoint_in_view"] & ~gt["keypoint_occluded"] & (gt["person_pixels"] > 0)[:, None]
    found = detected[..., 2] > MIN_CONFIDENCE
    valid = np.zeros_like(visible)
    for name in SEGMENTS:
        k = BODY25_NAMES.index(name)
        base = np.all([found[:, BODY25_NAMES.index(p)] for p in basis_keypoints(name)], axis=0)
        valid[:, k] = visible[:, k] & found[:, k] & base
    return {"name": rec, "raw": detected[..., :2], "true": np.asarray(gt["keypoints_gt"], np.float64)[..., :2],
            "valid": valid}  # fmt: skip


def stack(cases: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (np.concatenate([c["raw"] for c in cases]), np.concatenate([c["true"] for c in cases]),
            np.concatenate([c["valid"] for c in cases]))  # fmt: skip


def scores(table: LandmarkOffsets | None, raw: np.ndarray, true: np.ndarray, valid: np.ndarray) -> dict[str, tuple[float, float, int]]:
    """Per keypoint: bias (norm of the median residual vector, px), median error (px), frames."""
    xy = raw if table is None else table.apply(raw)
    out = {}
    for name in SEGMENTS:
        k = BODY25_NAMES.index(name)
        ok = valid[:, k]
        if not ok.any():
            out[name] = (float("nan"), float("nan"), 0)
            continue
        r = true[ok, k] - xy[ok, k]
        out[name] = (float(np.linalg.norm(np.median(r, axis=0))), float(np.median(np.linalg.norm(r, axis=1))), int(ok.sum()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tuning", nargs="+", required=True, metavar="SRC_ROOT:REC:PREP_ROOT")
    ap.add_argument("--test", nargs="*", default=[], metavar="SRC_ROOT:REC:PREP_ROOT")
    ap.add_argument("--huber-px", type=float, default=8.0)
    ap.add_argument("--basis", default="segment,lateral,forward", help="comma-separated basis vectors to fit")
    ap.add_argument("--no-symmetric", action="store_true", help="fit left and right keypoints separately")
    ap.add_argument("--cv", action="store_true", help="leave-one-tuning-recording-out: score each tuning recording with "
                    "the table fitted on the others (the 'tuning CV' columns)")
    ap.add_argument("--midhip-from-hips", action="store_true", help="MidHip's offset = the mean of the hips' (as its raw "
                    "point is the hips' midpoint) instead of its own fit")
    ap.add_argument("--select", action="store_true", help="(with --cv) keep the offset only of keypoints whose CV median "
                    "error drops; the others get none")
    ap.add_argument("--write", action="store_true", help="write lemo_phys/data/prepare/blazepose_body25_offsets.json")
    ap.add_argument("--json", type=Path, help="the per-keypoint table as JSON")
    args = ap.parse_args()

    tuning = [load_case(s) for s in args.tuning]
    test = [load_case(s) for s in args.test]
    about = ("Offsets from MediaPipe BlazePose's BODY_25 keypoints (lemo-phys prepare's raw mapping) to the Anny "
             "body model's BODY_25 joints, as coefficients of a body-relative basis (lemo_phys/prepare/landmark_offsets.py). "
             "Fitted by scripts/fit_blazepose_offsets.py (Huber-reweighted least squares, "
             f"huber {args.huber_px} px) on BlazePose detections on synthetic renders of Anny (this project's own "
             "tuning suite, lemo-phys synth-suite --suite tuning; the recordings listed); no third-party data.")  # fmt: skip
    opts = {"huber_px": args.huber_px, "use_basis": tuple(args.basis.split(",")), "symmetric": not args.no_symmetric}
    keep = np.ones(25, bool)

    def make_table(cases: list[dict]) -> tuple[LandmarkOffsets, dict]:
        t, st = fit_offsets(*stack(cases), about=about, **opts)
        c = t.coefficients.copy()
        if args.midhip_from_hips:
            c[BODY25_NAMES.index("MidHip")] = 0.5 * (c[BODY25_NAMES.index("RHip")] + c[BODY25_NAMES.index("LHip")])
        c[~keep] = 0.0
        return LandmarkOffsets(c, about), st

    def cv_result() -> tuple[dict, dict]:  # each tuning recording corrected by the table of the other ones, pooled
        held = [(c, make_table([o for o in tuning if o is not c])[0]) for c in tuning]
        raw = np.concatenate([c["raw"] for c, _ in held])
        corrected = np.concatenate([t.apply(c["raw"]) for c, t in held])
        true, valid = np.concatenate([c["true"] for c, _ in held]), np.concatenate([c["valid"] for c, _ in held])
        return scores(None, raw, true, valid), scores(None, corrected, true, valid)

    if args.cv and args.select:
        before, after = cv_result()
        for name in SEGMENTS:
            keep[BODY25_NAMES.index(name)] = after[name][1] < before[name][1]
        print("kept (CV median error drops):", [n for n in SEGMENTS if keep[BODY25_NAMES.index(n)]])
    table, fit_stats = make_table(tuning)
    rows = []
    sets = [("tuning", stack(tuning))] + ([("test", stack(test))] if test else [])
    result = {label: (scores(None, *data), scores(table, *data)) for label, data in sets}
    if args.cv:
        result["tuning CV"] = cv_result()
    for name in SEGMENTS:
        row = {"keypoint": name, **{b: round(float(v), 4) for b, v in zip(("segment", "lateral", "forward"), table.coefficients[BODY25_NAMES.index(name)])}}
        for label, (before, after) in result.items():
            row[f"{label}_bias_before_px"], row[f"{label}_err_before_px"], row[f"{label}_frames"] = before[name]
            row[f"{label}_bias_after_px"], row[f"{label}_err_after_px"], _ = after[name]
        rows.append(row)
    head = "| keypoint | c segment / lateral / forward |"
    for label in result:
        head += f" {label}: bias before -> after px | {label}: median err before -> after px | {label} frames |"
    print(head)
    print("|---|---|" + "---|---|---|" * len(result))
    for r in rows:
        line = f"| {r['keypoint']} | {r['segment']:+.3f} / {r['lateral']:+.3f} / {r['forward']:+.3f} |"
        for label in result:
            line += (f" {r[f'{label}_bias_before_px']:.1f} -> {r[f'{label}_bias_after_px']:.1f} |"
                     f" {r[f'{label}_err_before_px']:.1f} -> {r[f'{label}_err_after_px']:.1f} | {r[f'{label}_frames']} |")
        print(line)
    line = "| **median** | |"
    for label in result:
        line += (f" {np.nanmedian([r[f'{label}_bias_before_px'] for r in rows]):.1f} -> {np.nanmedian([r[f'{label}_bias_after_px'] for r in rows]):.1f} |"
                 f" {np.nanmedian([r[f'{label}_err_before_px'] for r in rows]):.1f} -> {np.nanmedian([r[f'{label}_err_after_px'] for r in rows]):.1f} | |")
    print(line)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.write:
        from lemo_phys.utils.atomic import write_text
        from lemo_phys.prepare.landmark_offsets import DEFAULT_OFFSETS_PATH

        extra = {"options": {**opts, "midhip_from_hips": args.midhip_from_hips, "selected_by_cv": args.select},
                 "tuning_recordings": [s.split(":")[1] for s in args.tuning],
                 "tuning_residuals_px": {n: {k: round(v, 2) for k, v in s.items()} for n, s in fit_stats.items()}}  # fmt: skip
        DEFAULT_OFFSETS_PATH.parent.mkdir(parents=True, exist_ok=True)
        write_text(DEFAULT_OFFSETS_PATH, table.to_json(extra))
        print(f"wrote {DEFAULT_OFFSETS_PATH}")


if __name__ == "__main__":
    main()
