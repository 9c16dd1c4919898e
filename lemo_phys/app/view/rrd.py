"""Everything a view shows, logged to a Rerun recording stream.

Entity layout (all under ``world``, declared right-handed z-up; positions in metres):

==============================  ==============================================================
``world``                       ``ViewCoordinates.RIGHT_HAND_Z_UP`` (static)
``world/scene/<label>``         the scene mesh, one entity per object label (static)
``world/<motion>/mesh``         the body mesh (faces, colour static; vertices per mesh frame)
``world/<motion>/joints``       the 22 joints, every frame
``world/<motion>/skeleton``     parent -> child segments, every frame
``world/<motion>/contacts``     the foot contact markers labelled in contact, every frame
``world/robot/<geom>``          each robot geom: its shape (at frame 0), its pose every frame
``world/robot/skeleton``        the robot's body tree, every frame
``world/camera``                the colour camera: pose (``cam2world``) and pinhole (static)
``world/camera/image/...``      2D keypoints (BODY_25) and their skeleton, every frame;
                                the colour image with ``--images``
``info``                        a text page: what was loaded from where, the conventions
==============================  ==============================================================

``<motion>`` is ``stage1``, ``stage2``, ``stage3``, ``ground_truth``, ``refined`` or a
``--motion`` file's name. Two timelines: ``frame`` (the capture's frame number at its frame
rate, 30 fps unless the files say otherwise via ``mocap_frame_rate``/``fps``) and ``time``
(seconds). A motion at another rate (a robot motion resampled to 50 fps) is placed by its
time, on the nearest capture frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lemo_phys.app.view.bodies import PosedBody
from lemo_phys.app.view.robot import PosedRobot

log = logging.getLogger(__name__)

FRAME = "frame"
TIME = "time"

#: colour (RGBA) of each motion entity; others cycle through EXTRA_COLORS
COLORS: dict[str, tuple[int, int, int, int]] = {
    "ground_truth": (200, 200, 200, 255),
    "stage1": (230, 126, 34, 255),
    "stage2": (241, 196, 15, 255),
    "stage3": (46, 204, 113, 255),
    "refined": (52, 152, 219, 255),
}
EXTRA_COLORS = ((155, 89, 182, 255), (231, 76, 60, 255), (26, 188, 156, 255), (149, 165, 166, 255))
SCENE_COLOR = (170, 160, 150, 255)
CONTACT_COLOR = (255, 40, 40, 255)

#: OpenPose BODY_25 limbs (pairs of keypoint indices)
BODY25_LIMBS = (
    (1, 8), (1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (8, 9), (9, 10), (10, 11), (8, 12), (12, 13), (13, 14),
    (1, 0), (0, 15), (15, 17), (0, 16), (16, 18), (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24),
)  # fmt: skip


@dataclass
class ViewStats:
    """What was logged: entity -> number of frames (rows on the ``frame`` timeline)."""

    frames: dict[str, int] = field(default_factory=dict)
    mesh_frames: dict[str, int] = field(default_factory=dict)
    fps: float = 30.0
    n_frames: int = 0


def color_of(name: str, k: int = 0) -> tuple[int, int, int, int]:
    return COLORS.get(name, EXTRA_COLORS[k % len(EXTRA_COLORS)])


def timeline(n: int, fps: float, base_fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(frame numbers at base_fps, seconds)`` of ``n`` samples at ``fps``."""
    t = np.arange(n, dtype=np.float64) / fps
    return np.round(t * base_fps).astype(np.int64), t


def _indexes(rr, n: int, fps: float, base_fps: float, subset: np.ndarray | None = None) -> list:
    frames, seconds = timeline(n, fps, base_fps)
    if subset is not None:
        frames, seconds = frames[subset], seconds[subset]
    return [rr.TimeColumn(FRAME, sequence=frames), rr.TimeColumn(TIME, duration=seconds)]


def log_conventions(rr, rec, info_markdown: str) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("info", rr.TextDocument(info_markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def log_scene(rr, rec, scene_path: Path) -> int:
    """The scene mesh, one entity per object label (static). Returns the number of labels shown."""
    from lemo_phys.scene import open_scene

    mesh = open_scene(scene_path).mesh
    n = 0
    for label_id, label in enumerate(mesh.labels):
        faces = mesh.faces[mesh.face_labels == label_id]
        if not len(faces):
            continue
        used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
        kwargs = {}
        if mesh.vertex_colors is not None:
            kwargs["vertex_colors"] = mesh.vertex_colors[used]
        else:
            kwargs["albedo_factor"] = SCENE_COLOR
        from lemo_phys.app.view.sources import entity_name

        rec.log(
            f"world/scene/{entity_name(label)}",
            rr.Mesh3D(vertex_positions=mesh.vertices[used].astype(np.float32), triangle_indices=inverse.reshape(-1, 3).astype(np.uint32), **kwargs),
            static=True,
        )
        n += 1
    return n


def log_body(rr, rec, body: PosedBody, base_fps: float, color: tuple[int, int, int, int], stats: ViewStats) -> None:
    """Joints, skeleton and contacts every frame; the mesh on its mesh frames (see module doc)."""
    from lemo_phys.app.view.bodies import skeleton_segments

    T, J = body.joints.shape[:2]
    root = f"world/{body.name}"
    idx = _indexes(rr, T, body.fps, base_fps)
    rec.log(f"{root}/joints", rr.Points3D.from_fields(radii=0.012, colors=[color]), static=True)
    rec.send_columns(f"{root}/joints", indexes=idx, columns=rr.Points3D.columns(positions=body.joints.reshape(-1, 3)).partition([J] * T))
    seg = skeleton_segments(body.joints, body.parents)
    if seg.shape[1]:
        rec.log(f"{root}/skeleton", rr.LineStrips3D.from_fields(radii=0.006, colors=[color]), static=True)
        rec.send_columns(f"{root}/skeleton", indexes=idx, columns=rr.LineStrips3D.columns(strips=list(seg.reshape(-1, 2, 3))).partition([seg.shape[1]] * T))
    if body.contacts is not None and body.contact_points is not None:
        pts = [body.contact_points[t][body.contacts[t]] for t in range(T)]
        flat = np.concatenate(pts) if any(len(p) for p in pts) else np.zeros((0, 3), np.float32)
        rec.log(f"{root}/contacts", rr.Points3D.from_fields(radii=0.025, colors=[CONTACT_COLOR]), static=True)
        rec.send_columns(f"{root}/contacts", indexes=idx, columns=rr.Points3D.columns(positions=flat).partition([len(p) for p in pts]))
    stats.frames[f"{root}/joints"] = T
    if body.vertices is not None and body.faces is not None and len(body.mesh_frames):
        N, V = body.vertices.shape[:2]
        rec.log(f"{root}/mesh", rr.Mesh3D.from_fields(triangle_indices=body.faces, albedo_factor=color), static=True)
        midx = _indexes(rr, T, body.fps, base_fps, subset=body.mesh_frames)
        rec.send_columns(f"{root}/mesh", indexes=midx, columns=rr.Mesh3D.columns(vertex_positions=body.vertices.reshape(-1, 3)).partition([V] * N))
        stats.mesh_frames[f"{root}/mesh"] = N


def log_robot(rr, rec, robot: PosedRobot, base_fps: float, stats: ViewStats) -> None:
    """Each robot geom: its shape in its own frame (static) and its world pose every frame."""
    T = robot.n_frames
    idx = _indexes(rr, T, robot.fps, base_fps)
    for g in robot.geoms:
        path = f"world/robot/{g.name}"
        color = [tuple(int(c) for c in g.rgba)]
        s = g.size
        if g.kind == "mesh" and g.vertices is not None:
            shape = rr.Mesh3D(vertex_positions=g.vertices, triangle_indices=g.faces, albedo_factor=color[0])
        elif g.kind == "box":
            shape = rr.Boxes3D(half_sizes=[s], colors=color, fill_mode="solid")
        elif g.kind == "capsule":
            shape = rr.Capsules3D(lengths=[2 * s[1]], radii=[s[0]], translations=[[0.0, 0.0, -s[1]]], colors=color)
        elif g.kind == "cylinder":
            shape = rr.Cylinders3D(lengths=[2 * s[1]], radii=[s[0]], colors=color, fill_mode="solid")
        elif g.kind == "sphere":
            shape = rr.Ellipsoids3D(half_sizes=[[s[0]] * 3], colors=color, fill_mode="solid")
        elif g.kind == "ellipsoid":
            shape = rr.Ellipsoids3D(half_sizes=[s], colors=color, fill_mode="solid")
        else:
            log.debug("robot geom %s: type %s not shown", g.name, g.kind)
            continue
        # the shape at the robot's first frame, not static: a Clear after its last frame removes it
        rec.set_time(FRAME, sequence=0)
        rec.set_time(TIME, duration=0.0)
        rec.log(path, shape)
        rec.reset_time()
        rec.send_columns(path, indexes=idx, columns=rr.Transform3D.columns(translation=g.positions, mat3x3=g.rotations))
        stats.frames[path] = T
    pairs = [(p, c) for c, p in enumerate(robot.body_parents) if p >= 0]
    if pairs:
        bp = robot.body_positions
        seg = np.stack([bp[:, [p for p, _ in pairs]], bp[:, [c for _, c in pairs]]], axis=2)
        rec.log("world/robot/skeleton", rr.LineStrips3D.from_fields(radii=0.004, colors=[(40, 40, 40, 255)]), static=True)
        rec.send_columns("world/robot/skeleton", indexes=idx, columns=rr.LineStrips3D.columns(strips=list(seg.reshape(-1, 2, 3))).partition([len(pairs)] * T))
        stats.frames["world/robot/skeleton"] = T


def log_camera(rr, rec, recording: Path, base_fps: float, stats: ViewStats, images: bool = False, image_stride: int = 1) -> int:
    """The colour camera of a PROX-layout recording: pose, pinhole, 2D keypoints (and images)."""
    from lemo_phys.io.prox import ProxRecording

    prox = ProxRecording.open(recording.parent.parent, recording.name)
    cam = prox.calibration.color
    T_wc = np.asarray(prox.T_world_camera, dtype=np.float64)
    rec.log("world/camera", rr.Transform3D(translation=T_wc[:3, 3], mat3x3=T_wc[:3, :3]), static=True)
    rec.log(
        "world/camera/image",
        rr.Pinhole(image_from_camera=np.asarray(cam.K, dtype=np.float32), resolution=[cam.width, cam.height], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.5),
        static=True,
    )
    kps = prox.load_all_keypoints()  # (T, 25, 3): u, v, confidence
    T = len(kps)
    idx = _indexes(rr, T, prox.fps, base_fps)
    seen = kps[..., 2] > 0
    pts = [kps[t, seen[t], :2].astype(np.float32) for t in range(T)]
    flat = np.concatenate(pts) if any(len(p) for p in pts) else np.zeros((0, 2), np.float32)
    rec.log("world/camera/image/keypoints", rr.Points2D.from_fields(radii=4.0, colors=[(255, 255, 0, 255)]), static=True)
    rec.send_columns("world/camera/image/keypoints", indexes=idx, columns=rr.Points2D.columns(positions=flat).partition([len(p) for p in pts]))
    limbs = [[(a, b) for a, b in BODY25_LIMBS if seen[t, a] and seen[t, b]] for t in range(T)]
    strips = [kps[t, [a, b], :2].astype(np.float32) for t in range(T) for a, b in limbs[t]]
    rec.log("world/camera/image/skeleton", rr.LineStrips2D.from_fields(radii=2.0, colors=[(0, 220, 255, 255)]), static=True)
    rec.send_columns("world/camera/image/skeleton", indexes=idx, columns=rr.LineStrips2D.columns(strips=strips).partition([len(x) for x in limbs]))
    stats.frames["world/camera/image/keypoints"] = T
    if images:
        import cv2

        frame, seconds = timeline(T, prox.fps, base_fps)
        for t in range(0, T, max(1, image_stride)):
            try:
                rgb = prox.read_color(t)
            except Exception as exc:  # noqa: BLE001 - a missing/corrupt frame is skipped, the rest is shown
                log.warning("colour frame %d not shown (%s)", t, exc)
                continue
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
            if ok:
                rec.set_time(FRAME, sequence=int(frame[t]))
                rec.set_time(TIME, duration=float(seconds[t]))
                rec.log("world/camera/image/rgb", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        rec.reset_time()
    return T


def clear_after(rr, rec, entity: str, last_frame: int, fps: float, n_frames: int) -> None:
    """Clear ``entity`` (and below) from frame ``last_frame + 1`` on, when the timeline goes on
    past it: a motion shorter than the others does not stand frozen at its last pose."""
    if last_frame + 1 >= n_frames:
        return
    rec.set_time(FRAME, sequence=int(last_frame + 1))
    rec.set_time(TIME, duration=float((last_frame + 1) / fps))
    rec.log(entity, rr.Clear(recursive=True))
    rec.reset_time()


def blueprint(rr, has_camera: bool):
    """A 3D view of the world beside the camera image (when there is a recording) and the info page."""
    import rerun.blueprint as rrb

    views = [rrb.Spatial3DView(origin="world", name="world (z up, metres)")]
    if has_camera:
        views.append(rrb.Vertical(rrb.Spatial2DView(origin="world/camera/image", name="camera: 2D keypoints"), rrb.TextDocumentView(origin="info", name="info")))
    else:
        views.append(rrb.TextDocumentView(origin="info", name="info"))
    return rrb.Blueprint(rrb.Horizontal(*views, column_shares=[3, 1]), collapse_panels=False)
