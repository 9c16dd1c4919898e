"""Synthesise one PROX-layout RGB-D recording of a motion clip in a scene, with ground truth.

:func:`synthesize_recording` places the clip (:mod:`~lemo_phys.synth.placement`), chooses
the Kinect pose (:mod:`~lemo_phys.synth.camera_rig`), renders every frame
(:mod:`~lemo_phys.synth.render`), adds sensor effects (:mod:`~lemo_phys.synth.noise`) and
writes, with :class:`~lemo_phys.io.prox.ProxWriter`::

    <root>/recordings/<rec>/Color/*.jpg, Depth/*.png, BodyIndexColor/*.png
    <root>/recordings/<rec>/gt.npz                 ground truth (below)
    <root>/keypoints/<rec>/*_keypoints.json        BODY_25 (hands and face: confidence 0)
    <root>/calibration/Color.json, IR.json
    <root>/cam2world/<Scene>.json                  T_world_camera
    <root>/scenes/<Scene>.ply (+ .json objects and seats)

``gt.npz`` is the ground truth, format in :mod:`lemo_phys.io.gt`.
Same inputs and seed give byte-identical files.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import asdict, dataclass
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from tqdm import tqdm

from lemo_phys.body.contacts import foot_contact_labels
from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams
from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.io.gt import GT_FILE, GT_VERSION, json_str, write_npz_deterministic
from lemo_phys.io.amass import CONVENTIONS_FIXED, AmassMotion, motion_arrays
from lemo_phys.io.camera import KinectCalibration, default_kinect_calibration
from lemo_phys.io.keypoints import BODY25_NAMES, NUM_FACE, NUM_HAND, Keypoints2D
from lemo_phys.io.prox import ProxWriter, scene_from_recording
from lemo_phys.scene.scene import Scene
from lemo_phys.io.body25 import BODY25_LR_PAIRS, body25_points, body25_vertex_order
from lemo_phys.synth.camera_rig import CameraChoice, CameraConfig, CameraError, choose_camera, occlusion_penalty
from lemo_phys.synth.motion import facing_directions
from lemo_phys.io.motion import motion_params
from lemo_phys.body.model import pose_motion
from lemo_phys.synth.noise import NoiseConfig, apply_depth_noise, apply_keypoint_noise
from lemo_phys.synth.placement import Placement, PlacementConfig, PlacementError, apply_placement, place_motion
from lemo_phys.synth.render import MeshRaycaster, RenderConfig, SceneRenderer

log = logging.getLogger(__name__)

def _keypoints(body: np.ndarray) -> Keypoints2D:
    return Keypoints2D(body, np.zeros((2, NUM_HAND, 3)), np.zeros((NUM_FACE, 3)))


def check_scene(scene: Scene) -> None:
    """InputError for a scene nobody can be recorded in (no triangles, no floor)."""
    if scene.mesh.n_faces == 0:
        raise InputFileError(f"scene {scene.name!r} is empty (no triangles)")
    if not any(o.category == "floor" for o in scene.objects):
        raise InputFileError(f"scene {scene.name!r} has no floor object (category 'floor'); cannot stand a person in it")


@dataclass
class RecordingPlan:
    """Where the clip goes and where the camera stands (see :func:`plan_recording`)."""

    placement: Placement
    camera: CameraChoice
    attempt: int = 0
    joints: np.ndarray | None = None


def plan_recording(
    motion: AmassMotion,
    scene: Scene,
    model: BodyModel,
    calibration: KinectCalibration,
    placement: PlacementConfig | Placement = PlacementConfig(),
    camera: CameraConfig = CameraConfig(),
    seed: int = 0,
    attempts: int = 1,
    raycaster: MeshRaycaster | None = None,
    margin_m: float = 0.1,
) -> RecordingPlan:
    """Place the clip and choose the camera; with ``attempts > 1`` retry with further seeds
    (``seed + 7919 k``) until the requested occlusion level is met, keeping the best try.

    Raises:
        InputError: see :func:`synthesize_recording`.
    """
    rc = raycaster if raycaster is not None else MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
    best: tuple[float, RecordingPlan] | None = None
    last_error: Exception | None = None
    for k in range(max(1, attempts)):
        s = seed + 7919 * k
        try:
            pl = placement if isinstance(placement, Placement) else place_motion(motion, scene, model, placement, s)
            placed = apply_placement(motion, pl, model)
            joints = pose_motion(model, motion_params(placed, model))[0]
            facing = facing_directions(joints).mean(axis=0)
            cam = choose_camera(scene, joints, calibration, camera, s, rc, facing=facing, margin_m=margin_m, warn=attempts <= 1)
        except (PlacementError, CameraError) as exc:
            if attempts <= 1:
                raise
            last_error = exc
            log.debug("attempt %d failed: %s", k, exc)
            continue
        pen = occlusion_penalty(camera.occlusion, cam.stats["lower_occluded"], cam.stats["upper_occluded"])
        if best is None or pen < best[0]:
            best = (pen, RecordingPlan(pl, cam, k, joints))
        if pen == 0.0:
            break
    if best is None:
        assert last_error is not None
        raise last_error
    if attempts > 1 and best[0] > 0:
        st = best[1].camera.stats
        log.warning(
            "occlusion level %r not met after %d attempts; keeping the closest (%.0f%% of the lower body, %.0f%% of "
            "the upper body occluded)", camera.occlusion, attempts, 100 * st["lower_occluded"], 100 * st["upper_occluded"],
        )  # fmt: skip
    return best[1]


@dataclass
class RenderedFrames:
    """Per-frame results of rendering a recording (``T`` frames; points = markers, joints, BODY_25).

    Attributes:
        uv: ``(T, P, 2)`` colour-image pixels of the points.
        occluded: ``(T, P)`` bool, the scene hides the point.
        in_view: ``(T, P)`` bool, in front of the camera and inside the image.
        swapped: ``(T,)`` bool, the keypoint noise swapped left and right.
        vertex_bits: per-frame ``np.packbits`` of every vertex's occlusion (empty unless asked).
        person_pixels: ``(T,)`` person-mask pixels of the colour image.
        depth_person_pixels: ``(T,)`` person pixels of the depth image.
        frame_names: the PROX frame names.
    """

    uv: np.ndarray
    occluded: np.ndarray
    in_view: np.ndarray
    swapped: np.ndarray
    vertex_bits: list[np.ndarray]
    person_pixels: np.ndarray
    depth_person_pixels: np.ndarray
    frame_names: list[str]


def render_frames(
    model: BodyModel,
    params: BodyParams,
    markers: np.ndarray,
    joints: np.ndarray,
    kp_points: np.ndarray,
    renderer: SceneRenderer,
    writer: ProxWriter,
    noise: NoiseConfig,
    seed: int,
    fps: float,
    *,
    vertex_occlusion: bool = False,
    progress: bool = True,
    io_threads: int = 2,
    label: str = "",
) -> RenderedFrames:
    """Render, add sensor noise to and write every frame; the visibility of every point.

    The body's vertices are posed a chunk ahead in a background thread (torch releases the
    GIL) and the image files are encoded and written by ``io_threads`` threads.
    """
    n_m, n_j, n_k = markers.shape[1], joints.shape[1], kp_points.shape[1]
    T = joints.shape[0]
    vis_uv = np.zeros((T, n_m + n_j + n_k, 2))
    vis_occ = np.zeros((T, n_m + n_j + n_k), dtype=bool)
    vis_in = np.zeros((T, n_m + n_j + n_k), dtype=bool)
    swapped = np.zeros(T, dtype=bool)
    vert_bits: list[np.ndarray] = []
    person_px = np.zeros(T, dtype=np.int64)
    depth_px = np.zeros(T, dtype=np.int64)
    names: list[str] = []
    bar = tqdm(total=T, desc=label, unit="frame", disable=not progress)
    pool = ThreadPoolExecutor(io_threads) if io_threads > 0 else None
    pending: deque[Future] = deque()
    chunk = 16
    # the body's vertices are posed a chunk ahead in a background thread (torch releases the GIL)
    poser = ThreadPoolExecutor(1)

    def pose_chunk(start: int) -> np.ndarray:
        return pose_motion(model, params.slice(start, start + chunk), all_vertices=True)[1]

    next_verts = poser.submit(pose_chunk, 0)
    try:
        for s in range(0, T, chunk):
            verts = next_verts.result()
            if s + chunk < T:
                next_verts = poser.submit(pose_chunk, s + chunk)
            for k in range(verts.shape[0]):
                i = s + k
                frame = renderer.render(verts[k])
                pts = np.concatenate([markers[i], joints[i], kp_points[i]])
                vis = renderer.point_visibility(pts)
                vis_uv[i], vis_occ[i], vis_in[i] = vis.uv, vis.occluded, vis.in_view
                if vertex_occlusion:
                    vert_bits.append(np.packbits(renderer.point_visibility(verts[k]).occluded))
                kp_body, swapped[i] = apply_keypoint_noise(
                    vis.uv[n_m + n_j :], vis.in_view[n_m + n_j :], vis.occluded[n_m + n_j :], noise, seed, i, BODY25_LR_PAIRS,
                    fps,
                )
                clean = frame.depth
                if not noise.registration_ghosts and frame.depth_ghost.any():
                    clean = np.where(frame.depth_ghost, np.float32(0.0), clean)
                depth = apply_depth_noise(clean, noise, seed, i)
                person_px[i] = int(frame.mask.sum())
                depth_px[i] = int(frame.depth_person.sum())
                names.append(writer.frame_name(i))
                args = (i, frame.color, depth, frame.mask, _keypoints(kp_body))
                if pool is None:
                    writer.write_frame(*args)
                else:
                    pending.append(pool.submit(writer.write_frame, *args))
                    while len(pending) > 2 * io_threads:
                        pending.popleft().result()
                bar.update(1)
        while pending:
            pending.popleft().result()
    finally:
        poser.shutdown(wait=True, cancel_futures=True)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        bar.close()

    return RenderedFrames(vis_uv, vis_occ, vis_in, swapped, vert_bits, person_px, depth_px, names)


def ground_truth_arrays(
    motion: AmassMotion,
    placed: AmassMotion,
    placement: PlacementConfig | Placement,
    plan: RecordingPlan,
    scene: Scene,
    scene_name: str,
    calibration: KinectCalibration,
    camera: CameraConfig,
    noise: NoiseConfig,
    render: RenderConfig,
    renderer: SceneRenderer,
    frames: RenderedFrames,
    markers: np.ndarray,
    joints: np.ndarray,
    kp_points: np.ndarray,
    kp_vids: np.ndarray,
    seed: int,
    source: Mapping[str, Any] | None,
) -> dict[str, np.ndarray]:
    """The arrays of ``gt.npz`` (format in :mod:`lemo_phys.io.gt`)."""
    pl, cam = plan.placement, plan.camera
    n_m, n_j, n_k = markers.shape[1], joints.shape[1], kp_points.shape[1]
    vis_uv, vis_occ, vis_in, swapped = frames.uv, frames.occluded, frames.in_view, frames.swapped
    person_px, depth_px, names = frames.person_pixels, frames.depth_person_pixels, frames.frame_names
    foot = markers[:, [SSM2_81.index(n) for n in FOOT_CONTACT_MARKERS]]
    contacts = foot_contact_labels(foot, motion.fps, floor_z=scene.floor_z)
    gt_motion = AmassMotion(
        trans=placed.trans, root_orient=placed.root_orient, poses=placed.poses, betas=placed.betas, fps=placed.fps,
        gender=placed.gender, body_model=placed.body_model, joint_names=placed.joint_names,
        markers=markers.astype(np.float32), marker_names=tuple(SSM2_81), joints=joints.astype(np.float32),
        joint_positions_names=tuple(CANONICAL_JOINTS), contacts=contacts, contact_names=tuple(FOOT_CONTACT_MARKERS),
    )  # fmt: skip
    arrays = motion_arrays(gt_motion)
    conventions = {
        **CONVENTIONS_FIXED,
        "fps": placed.fps,
        "world": "scene frame, z up, metres, floor at z = floor_z",
        "camera": "colour camera, OpenCV axes (x right, y down, z forward)",
        "T_world_camera": "colour camera -> world (PROX cam2world)",
        "pixels": "un-mirrored colour image, (u, v) = (column, row), top-left pixel centre at (0, 0)",
        "frames": "index i is PROX frame number i + 1",
        "occlusion": "True = the scene's z-depth along the point's colour-camera ray is nearer than the point by more than occlusion_margin_m",
        "occlusion_margin_m": render.occlusion_margin_m,
        "floor_z": scene.floor_z,
        "gt_version": GT_VERSION,
    }
    sl_m, sl_j, sl_k = slice(0, n_m), slice(n_m, n_m + n_j), slice(n_m + n_j, n_m + n_j + n_k)
    cam_json = {**cam.stats, "position": cam.position, "target": cam.target, "config": camera.to_json(), "attempt": plan.attempt}
    placement_json = pl.to_json()
    if isinstance(placement, PlacementConfig):
        placement_json["config"] = placement.to_json()
    arrays.update(
        conventions=json_str(conventions),
        marker_occluded=vis_occ[:, sl_m], joint_occluded=vis_occ[:, sl_j], keypoint_occluded=vis_occ[:, sl_k],
        marker_in_view=vis_in[:, sl_m], joint_in_view=vis_in[:, sl_j], keypoint_in_view=vis_in[:, sl_k],
        keypoints_gt=vis_uv[:, sl_k], keypoint_points=kp_points, keypoint_swapped=swapped,
        keypoint_names=np.array(BODY25_NAMES), keypoint_vertex_ids=kp_vids,
        K_color=calibration.color.K, K_depth=calibration.depth.K,
        color_size=np.array(calibration.color.size), depth_size=np.array(calibration.depth.size),
        T_world_camera=cam.T_world_camera, T_color_depth=calibration.T_color_depth,
        person_pixels=person_px, depth_person_pixels=depth_px, frame_names=np.array(names),
        placement_yaw=np.array(pl.yaw), placement_translation=pl.translation,
        placement_json=json_str(placement_json), camera_json=json_str(cam_json),
        noise_json=json_str(noise.to_json()), render_json=json_str({**asdict(render), "body_backend_used": renderer.body_backend}),
        source_json=json_str({"clip": motion.source, **(dict(source) if source else {})}),
        seed=np.array(int(seed)), scene_name=np.array(scene_name),
    )  # fmt: skip
    return arrays


def synthesize_recording(
    motion: AmassMotion,
    scene: Scene,
    out_root: str | Path,
    rec_name: str,
    placement: PlacementConfig | Placement = PlacementConfig(),
    camera: CameraConfig = CameraConfig(),
    noise: NoiseConfig = NoiseConfig(),
    render: RenderConfig = RenderConfig(),
    seed: int = 0,
    calibration: KinectCalibration | None = None,
    body_model: BodyModel | None = None,
    progress: bool = True,
    overwrite: bool = False,
    io_threads: int = 2,
    source: Mapping[str, Any] | None = None,
    timings: dict[str, float] | None = None,
    attempts: int = 1,
    vertex_occlusion: bool = False,
) -> Path:
    """Write a synthetic PROX recording of ``motion`` in ``scene`` (see the module docstring).

    Args:
        motion: a body-model clip (world z up, floor at z = 0), e.g. from ``lemo-phys ingest``.
        scene: the scene (world frame).
        out_root: dataset folder (``recordings``, ``keypoints``, ``calibration``, ... inside).
        rec_name: ``<Scene>_<subject>_<seq>``; ``<Scene>`` names the cam2world and scene
            files, so recordings with different cameras need different scene names.
        placement: how to place the clip (:class:`PlacementConfig`) or a fixed :class:`Placement`.
        camera: how to choose the camera (:class:`CameraConfig`).
        noise: sensor effects (:class:`NoiseConfig`; ``NoiseConfig.none()`` for none).
        render: rendering settings (:class:`RenderConfig`).
        seed: seed of placement, camera and noise (same seed -> identical files).
        calibration: Kinect calibration (default: :func:`default_kinect_calibration`); a
            smaller one makes small test recordings.
        body_model: the clip's body model (loaded from ``motion.body_model`` when None).
        progress: show a progress bar over frames.
        overwrite: replace an existing recording of that name (its folders are deleted first)
            and calibration / cam2world files that differ; without it an existing recording
            is an InputError.
        io_threads: threads encoding and writing image files (0 = in the main thread).
        source: extra provenance stored in ``gt.npz`` (e.g. the clip's file and frames).
        vertex_occlusion: also store every body vertex's occlusion flag per frame
            (``vertex_occluded_bits``, ``np.packbits`` over vertices; ~0.5 MB per 300 frames).
        attempts: placement/camera tries with further seeds until the camera's occlusion
            level is met (:func:`plan_recording`).
        timings: if given, filled with ``setup_s`` (placement, camera, scene rays),
            ``loop_s`` (per-frame rendering, noise and writing), ``total_s`` and ``frames``
            (kept out of the files so they stay reproducible).

    Returns:
        The recording folder ``<out_root>/recordings/<rec_name>``.

    Raises:
        InputError: bad recording name, empty scene or one without a floor, a motion far
            from its floor, no room for the clip, a camera that cannot see the person.
    """
    t_start = time.perf_counter()
    out_root = Path(out_root)
    scene_name = scene_from_recording(rec_name)
    rec_dir = out_root / "recordings" / rec_name
    kp_dir = out_root / "keypoints" / rec_name
    if not overwrite and ((rec_dir.is_dir() and any(rec_dir.iterdir())) or (kp_dir.is_dir() and any(kp_dir.iterdir()))):
        raise OptionError(f"{rec_dir}: recording exists already; pass overwrite=True to replace it")
    calibration = calibration if calibration is not None else default_kinect_calibration()
    check_scene(scene)
    if body_model is None:
        from lemo_phys.body import load_body_model

        body_model = load_body_model(motion.body_model)
    model = body_model
    T = motion.n_frames

    # ---- placement, camera and ground-truth body ----------------------------------------
    raycaster = MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
    plan = plan_recording(
        motion, scene, model, calibration, placement, camera, seed, attempts, raycaster, render.occlusion_margin_m
    )
    pl, cam = plan.placement, plan.camera
    placed = apply_placement(motion, pl, model)
    params = motion_params(placed, model)
    kp_vids = body25_vertex_order(model)
    joints, kp_verts, markers = pose_motion(model, params, vertex_ids=kp_vids, markers=SSM2_81)
    kp_points = body25_points(joints, kp_verts, model)
    log.info(
        "%s: %d frames, %s placement%s, camera %.1f m away at %.2f m, lower body %.0f%% occluded",
        rec_name, T, pl.mode, f" at {pl.target}" if pl.target else "", cam.stats.get("distance_m", float("nan")),
        cam.stats.get("height_m", float("nan")), 100 * cam.stats["lower_occluded"],
    )  # fmt: skip

    # ---- files -------------------------------------------------------------------------
    check_shared_camera(out_root, scene_name, rec_name, cam.T_world_camera)
    if overwrite:
        import shutil

        for old in (rec_dir, kp_dir):
            if old.is_dir():
                log.info("replacing %s", old)
                shutil.rmtree(old)
    renderer = SceneRenderer(scene, calibration, cam.T_world_camera, model.faces, render, raycaster=raycaster)
    writer = ProxWriter(out_root, rec_name, calibration, cam.T_world_camera, scene_name, fps=motion.fps, overwrite=overwrite)
    scene_ply = out_root / "scenes" / f"{scene_name}.ply"
    scene.save(scene_ply, extra={"synthesised_by": "lemo_phys.synth"})

    t_loop = time.perf_counter()
    frames = render_frames(model, params, markers, joints, kp_points, renderer, writer, noise, seed, motion.fps,
                           vertex_occlusion=vertex_occlusion, progress=progress, io_threads=io_threads, label=rec_name)
    loop_s = time.perf_counter() - t_loop
    arrays = ground_truth_arrays(motion, placed, placement, plan, scene, scene_name, calibration, camera, noise, render,
                                 renderer, frames, markers, joints, kp_points, kp_vids, seed, source)
    if vertex_occlusion:
        arrays.update(vertex_occluded_bits=np.stack(frames.vertex_bits), vertex_count=np.array(model.num_vertices))
    write_npz_deterministic(rec_dir / GT_FILE, arrays)
    elapsed = time.perf_counter() - t_start
    if timings is not None:
        timings.update(setup_s=t_loop - t_start, loop_s=loop_s, total_s=elapsed, frames=float(T))
    log.info("wrote %s (%d frames, %.1f s, %.1f frames/s)", rec_dir, T, elapsed, T / max(elapsed, 1e-9))
    return rec_dir


def check_shared_camera(out_root: str | Path, scene_name: str, rec_name: str, T_world_camera: np.ndarray) -> None:
    """Refuse to move a scene's camera (``<root>/cam2world/<Scene>.json``) under other recordings.

    PROX keeps one ``cam2world`` per scene. Replacing it while other recordings of that scene
    are in the root would silently move their camera (their ``gt.npz`` keep the old one), so
    every later fit and evaluation of them would be wrong. Raises :class:`OptionError` naming
    them; a camera that is unchanged, or used by no other recording, is fine.
    """
    from lemo_phys.io.prox import read_cam2world

    path = Path(out_root) / "cam2world" / f"{scene_name}.json"
    if not path.is_file():
        return
    try:
        same = np.allclose(read_cam2world(path), T_world_camera, rtol=0.0, atol=1e-9)
    except InputError:
        return  # a damaged file: the writer reports it
    if same:
        return
    recs = Path(out_root) / "recordings"
    others = sorted(d.name for d in recs.iterdir() if d.is_dir() and d.name != rec_name
                    and scene_from_recording(d.name) == scene_name and any(d.iterdir())) if recs.is_dir() else []  # fmt: skip
    if others:
        raise OptionError(
            f"{path}: the camera of scene {scene_name} is shared by {len(others)} other recording(s) ({', '.join(others[:5])}); "
            f"writing {rec_name} with another camera would move theirs. Use another --out root or another scene name "
            f"(<Scene>_<subject>_<seq>), or delete those recordings first"
        )


__all__ = [
    "RecordingPlan",
    "check_scene",
    "plan_recording",
    "synthesize_recording",
]
