"""The robot placed in the (convex-decomposed) scene: one MuJoCo model for IK, checks and video.

Scene collision geoms are convex hulls named ``scene/...`` in geom group 3 (the floor plane
``floor`` too); the scene's visual mesh is added per label as non-colliding geoms in group 1.
When ``lemo_phys.physics.scene`` (``decompose_scene`` / ``add_scene``, CoACD-based, cached) is
available it is used; otherwise each connected component of the scene mesh becomes one
convex hull (exact for the primitive rooms, conservative for curved furniture).
Metres, world z up; quaternions WXYZ.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.errors import InputFileError
from lemo_phys.physics import CONCAVITY_THRESHOLD
from lemo_phys.retarget.robots import Robot

log = logging.getLogger(__name__)

SCENE_GROUP = 3
SCENE_PREFIX = "scene/"


@dataclass
class World:
    """Compiled robot-in-scene model plus the geom ids the IK and checks need.

    ``robot_geoms`` collision geoms of the robot, ``scene_geoms`` collision geoms of the
    scene (including ``floor``), ``floor_z`` metres.
    """

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    robot_geoms: np.ndarray
    scene_geoms: np.ndarray
    floor_z: float
    decomposition: str

    def surface(self, xy: np.ndarray, z_from: np.ndarray, lift: float = 0.1) -> np.ndarray:
        """Height (m) of the highest scene surface below each point: a ray cast down from
        ``z_from + lift`` at ``xy (N, 2)`` against the scene's visual and collision geoms
        (groups 0-3); ``floor_z`` where nothing is hit."""
        data = mujoco.MjData(self.model)
        data.qpos[:] = self.model.qpos0
        data.qpos[2] -= 1000.0  # the robot far below: rays see only the (static) scene
        mujoco.mj_kinematics(self.model, data)
        groups = np.array([1, 1, 1, 1, 0, 0], np.uint8)
        geomid = np.zeros(1, np.int32)
        out = np.full(len(xy), self.floor_z)
        down = np.array([0.0, 0.0, -1.0])
        for i, (p, z) in enumerate(zip(xy, z_from)):
            start = np.array([p[0], p[1], z + lift])
            d = mujoco.mj_ray(self.model, data, start, down, groups, 1, -1, geomid)
            if d >= 0:
                out[i] = start[2] - d
        return out


def _component_hulls(mesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """Convex hull ``(V, 3), (F, 3)`` of every connected component of ``mesh`` (a SceneMesh)."""
    import trimesh

    tm = mesh.to_trimesh()
    hulls = []
    for comp in tm.split(only_watertight=False):
        pts = np.asarray(comp.vertices, float)
        if len(pts) < 3:
            continue
        ext = pts.max(0) - pts.min(0)
        for k in range(3):  # flat parts (carpets, wall quads): give them 1 cm thickness
            if ext[k] < 1e-3:
                shift = np.zeros(3)
                shift[k] = -0.01
                pts = np.concatenate([pts, pts + shift])
        try:
            hull = trimesh.convex.convex_hull(pts)
        except Exception:  # qhull failure on a degenerate part
            continue
        if hull.volume > 1e-9:
            hulls.append((np.asarray(hull.vertices), np.asarray(hull.faces)))
    return hulls


def _add_hulls(spec: mujoco.MjSpec, hulls, floor_z: float | None) -> None:
    for i, (v, f) in enumerate(hulls):
        mesh = spec.add_mesh()
        mesh.name = f"{SCENE_PREFIX}hull_{i:03d}"
        mesh.uservert = np.asarray(v, np.float32).reshape(-1).tolist()
        mesh.userface = np.asarray(f, np.int32).reshape(-1).tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        g = spec.worldbody.add_geom()
        g.name = f"{SCENE_PREFIX}hull_{i:03d}"
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh.name
        g.group = SCENE_GROUP
        g.contype, g.conaffinity = 1, 1
        g.rgba = [0.6, 0.6, 0.7, 0.0]
    if floor_z is not None:
        g = spec.worldbody.add_geom()
        g.name = "floor"
        g.type = mujoco.mjtGeom.mjGEOM_PLANE
        g.size = [0, 0, 0.05]
        g.pos = [0, 0, floor_z]
        g.group = SCENE_GROUP
        g.contype, g.conaffinity = 1, 1
        g.rgba = [0.5, 0.5, 0.5, 0.0]


def _add_visual(spec: mujoco.MjSpec, mesh) -> None:
    """The scene mesh as non-colliding visual geoms, one per label, coloured by mean vertex colour."""
    labels = list(mesh.labels) if mesh.labels is not None else []
    face_labels = mesh.face_labels if mesh.face_labels is not None else np.zeros(len(mesh.faces), int)
    colors = mesh.vertex_colors
    for lab in np.unique(face_labels):
        faces = mesh.faces[face_labels == lab]
        used, inv = np.unique(faces.reshape(-1), return_inverse=True)
        if len(used) < 4:
            continue
        m = spec.add_mesh()
        m.name = f"{SCENE_PREFIX}visual_{int(lab):03d}"
        m.uservert = mesh.vertices[used].astype(np.float32).reshape(-1).tolist()
        m.userface = inv.reshape(-1, 3).astype(np.int32).reshape(-1).tolist()
        m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        g = spec.worldbody.add_geom()
        name = labels[int(lab)] if int(lab) < len(labels) else str(lab)
        g.name = f"{SCENE_PREFIX}visual/{name}_{int(lab)}"
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = m.name
        g.contype, g.conaffinity = 0, 0
        g.group = 1
        if colors is not None:
            c = np.asarray(colors)[used].mean(axis=0)
            c = c / 255.0 if c.max() > 1.0 else c
            g.rgba = [float(c[0]), float(c[1]), float(c[2]), 1.0]
        else:
            g.rgba = [0.75, 0.72, 0.68, 1.0]


def _add_render_extras(spec: mujoco.MjSpec, with_floor_visual: bool, floor_z: float) -> None:
    light = spec.worldbody.add_light()
    light.name = "retarget/sun"
    light.pos = [0, 0, 6]
    light.dir = [0.2, 0.3, -1]
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.diffuse = [0.7, 0.7, 0.7]
    if with_floor_visual:
        g = spec.worldbody.add_geom()
        g.name = "retarget/floor_visual"
        g.type = mujoco.mjtGeom.mjGEOM_PLANE
        g.size = [10, 10, 0.05]
        g.pos = [0, 0, floor_z]
        g.contype, g.conaffinity = 0, 0
        g.group = 1
        g.rgba = [0.8, 0.8, 0.78, 1]
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.global_.offwidth = 1920
    spec.visual.global_.offheight = 1080


def build_world(robot: Robot, scene_path: str | Path | None = None, floor_z: float = 0.0, threshold: float = CONCAVITY_THRESHOLD) -> World:
    """Robot + scene in one model.

    ``scene_path``: a scene file opened by :func:`lemo_phys.scene.open_scene` (the floor
    plane at its ``floor_z``: the ``.json`` sidecar's, else z = 0), or None for a floor
    plane at ``floor_z`` only. ``threshold``: CoACD's concavity threshold.
    """
    spec = robot.spec.copy() if hasattr(robot.spec, "copy") else robot.spec
    decomposition = "floor"
    if scene_path is not None:
        from lemo_phys.scene import open_scene

        scene = open_scene(scene_path)
        floor_z = float(scene.floor_z)
        try:
            from lemo_phys.physics.scene import add_scene, decompose_scene  # type: ignore[import-not-found]
        except ImportError:
            add_scene = decompose_scene = None
        if decompose_scene is not None:
            convex = decompose_scene(scene.mesh, threshold=threshold)
            add_scene(spec, convex, visual_mesh=None, floor_z=floor_z)
            decomposition = "coacd"
        else:
            _add_hulls(spec, _component_hulls(scene.mesh), floor_z)
            decomposition = "components"
        _add_visual(spec, scene.mesh)
        _add_render_extras(spec, with_floor_visual=False, floor_z=floor_z)
    else:
        _add_hulls(spec, [], floor_z)
        _add_render_extras(spec, with_floor_visual=True, floor_z=floor_z)
    try:
        model = spec.compile()
    except Exception as exc:
        raise InputFileError(f"cannot compile the robot-in-scene model ({exc})") from None
    robot_geoms, scene_geoms = [], []
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        (robot_geoms if model.geom_bodyid[g] > 0 else scene_geoms).append(g)
    log.info("world: %d robot collision geoms, %d scene collision geoms (%s)", len(robot_geoms), len(scene_geoms), decomposition)
    return World(spec, model, np.array(robot_geoms, int), np.array(scene_geoms, int), float(floor_z), decomposition)
