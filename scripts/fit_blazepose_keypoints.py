"""Derive (and check) the BlazePose keypoint model of the Anny body: where on the mesh each
BODY_25 point that ``lemo-phys prepare`` writes from BlazePose lies.

BlazePose's landmarks are not OpenPose's joints: its shoulders sit high on the shoulders, its
hips, ears and feet at other anatomical points than the body model's BODY_25 points (canonical
joints and single vertices, ``lemo_phys/io/body25.py``). Given recordings with ground truth
(``gt.npz``: the body's parameters and camera) and their keypoints as ``prepare`` detected them,
this script

1. measures, per BODY_25 keypoint, the 2D error of BlazePose against the projection of the body
   model's own BODY_25 point (median px, and the mean offset in the image split into along /
   across the body's up direction), and
2. fits each keypoint's point as a convex combination of mesh vertices (non-negative weights
   summing to one, :func:`fit_regressor`) to the detections of the *tuning* recordings: weighted
   non-negative least squares on the linearised reprojection error, Huber-reweighted twice,
   candidates the vertices within ``--radius-m`` of the body model's point, weights under 2 %
   dropped and the rest renormalised;
3. reports the same 2D error for the regressed points on the tuning and the *test* recordings.

With ``--write`` the regressor is written to ``lemo_phys/data/body/anny_blazepose_body25.json``.
Usage::

    python scripts/fit_blazepose_keypoints.py --tuning SRC:PREP ... --test SRC:PREP ... [--write]

``SRC`` is a PROX root holding ``recordings/REC/gt.npz`` and ``PREP`` the root ``prepare`` wrote
for it (``scripts/bench_prepare.py --keep DIR`` leaves it at ``DIR/out_REC``); each pair is given
as ``SRC_ROOT:REC:PREP_ROOT``.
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

#: BODY_25 keypoints that BlazePose gives directly (MidHip and Neck follow from them)
DIRECT = ("Nose", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "RHip", "RKnee", "RAnkle", "LHip",
          "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LHeel", "RBigToe", "RHeel")  # fmt: skip


def load_case(spec: str, model):
    """Posed vertices, camera and detected / true keypoints of one recording."""
    import torch

    from lemo_phys.body.model import pose_motion
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params
    from lemo_phys.io.prox import ProxRecording
    from lemo_phys.io.camera import PosedCamera

    src, rec, prep = spec.split(":")
    gt = np.load(Path(src) / "recordings" / rec / "gt.npz")
    params = motion_params(read_amass(Path(src) / "recordings" / rec / "gt.npz"), model)
    with torch.no_grad():
        verts = pose_motion(model, params, all_vertices=True, dtype=np.float32)[1]
    orig = ProxRecording.open(Path(src), rec)
    det = ProxRecording.open(Path(prep), rec)
    camera = PosedCamera(orig.calibration.color, np.asarray(gt["T_world_camera"], np.float64))
    detected = np.stack([det.read_keypoints(i).body for i in range(det.num_frames)])
    visible = gt["keypoint_in_view"] & ~gt["keypoint_occluded"] & (gt["person_pixels"] > 0)[:, None]
    return {"name": rec, "verts": verts, "camera": camera, "detected": detected, "visible": visible,
            "gt_uv": gt["keypoints_gt"], "gt_points": gt["keypoint_points"], "joints": gt["joints"]}


def _rows(case: dict, k: int, cand: np.ndarray):
    """Linearised reprojection rows: for frames where keypoint ``k`` is visible and detected,
    ``A (2n, C)`` and ``b (2n,)`` with ``A w - b`` ~ pixel residual of ``sum_i w_i v_i``."""
    cam = case["camera"]
    ok = case["visible"][:, k] & (case["detected"][:, k, 2] > 0.1)
    if not ok.any():
        return np.zeros((0, len(cand))), np.zeros(0), ok
    v = case["verts"][ok][:, cand].astype(np.float64)  # (n, C, 3) world
    pc = cam.to_camera(v)  # (n, C, 3) colour camera
    K = cam.intrinsics.K
    z_ref = cam.to_camera(case["gt_points"][ok, k])[:, 2]  # depth of the body model's point
    uv = case["detected"][ok, k, :2]
    # u z - fx x - cx z = 0 (divided by the reference depth: ~ pixels); sum w = 1 folds cx in
    Au = (K[0, 0] * pc[..., 0] + K[0, 2] * pc[..., 2] - uv[:, :1] * pc[..., 2]) / z_ref[:, None]
    Av = (K[1, 1] * pc[..., 1] + K[1, 2] * pc[..., 2] - uv[:, 1:] * pc[..., 2]) / z_ref[:, None]
    return np.concatenate([Au, Av]), np.zeros(2 * int(ok.sum())), ok


def fit_regressor(cases: list[dict], k: int, cand: np.ndarray, huber_px: float = 10.0, min_weight: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids and convex weights of keypoint ``k`` fitted to the cases' detections."""
    from scipy.optimize import nnls

    A = np.concatenate([_rows(c, k, cand)[0] for c in cases])
    b = np.zeros(len(A))
    w_row = np.ones(len(A))
    sum_row = 1e3 * np.ones((1, len(cand)))
    for _ in range(3):
        x, _ = nnls(np.vstack([A * w_row[:, None], sum_row]), np.concatenate([b * w_row, [1e3]]), maxiter=50 * len(cand))
        r = np.abs(A @ x - b)
        w_row = np.sqrt(np.where(r <= huber_px, 1.0, huber_px / np.maximum(r, 1e-9)))
    keep = x >= min_weight
    return cand[keep], x[keep] / x[keep].sum()


def point_errors(case: dict, k: int, point_fn) -> np.ndarray:
    """2D errors (px) of the detections of keypoint ``k`` against ``point_fn(case) (T, 3)``."""
    ok = case["visible"][:, k] & (case["detected"][:, k, 2] > 0.1)
    uv = case["camera"].project(point_fn(case)[ok])
    return np.linalg.norm(uv - case["detected"][ok, k, :2], axis=-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tuning", nargs="+", required=True, metavar="SRC_ROOT:REC:PREP_ROOT")
    ap.add_argument("--test", nargs="*", default=[], metavar="SRC_ROOT:REC:PREP_ROOT")
    ap.add_argument("--radius-m", type=float, default=0.12, help="candidate vertices within this of the body model's point")
    ap.add_argument("--write", action="store_true", help="write lemo_phys/data/body/anny_blazepose_body25.json")
    ap.add_argument("--json", type=Path, help="the per-keypoint table as JSON")
    args = ap.parse_args()

    from lemo_phys.body import load_body_model

    model = load_body_model("anny")
    tuning = [load_case(s, model) for s in args.tuning]
    test = [load_case(s, model) for s in args.test]
    table, regressor = [], {}
    for name in DIRECT:
        k = BODY25_NAMES.index(name)
        # candidates: vertices near the body model's point in the first tuning frame that shows it
        c0 = tuning[0]
        dist = np.linalg.norm(c0["verts"][0] - c0["gt_points"][0, k], axis=-1)
        cand = np.flatnonzero(dist < args.radius_m)
        ids, w = fit_regressor(tuning, k, cand)
        regressor[name] = {"vertices": [int(i) for i in ids], "weights": [round(float(x), 4) for x in w / w.sum()]}
        wq = np.array(regressor[name]["weights"])
        wq = wq / wq.sum()

        def regressed(c, ids=ids, wq=wq):
            return np.einsum("tvd,v->td", c["verts"][:, ids].astype(np.float64), wq)

        def own(c, k=k):
            return c["gt_points"][:, k]

        row = {"keypoint": name, "vertices": len(ids)}
        for label, cases in (("tuning", tuning), ("test", test)):
            if not cases:
                continue
            e_own = np.concatenate([point_errors(c, k, own) for c in cases])
            e_reg = np.concatenate([point_errors(c, k, regressed) for c in cases])
            row[f"{label}_own_px"] = float(np.median(e_own)) if len(e_own) else float("nan")
            row[f"{label}_regressed_px"] = float(np.median(e_reg)) if len(e_reg) else float("nan")
        # the offset of the regressed point from the body model's point, 3D, median over tuning frames
        row["offset_mm"] = float(np.median(np.linalg.norm(regressed(c0) - own(c0), axis=-1)) * 1000)
        table.append(row)
        print(json.dumps(row), flush=True)
    cols = [c for c in ("tuning_own_px", "tuning_regressed_px", "test_own_px", "test_regressed_px") if c in table[0]]
    print("\n| keypoint | vertices | 3D offset mm | " + " | ".join(cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for r in table:
        print(f"| {r['keypoint']} | {r['vertices']} | {r['offset_mm']:.0f} | " + " | ".join(f"{r[c]:.1f}" for c in cols) + " |")
    print("| **median** | | | " + " | ".join(f"{np.median([r[c] for r in table]):.1f}" for c in cols) + " |")
    if args.json:
        args.json.write_text(json.dumps(table, indent=2))
    if args.write:
        from lemo_phys.utils.atomic import write_text

        out = ROOT / "lemo_phys" / "data" / "body" / "anny_blazepose_body25.json"
        doc = {
            "about": "BODY_25 points as MediaPipe BlazePose (via lemo-phys prepare) places them, on the Anny mesh: "
                     "each a convex combination of vertices, fitted by scripts/fit_blazepose_keypoints.py to "
                     "BlazePose detections on synthetic renders of Anny (the tuning recordings listed).",
            "tuning_recordings": [s.split(":")[1] for s in args.tuning],
            "keypoints": regressor,
        }  # fmt: skip
        write_text(out, json.dumps(doc, indent=1) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
