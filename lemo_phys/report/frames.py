"""A strip of rendered frames of a checked motion, with its contacts drawn.

MuJoCo's offscreen renderer (``MUJOCO_GL=egl``; Mesa's EGL works without a GPU) renders
selected frames of the model posed by ``qpos`` (root quaternion **wxyz**), from a free
camera looking at the centre of mass from the front-left, above. Active contacts found
by the checks are drawn as small spheres: green when the contact is not penetrating,
red when it penetrates; the QP contact force is drawn as a line (1 m per body weight).
Scene geoms of the visual class (group 1) are shown when present, the collision hulls
(group 3) otherwise. World z-up, metres.
"""

from __future__ import annotations

import copy
import io
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

log = logging.getLogger(__name__)

OK_RGBA = np.array([0.1, 0.8, 0.2, 1.0], dtype=np.float32)
PEN_RGBA = np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32)
FORCE_RGBA = np.array([1.0, 0.6, 0.0, 1.0], dtype=np.float32)
#: geom groups a camera ray may hit: 0 (floor), 1 (scene visual), 3 (scene collision); not 2 (body)
_RAY_GROUPS = np.array([1, 1, 0, 1, 0, 0], dtype=np.uint8)


def pick_frames(n_frames: int, count: int, series: dict[str, np.ndarray] | None = None) -> list[int]:
    """``count`` frame indices spread over the motion; the worst penetration frame is
    included when ``series`` has ``penetration_max_m`` with a positive value."""
    count = max(1, min(count, n_frames))
    frames = set(np.linspace(0, n_frames - 1, count).round().astype(int).tolist())
    if series is not None and "penetration_max_m" in series:
        pen = np.asarray(series["penetration_max_m"])
        if pen.size and pen.max() > 0:
            frames.discard(min(frames, key=lambda f: abs(f - int(pen.argmax()))))
            frames.add(int(pen.argmax()))
    return sorted(frames)


def render_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    frames: Sequence[int],
    contacts: Sequence[dict[str, np.ndarray]] | None = None,
    *,
    width: int = 320,
    height: int = 320,
    weight: float | None = None,
    ghost_qpos: np.ndarray | None = None,
    ghost_rgba: Sequence[float] = (0.55, 0.55, 0.6, 0.35),
) -> list[np.ndarray]:
    """Render ``frames`` of ``qpos`` (T, nq) with ``model``; returns (H, W, 3) uint8 images.

    Args:
        model: compiled ``mujoco.MjModel``.
        qpos: (T, nq) trajectory (root quaternion wxyz).
        frames: frame indices to render.
        contacts: per-frame contact records of :class:`~lemo_phys.physics.checks.CheckResult`
            (``points (C,3)``, ``forces (C,3)`` N, ``dist (C,)`` m) to draw, or None.
        width, height: pixels.
        weight: body weight (N) to scale force lines (1 m per body weight); None: no lines.
        ghost_qpos: a second (T, nq) trajectory of the same model drawn at the same frames as
            a translucent body in ``ghost_rgba`` (e.g. the kinematic motion behind its
            simulated one), or None. The camera follows ``qpos``.
        ghost_rgba: colour and opacity of the ghost body.
    """
    import mujoco

    m = copy.deepcopy(model)
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
    static = m.body_weldid[m.geom_bodyid] == 0
    has_visual = bool(np.any(static & (m.geom_group == 1)))
    if has_visual:  # the visual mesh has its own floor: hide planes (z-fighting)
        m.geom_rgba[static & (m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE), 3] = 0.0
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    for g in (0, 1, 2) if has_visual else (0, 1, 2, 3):
        opt.geomgroup[g] = 1
    opt.sitegroup[:] = 0
    d = mujoco.MjData(m)
    d_ghost = mujoco.MjData(m) if ghost_qpos is not None else None
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = 3.2, 225.0, -20.0
    images = []
    renderer = mujoco.Renderer(m, height=height, width=width)
    try:
        for f in frames:
            d.qpos[:] = qpos[f]
            mujoco.mj_forward(m, d)
            root = int(m.jnt_bodyid[0]) if m.njnt else 1
            cam.lookat[:] = d.subtree_com[root]
            cam.azimuth, cam.distance = _free_view(m, d, cam.lookat, cam.elevation, 3.2, root)
            renderer.update_scene(d, camera=cam, scene_option=opt)
            if d_ghost is not None:
                _add_ghost(m, d_ghost, np.asarray(ghost_qpos)[f], opt, renderer.scene, ghost_rgba)
            if contacts is not None and f < len(contacts):
                _draw_contacts(renderer.scene, contacts[f], weight)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    return images


def _add_ghost(m: mujoco.MjModel, d: mujoco.MjData, qpos: np.ndarray, opt: mujoco.MjvOption, scene: mujoco.MjvScene, rgba: Sequence[float]) -> None:
    """Add the moving geoms of ``m`` posed at ``qpos`` to ``scene``, recoloured ``rgba``."""
    import mujoco

    if not np.isfinite(qpos).all():
        return
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    n0 = scene.ngeom
    mujoco.mjv_addGeoms(m, d, opt, mujoco.MjvPerturb(), int(mujoco.mjtCatBit.mjCAT_DYNAMIC), scene)
    col = np.asarray(rgba, dtype=np.float32)
    for i in range(n0, scene.ngeom):
        scene.geoms[i].rgba[:] = col


def _free_view(m: mujoco.MjModel, d: mujoco.MjData, lookat: np.ndarray, elevation: float, distance: float, root: int) -> tuple[float, float]:
    """(azimuth deg, distance m) of a camera looking at ``lookat`` whose line of sight no
    static geom blocks: the azimuth (of 8, front-left first) with the most free space."""
    import mujoco

    best = (225.0, distance, -1.0)
    el = np.deg2rad(elevation)
    geomid = np.zeros(1, dtype=np.int32)
    for az in (225.0, 135.0, 315.0, 45.0, 270.0, 180.0, 0.0, 90.0):
        a = np.deg2rad(az)
        # MuJoCo free camera: forward = (cos el cos az, cos el sin az, sin el); camera sits behind lookat
        back = -np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        hit = mujoco.mj_ray(m, d, np.asarray(lookat, float), back, _RAY_GROUPS, 1, root, geomid)
        if hit >= 0 and m.body_weldid[m.geom_bodyid[geomid[0]]] != 0:
            hit = -1.0  # the body itself: ignore
        free = distance if hit < 0 else min(distance, hit - 0.15)
        if free >= distance - 1e-9:
            return az, distance
        if free > best[2]:
            best = (az, max(free, 0.8), free)
    return best[0], best[1]


def _draw_contacts(scene: mujoco.MjvScene, record: dict[str, np.ndarray], weight: float | None) -> None:
    import mujoco

    pts = np.asarray(record.get("points", np.zeros((0, 3))))
    dist = np.asarray(record.get("dist", np.zeros(len(pts))))
    forces = np.asarray(record.get("forces", np.zeros((len(pts), 3))))
    for p, dd, f in zip(pts, dist, forces):
        if scene.ngeom >= scene.maxgeom - 1:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.015, 0, 0]), p, np.eye(3).reshape(-1), PEN_RGBA if dd < 0 else OK_RGBA)
        scene.ngeom += 1
        if weight and np.linalg.norm(f) > 1e-3 * weight:
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).reshape(-1), FORCE_RGBA)
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 3.0, p, p + f / weight)
            scene.ngeom += 1


def strip_png(images: Sequence[np.ndarray], labels: Sequence[str] | None = None) -> bytes:
    """Images side by side (same size) as PNG bytes, with optional labels drawn top-left."""
    from PIL import Image, ImageDraw

    strip = np.concatenate(list(images), axis=1)
    img = Image.fromarray(strip)
    if labels:
        draw = ImageDraw.Draw(img)
        w = images[0].shape[1]
        for i, text in enumerate(labels):
            draw.rectangle([i * w + 2, 2, i * w + 8 + 7 * len(text), 18], fill=(255, 255, 255))
            draw.text((i * w + 5, 4), text, fill=(0, 0, 0))
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()
