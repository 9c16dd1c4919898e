#!/usr/bin/env python
"""Benchmark synthetic PROX recording generation (frames per second, median of runs).

Full generation = placement + camera search + rendering (colour 1920x1080, depth 512x424,
mask) + sensor noise + BODY_25 keypoints + writing JPEG/PNG/JSON files + gt.npz, for a
synthetic walking clip in the demo room at the default Kinect sizes. Two rates are
reported: the per-frame loop (render, noise, write) and end-to-end (including set-up:
placement, camera search and the one-off scene ray casting).

    XDG_CACHE_HOME=/tmp/xdgcache MUJOCO_GL=egl .venv/bin/python scripts/bench_synth.py
    ... --frames 120 --runs 3 --color-scale 2 --backend embree --mujoco

``--mujoco`` also times MuJoCo's offscreen renderer (EGL) drawing the same scene and body
at the same sizes (colour, depth and segmentation passes), for comparison.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("bench_synth")


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return (
        f"{platform.node()} | {cpu} | {os.cpu_count()} logical CPUs | torch threads {torch.get_num_threads()} | "
        f"Python {platform.python_version()} | {platform.system()} {platform.release()}"
    )


def bench_mujoco(scene, vertices: np.ndarray, faces: np.ndarray, T_world_camera: np.ndarray, repeats: int = 5) -> dict[str, float]:
    """Seconds per frame of MuJoCo offscreen rendering of scene + body (1920x1080 and 512x424)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 1920, 1080
    spec.visual.map.znear, spec.visual.map.zfar = 0.01, 50.0
    for name, v, f in (("scene", scene.mesh.vertices, scene.mesh.faces), ("body", vertices, faces)):
        mesh = spec.add_mesh()
        mesh.name = name
        mesh.uservert = np.asarray(v, dtype=np.float64).reshape(-1).tolist()
        mesh.userface = np.asarray(f, dtype=np.int32).reshape(-1).tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        geom = spec.worldbody.add_geom()
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = name
        geom.contype = geom.conaffinity = 0
    cam = spec.worldbody.add_camera()
    cam.name = "kinect"
    R = T_world_camera[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenCV -> MuJoCo camera axes
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.reshape(-1))
    cam.pos, cam.quat = T_world_camera[:3, 3].tolist(), quat.tolist()
    cam.fovy = float(np.degrees(2 * np.arctan(540 / 1060)))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    out: dict[str, float] = {}
    body_id = [i for i in range(model.nmesh) if model.mesh(i).name == "body"][0]
    for label, (h, w) in (("1920x1080", (1080, 1920)), ("512x424", (424, 512))):
        r = mujoco.Renderer(model, h, w)
        for mode in ("rgb", "depth", "segmentation"):
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
            if mode == "depth":
                r.enable_depth_rendering()
            elif mode == "segmentation":
                r.enable_segmentation_rendering()
            r.update_scene(data, "kinect")
            r.render()
            t0 = time.perf_counter()
            for _ in range(repeats):
                adr, n = model.mesh_vertadr[body_id], model.mesh_vertnum[body_id]
                model.mesh_vert[adr : adr + n] += 1e-4  # a new body pose each frame
                mujoco.mjr_uploadMesh(model, r._mjr_context, body_id)
                r.update_scene(data, "kinect")
                r.render()
            out[f"{label} {mode}"] = (time.perf_counter() - t0) / repeats
        r.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120, help="frames per recording")
    ap.add_argument("--runs", type=int, default=3, help="recordings generated (median reported)")
    ap.add_argument("--color-scale", type=int, default=1, choices=(1, 2), help="2 = colour and mask at half size, upsampled")
    ap.add_argument("--backend", default="raster", choices=("raster", "embree"), help="body renderer")
    ap.add_argument("--io-threads", type=int, default=2)
    ap.add_argument("--mujoco", action="store_true", help="also time MuJoCo offscreen rendering for comparison")
    ap.add_argument("--keep", type=Path, default=None, help="write the recordings here instead of a temp folder")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for noisy in ("lemo_phys", "anny", "trimesh"):
        logging.getLogger(noisy).setLevel(logging.WARNING)

    from lemo_phys.body import load_body_model
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.io.gt import load_gt
    from lemo_phys.synth.render import RenderConfig

    log.info("machine: %s", machine())
    model = load_body_model("anny")
    scene = load_demo_scene()
    motion = synthetic_walk(model, args.frames, speed_m_per_s=0.8)
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_synth_"))
    loop_fps, total_fps = [], []
    last = None
    try:
        for run in range(args.runs):
            rec = f"BenchRoom{run}_s01_{run:02d}"
            timings: dict[str, float] = {}
            t0 = time.perf_counter()
            rec_dir = synthesize_recording(
                motion, scene, root, rec, seed=run, body_model=model, progress=False, io_threads=args.io_threads,
                render=RenderConfig(color_scale=args.color_scale, body_backend=args.backend), overwrite=True,
                timings=timings,
            )  # fmt: skip
            total = time.perf_counter() - t0
            loop = timings["loop_s"]
            loop_fps.append(args.frames / loop)
            total_fps.append(args.frames / total)
            last = rec_dir
            log.info("run %d: loop %.1f frames/s, end-to-end %.1f frames/s (%.1f s)", run, loop_fps[-1], total_fps[-1], total)
        log.info(
            "RESULT %d frames x %d runs, colour scale %d, %s body backend: median loop %.1f frames/s, "
            "median end-to-end %.1f frames/s",
            args.frames, args.runs, args.color_scale, args.backend, statistics.median(loop_fps), statistics.median(total_fps),
        )  # fmt: skip
        if args.mujoco and last is not None:
            from lemo_phys.io.gt import gt_vertices

            gt = load_gt(last)
            verts = gt_vertices(last, frames=slice(0, 1), body_model=model)[0]
            times = bench_mujoco(scene, verts, model.faces, gt["T_world_camera"])
            for k, v in times.items():
                log.info("MuJoCo offscreen %-24s %6.1f ms/frame", k, 1000 * v)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
