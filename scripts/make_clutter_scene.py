"""Add clutter to a synthetic recording's room: boxes and a chair that the scan will not hold.

For the registration and mask benchmark with objects in the capture that are missing from the
scan (``docs/prepare.md``): reads the recording's scene, camera (``gt.npz``) and walk, and puts
``--boxes`` boxes and ``--chairs`` chairs (a seat and a back) on the floor where the depth
camera sees them, at least ``--clear-m`` from the walk's path and from the scene's objects, at
least 1.2 m from the camera; writes the cluttered scene as ``OUT.ply`` + ``OUT.json``. Render
the capture in it with ``lemo-phys synth --scene OUT.ply`` (same clip and seed), then run
``scripts/bench_prepare.py ROOT:REC --scan ORIGINAL.ply`` so that the registration and the
masks work against the clean scan. Usage::

    python scripts/make_clutter_scene.py SRC_ROOT:REC OUT.ply [--boxes 3] [--chairs 1] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", help="SRC_ROOT:REC of a synthetic recording (gt.npz, scenes/<Scene>.ply)")
    ap.add_argument("out", type=Path, help="the cluttered scene, .ply (+ .json beside it)")
    ap.add_argument("--boxes", type=int, default=3)
    ap.add_argument("--chairs", type=int, default=1)
    ap.add_argument("--clear-m", type=float, default=0.6, help="free distance to the walk's path and the scene's objects")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from lemo_phys.io.camera import PosedCamera
    from lemo_phys.io.prox import ProxRecording, scene_from_recording
    from lemo_phys.scene import open_scene
    from lemo_phys.scene.mesh import concatenate
    from lemo_phys.scene.scene import Scene
    from lemo_phys.synth.testing import _box_mesh

    src, rec = args.recording.rsplit(":", 1)
    src = Path(src)
    scene = open_scene(src / "scenes" / f"{scene_from_recording(rec)}.ply")
    gt = np.load(src / "recordings" / rec / "gt.npz")
    cal = ProxRecording.open(src, rec).calibration
    T_world_depth = np.asarray(gt["T_world_camera"], np.float64) @ np.asarray(gt["T_color_depth"], np.float64)
    depth_cam = PosedCamera(cal.depth, T_world_depth)
    path_xy = np.asarray(gt["joints"])[:, 0, :2]  # pelvis path
    eye_xy = T_world_depth[:2, 3]
    (x0, y0, _), (x1, y1, _) = scene.mesh.vertices.min(0), scene.mesh.vertices.max(0)
    taken = [(np.array(o.bbox_min[:2]), np.array(o.bbox_max[:2])) for o in scene.objects if o.category not in ("floor", "wall")]
    rng = np.random.default_rng(args.seed)
    kinds = ["box"] * args.boxes + ["chair"] * args.chairs
    meshes, placed = [], []
    for i, kind in enumerate(kinds):
        for _ in range(5000):
            if kind == "box":
                size = np.array([rng.uniform(0.35, 0.7), rng.uniform(0.35, 0.7), rng.uniform(0.4, 1.0)])
            else:
                size = np.array([0.45, 0.45, 0.95])
            c = np.array([rng.uniform(x0 + 0.3, x1 - 0.3), rng.uniform(y0 + 0.3, y1 - 0.3)])
            lo, hi = c - size[:2] / 2, c + size[:2] / 2
            if np.linalg.norm(c - eye_xy) < 1.2:
                continue
            # clear of the walk's path and of the scene's furniture and earlier clutter
            nearest = np.max(np.maximum(np.abs(path_xy - c) - size[:2] / 2, 0.0), axis=1).min()
            if nearest < args.clear_m:
                continue
            if any(np.all(lo < b_hi + args.clear_m / 2) and np.all(hi > b_lo - args.clear_m / 2) for b_lo, b_hi in taken + placed):
                continue
            # seen by the depth camera: the box's top centre and base corners project inside the image
            corners = np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0], [hi[0], lo[1], 0.0], [c[0], c[1], size[2]]])
            z = depth_cam.to_camera(corners)[:, 2]
            uv = depth_cam.project(corners)
            if not ((z > 0.5).all() and (uv[:, 0] > 0).all() and (uv[:, 0] < cal.depth.width).all()
                    and (uv[:, 1] > 0).all() and (uv[:, 1] < cal.depth.height).all()):
                continue
            break
        else:
            raise SystemExit(f"no free place in view for clutter #{i} ({kind})")
        placed.append((lo, hi))
        label = f"clutter_{kind}_{i}"
        if kind == "box":
            meshes.append(_box_mesh([lo[0], lo[1], 0.0], [hi[0], hi[1], size[2]], label))
        else:
            meshes.append(_box_mesh([lo[0], lo[1], 0.40], [hi[0], hi[1], 0.45], label))  # seat
            for dx in (0.0, size[0] - 0.04):  # legs along two sides, as slabs
                meshes.append(_box_mesh([lo[0] + dx, lo[1], 0.0], [lo[0] + dx + 0.04, hi[1], 0.40], label))
            meshes.append(_box_mesh([lo[0], hi[1] - 0.04, 0.45], [hi[0], hi[1], size[2]], label))  # back
        print(f"{label}: x {lo[0]:.2f}..{hi[0]:.2f} y {lo[1]:.2f}..{hi[1]:.2f} h {size[2]:.2f} m")
    cluttered = Scene(concatenate([scene.mesh, *meshes]), list(scene.objects), scene.floor_z, f"{scene.name}_clutter", dict(scene.source))
    cluttered.save(args.out, extra={"clutter_not_in_scan": [f"clutter_{k}_{i}" for i, k in enumerate(kinds)]})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
