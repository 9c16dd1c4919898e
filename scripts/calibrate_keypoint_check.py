"""Calibrate ``prepare``'s keypoints-against-depth check (:mod:`lemo_phys.prepare.keypoint_check`).

For every recording of a synthetic PROX root (with ``gt.npz``): BlazePose over its colour
frames as ``prepare`` runs it (video mode, the crop around the depth person when the whole
frame gives nobody), the depth person from the recording's true cam2world
(:class:`~lemo_phys.prepare.masks.PersonMasker`), and per frame the distance of each confident
keypoint to the depth person for

* the detections as they are (``clean``; also their median 2D error against the ground truth),
* the same keypoints shifted on purpose by 100-200 px in a random direction (``shifted``; the
  depth person re-chosen with the shifted keypoints, as ``prepare`` would), and shifted
  horizontally / vertically only,

written to ``OUT.npz``. ``--analyse A.npz [B.npz ...]`` prints, per radius and threshold, the
fraction of clean frames kept and of shifted frames flagged::

    python scripts/calibrate_keypoint_check.py collect /tmp/suites/tuning --out tuning_check.npz
    python scripts/calibrate_keypoint_check.py analyse tuning_check.npz [--radius 10 --min-support 0.65] [--occlusion]
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SHIFTS = ("clean", "shifted", "horizontal", "vertical")
MIN_CONF = 0.3
PIECE_GAPS_M = (0.3, 0.5, 1.0, float("inf"))
"""Depth gaps (m) between the depth person and another piece of it collected (``--pieces GAP``)."""


def _gap_key(gap_m: float) -> str:
    return "inf" if not np.isfinite(gap_m) else f"{gap_m:g}"


def _shift(kps_body: np.ndarray, kind: str, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    if kind == "clean":
        return kps_body
    r = rng.uniform(100.0, 200.0)
    angle = {"shifted": rng.uniform(0, 2 * np.pi), "horizontal": rng.choice([0.0, np.pi]),
             "vertical": rng.choice([0.5 * np.pi, 1.5 * np.pi])}[kind]
    out = kps_body.copy()
    out[:, :2] += r * np.array([np.cos(angle), np.sin(angle)])
    w, h = size
    outside = (out[:, 0] < 0) | (out[:, 0] > w - 1) | (out[:, 1] < 0) | (out[:, 1] > h - 1)
    out[outside, 2] = 0.0  # as the detector writes a keypoint outside the image
    return out


def collect(root: Path, out: Path, seed: int = 0) -> None:
    from lemo_phys.io.keypoints import Keypoints2D
    from lemo_phys.io.prox import ProxRecording
    from lemo_phys.prepare.capture import open_capture
    from lemo_phys.prepare.keypoint_check import (KeypointCheckConfig, keypoint_distances_px, occluded_off_person, outside_view,
                                                  person_depth_m)
    from lemo_phys.prepare.keypoints import BlazePoseDetector, input_reduction
    from lemo_phys.prepare.masks import PersonMasker
    from lemo_phys.scene import open_scene
    from lemo_phys.io.prox import scene_from_recording

    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {"recording": [], "frame": [], "median_err_px": [], "n_conf": []}
    margin_m = KeypointCheckConfig().occluder_margin_m
    for kind in SHIFTS:
        rows[f"dist_{kind}"] = []
        rows[f"occluded_{kind}"] = []
        rows[f"outside_{kind}"] = []
        for gap in PIECE_GAPS_M:
            rows[f"dist_pieces{_gap_key(gap)}_{kind}"] = []
            rows[f"occluded_pieces{_gap_key(gap)}_{kind}"] = []
            rows[f"outside_pieces{_gap_key(gap)}_{kind}"] = []
    recs = [d.name for d in sorted((root / "recordings").iterdir()) if (d / "gt.npz").is_file()]
    for rec in recs:
        cap = open_capture(root, rec=rec)
        orig = ProxRecording.open(root, rec)
        gt = np.load(root / "recordings" / rec / "gt.npz")
        visible = gt["keypoint_in_view"] & ~gt["keypoint_occluded"]
        scene = open_scene(root / "scenes" / f"{scene_from_recording(rec)}.ply")
        masker = PersonMasker(cap.calibration, orig.T_world_camera, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
        size = cap.calibration.color.size
        reduce = input_reduction(size, 960)
        kps = None
        n_rec = 0
        with BlazePoseDetector() as det:
            for i in range(cap.num_frames):
                depth = cap.read_depth(i)
                work = masker.candidates(depth)
                roi = masker.person_box(work, kps)
                detection = det.detect_frame(cap.read_color(i, reduce=reduce), size, roi)
                kps = detection.keypoints
                if kps is None or not (gt["person_pixels"][i] > 0):
                    continue
                body = kps.body
                rep = visible[i] & (body[:, 2] > 0.1)
                err = np.linalg.norm(body[:, :2] - gt["keypoints_gt"][i], axis=-1)[rep]
                rows["recording"].append(rec)
                rows["frame"].append(i)
                rows["median_err_px"].append(float(np.median(err)) if len(err) else np.nan)
                rows["n_conf"].append(int((body[:, 2] > MIN_CONF).sum()))
                z_color = masker.depth_in_color(depth)
                for kind in SHIFTS:
                    moved = _shift(body, kind, rng, size)
                    moved_kps = Keypoints2D(moved, kps.hands, kps.face)
                    conf = moved[:, 2] > MIN_CONF
                    person = masker.depth_person(work, moved_kps)
                    variants = [("", person)] + [(f"_pieces{_gap_key(g)}", masker.depth_person_pieces(work, moved_kps, z_color, g))
                                                 for g in PIECE_GAPS_M]
                    for tag, region in variants:
                        d = np.full(25, np.nan)
                        d[conf] = keypoint_distances_px(moved[conf, :2], region, masker.config.work_scale)
                        rows[f"dist{tag}_{kind}"].append(d)
                        occ = np.zeros(25, bool)  # off the person, something nearer than it in front (not judged)
                        occ[conf] = occluded_off_person(moved[conf, :2], d[conf] <= 10.0, region, z_color, masker.config.work_scale, margin_m)
                        rows[f"occluded{tag}_{kind}"].append(occ)
                        beside = np.zeros(25, bool)  # off the person, outside the depth camera's view at its depth (not judged)
                        z_p = person_depth_m(person, z_color)
                        if z_p is not None:
                            beside[conf] = (d[conf] > 10.0) & outside_view(moved[conf, :2], masker.depth_view(z_p), masker.config.work_scale)
                        rows[f"outside{tag}_{kind}"].append(beside)
                n_rec += 1
        print(f"{rec}: {n_rec} detected frames with a visible person", flush=True)
    np.savez(out, **{k: np.asarray(v) for k, v in rows.items()})


def support(dist: np.ndarray, radius_px: float, min_keypoints: int = 4, occluded: np.ndarray | None = None) -> np.ndarray:
    """Per frame: fraction of confident keypoints within ``radius_px``; NaN with too few
    (``occluded``: keypoints not judged, see ``occluded_off_person``; computed at 10 px)."""
    conf = ~np.isnan(dist)
    if occluded is not None:
        conf &= ~occluded
    n = conf.sum(axis=1)
    frac = np.where(conf, dist <= radius_px, False).sum(axis=1) / np.maximum(n, 1)
    return np.where(n >= min_keypoints, frac, np.nan)


def analyse(files: list[Path], radii: list[float], thresholds: list[float], occlusion: bool = False,
            pieces_gap_m: float | None = None, outside: bool = False) -> None:
    """With ``pieces_gap_m``: a frame passes when it passes against the depth person or against
    all its pieces within that depth gap (as ``prepare`` runs the check; needs ``occlusion``)."""
    for f in files:
        data = np.load(f)
        def unjudged(key: str) -> np.ndarray | None:  # key: "" or "_pieces<gap>", then "_<kind>"
            if not occlusion:
                return None
            u = data[f"occluded{key}"]
            return u | data[f"outside{key}"] if outside else u

        occ = lambda k: unjudged(f"_{k}")  # noqa: E731
        print(f"occluded keypoints {'not judged' if occlusion else 'judged'}"
              + ("; keypoints outside the depth camera's view not judged" if outside and occlusion else "")
              + ("" if pieces_gap_m is None else f"; the depth person's pieces within {pieces_gap_m:g} m judged too"))
        print(f"\n{f}: {len(data['frame'])} frames, {len(set(data['recording']))} recordings")
        bad = data["median_err_px"] > 50  # frames whose detection is wrong by the ground truth
        print(f"frames with a median 2D error over 50 px (the detection is wrong): {int(bad.sum())}")
        print("| radius px | min support | clean kept | clean frames with error <= 50 px kept | wrong (> 50 px) flagged "
              "| shifted 100-200 px flagged | horizontal flagged | vertical flagged |")
        print("|---|---|---|---|---|---|---|---|")
        for r in radii:
            s = {k: support(data[f"dist_{k}"], r, occluded=occ(k)) for k in SHIFTS}
            if pieces_gap_m is not None:
                g = _gap_key(pieces_gap_m)
                for k in SHIFTS:
                    sp = support(data[f"dist_pieces{g}_{k}"], r, occluded=unjudged(f"_pieces{g}_{k}"))
                    s[k] = np.where(np.isnan(s[k]) | np.isnan(sp), np.nan, np.fmax(s[k], sp))  # NaN: not judged, passes
            for t in thresholds:
                keep = lambda x: ~(x < t)  # noqa: E731  (NaN: not judged, kept)
                good = ~bad
                print(f"| {r:g} | {t:g} | {100 * keep(s['clean']).mean():.2f} % | {100 * keep(s['clean'][good]).mean():.2f} % "
                      f"| {100 * (~keep(s['clean'][bad])).mean() if bad.any() else float('nan'):.1f} % "
                      f"| {100 * (~keep(s['shifted'])).mean():.1f} % | {100 * (~keep(s['horizontal'])).mean():.1f} % "
                      f"| {100 * (~keep(s['vertical'])).mean():.1f} % |")
        for rec in sorted(set(data["recording"])):
            sel = data["recording"] == rec
            s = support(data["dist_clean"][sel], radii[0], occluded=None if occ("clean") is None else occ("clean")[sel])
            print(f"{rec}: clean support min {np.nanmin(s):.2f}, p1 {np.nanpercentile(s, 1):.2f}, median {np.nanmedian(s):.2f}; "
                  f"median 2D error {np.nanmedian(data['median_err_px'][sel]):.1f} px")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("root", type=Path)
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--seed", type=int, default=0)
    a = sub.add_parser("analyse")
    a.add_argument("files", type=Path, nargs="+")
    a.add_argument("--radius", type=float, nargs="+", default=[15.0, 30.0, 50.0])
    a.add_argument("--min-support", type=float, nargs="+", default=[0.3, 0.4, 0.5, 0.6, 0.7])
    a.add_argument("--occlusion", action="store_true", help="leave keypoints that may be hidden behind an occluder unjudged")
    a.add_argument("--pieces", type=float, default=None, metavar="GAP_M",
                   help="also judge against the depth person's pieces within GAP_M of its depth (collected: 0.3 0.5 1 inf)")
    a.add_argument("--outside-view", action="store_true", help="(with --occlusion) also leave keypoints off the depth person "
                   "outside the depth camera's view at its depth unjudged")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.cmd == "collect":
        collect(args.root, args.out, args.seed)
    else:
        analyse(args.files, args.radius, args.min_support, args.occlusion, args.pieces, args.outside_view)


if __name__ == "__main__":
    main()
