"""One MuJoCo world: the MJCF humanoid plus a convex-decomposed scene.

World z-up, metres, seconds; quaternions wxyz. The humanoid's bodies come first, so the
world's ``qpos[:humanoid.nq]`` is the humanoid's qpos (layout in
:mod:`lemo_phys.physics.qpos`) and the static scene adds no degrees of freedom. Robots can
be attached afterwards with ``spec.attach(robot_spec, prefix="robot/", frame=...)``.
"""

from __future__ import annotations

import logging

import mujoco

from lemo_phys.errors import OptionError
from lemo_phys.physics.humanoid import Humanoid
from lemo_phys.physics import CONCAVITY_THRESHOLD
from lemo_phys.physics.scene import ConvexScene, add_scene
from lemo_phys.scene.mesh import SceneMesh

log = logging.getLogger(__name__)

#: Default physics step, seconds (10 substeps per 30 fps frame).
DEFAULT_TIMESTEP = 1.0 / 300.0


def build_world(
    humanoid: Humanoid | None,
    scene: ConvexScene | None,
    *,
    visual_mesh: SceneMesh | None = None,
    floor_z: float | None = 0.0,
    timestep: float = DEFAULT_TIMESTEP,
    integrator: str = "implicitfast",
) -> mujoco.MjSpec:
    """An :class:`mujoco.MjSpec` with ``humanoid`` (copied; may be None) and ``scene``.

    Args:
        humanoid: from :func:`lemo_phys.physics.humanoid.build_humanoid`, or None.
        scene: collision hulls from :func:`lemo_phys.physics.scene.decompose_scene`, or None
            (then only the floor plane, if ``floor_z`` is given).
        visual_mesh: the full scene mesh, added as non-colliding visual geometry.
        floor_z: height (m) of the floor plane ``floor``; None = no plane.
        timestep: physics step in seconds.
        integrator: MuJoCo integrator name (``euler``, ``implicit``, ``implicitfast``, ``RK4``).
    """
    if not timestep > 0:
        raise OptionError(f"timestep must be > 0 s, got {timestep}")
    names = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
             "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "rk4": mujoco.mjtIntegrator.mjINT_RK4}
    if integrator.lower() not in names:
        raise OptionError(f"unknown integrator {integrator!r}; use one of {sorted(names)}")
    spec = humanoid.spec.copy() if humanoid is not None else mujoco.MjSpec()
    spec.modelname = "lemo_world"
    spec.option.timestep = timestep
    spec.option.integrator = names[integrator.lower()]
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.worldbody.add_light(name="light/top", pos=[0.0, 0.0, 4.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    add_scene(spec, scene, visual_mesh=visual_mesh, floor_z=floor_z)
    return spec


# ---------------------------------------------------------------------- export
def _stl_bytes(vertices, faces) -> bytes:
    """Binary STL of a triangle mesh (metres)."""
    import struct

    import numpy as np

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = v[f].astype(np.float32)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    rec = np.zeros(len(f), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"], rec["v"] = n, tri
    return b"lemo-phys mesh, metres, z-up".ljust(80, b" ") + struct.pack("<I", len(f)) + rec.tobytes()


def externalize_meshes(spec: mujoco.MjSpec, out_dir, assets: str = "assets") -> list:
    """Move every user-vertex mesh of ``spec`` into ``out_dir/assets/<name>.stl`` files.

    The meshes then reference ``<name>.stl`` with ``meshdir="assets"``, so an XML written
    to ``out_dir`` loads with ``mujoco.MjModel.from_xml_path`` and ``dm_control.mjcf``.
    A mesh given by vertices only (no faces) is written as its convex hull. Returns the
    written paths.
    """
    from pathlib import Path

    import numpy as np
    from scipy.spatial import ConvexHull

    from lemo_phys.utils.atomic import write_bytes

    out = Path(out_dir) / assets
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for mesh in spec.meshes:
        verts = np.asarray(mesh.uservert, dtype=np.float64).reshape(-1, 3)
        if len(verts) == 0:
            continue
        faces = np.asarray(mesh.userface, dtype=np.int64).reshape(-1, 3)
        if len(faces) == 0:
            hull = ConvexHull(verts)
            faces = hull.simplices
            centre = verts[hull.vertices].mean(0)
            tri = verts[faces]
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            flip = np.einsum("ij,ij->i", normal, tri.mean(1) - centre) < 0
            faces[flip] = faces[flip][:, ::-1]
        file_name = f"{mesh.name}.stl".replace("/", "_")
        written.append(write_bytes(out / file_name, _stl_bytes(verts, faces)))
        mesh.uservert = []
        mesh.userface = []
        mesh.file = file_name
    spec.meshdir = assets
    return written


#: exported MJCF names write the in-memory names' "/" as this (dm_control reserves "/" for scoping)
EXPORT_NAME_SEPARATOR = "_"
#: a keyframe contact deeper than this (metres) counts as a penetration
KEYFRAME_PENETRATION_TOL_M = 1e-3
#: ``--keyframes`` choices: the first frame only, or every frame of the motion
KEYFRAME_MODES: tuple[str, ...] = ("first", "all")


def export_names(spec: mujoco.MjSpec, separator: str = EXPORT_NAME_SEPARATOR) -> dict[str, str]:
    """Rename every geom, site, light and camera of ``spec`` whose name contains ``/``.

    ``body/pelvis/box`` -> ``body_pelvis_box``, ``contact/l_heel`` -> ``contact_l_heel``,
    ``scene/hull_0003_Sofa`` -> ``scene_hull_0003_Sofa``. These element types are not
    referenced by name elsewhere in the humanoid or scene, so renaming is safe. Returns
    ``{old name: new name}`` of the renamed elements. Raises ``RuntimeError`` when a new name
    collides with an existing one or another element type has ``/`` in its name (a bug).
    """
    mapping: dict[str, str] = {}
    for kind in ("geoms", "sites", "lights", "cameras"):
        elements = list(getattr(spec, kind))
        taken = {e.name for e in elements if e.name and "/" not in e.name}
        for e in elements:
            if not e.name or "/" not in e.name:
                continue
            new = e.name.replace("/", separator)
            if new in taken:
                raise RuntimeError(f"exporting {kind}: {e.name!r} -> {new!r} collides with an existing name")
            taken.add(new)
            mapping[e.name] = new
            e.name = new
    for kind in ("bodies", "joints", "meshes", "materials", "textures", "keys", "sensors", "actuators", "tendons"):
        bad = [e.name for e in getattr(spec, kind) if e.name and "/" in e.name]
        if bad:
            raise RuntimeError(f"exporting: {kind} {bad[:3]} contain '/' (referenced by name; not renamed)")
    return mapping


def standing_lift(humanoid: Humanoid) -> float:
    """Metres to raise the rest pose (pelvis at its rest joint position) so the lowest sole
    site (``contact/...``) is at z = 0."""
    model = humanoid.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    soles = [i for i in range(model.nsite) if model.site(i).name.startswith("contact/")]
    if not soles:
        raise ValueError("the humanoid has no contact/ sole sites; cannot stand it on the floor")
    return float(-min(data.site_xpos[i][2] for i in soles))


def _pelvis(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    return spec.body("pelvis")


def _yaw_quat(quat_wxyz) -> list[float]:
    """wxyz quaternion of the heading (rotation about z) of ``quat_wxyz``."""
    import numpy as np

    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat_wxyz, dtype=np.float64))
    R = m.reshape(3, 3)
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _key_qvel(model: mujoco.MjModel, qpos, fps: float):
    """``(T, nv)`` velocities of ``qpos (T, nq)`` by finite differences (zeros for one frame)."""
    import numpy as np

    T = len(qpos)
    qvel = np.zeros((T, model.nv))
    if T < 2:
        return qvel
    dt = 1.0 / float(fps)
    for t in range(T):
        a, b = (t, t + 1) if t + 1 < T else (t - 1, t)
        mujoco.mj_differentiatePos(model, qvel[t], dt, qpos[a], qpos[b])
    return qvel


def keyframe_contacts(model: mujoco.MjModel, key: int = 0) -> list[tuple[float, str, str]]:
    """``(dist m, geom1, geom2)`` of every contact at keyframe ``key`` after ``mj_forward``."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    return [(float(c.dist), model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]]


def _scan_keyframes(model: mujoco.MjModel, parts, qpos, tol: float, floor_geom: str) -> tuple[list[tuple[str, str]], float]:
    """Over the rows of ``qpos``: the pairs of humanoid parts whose geoms penetrate each other
    deeper than ``tol`` metres, and the deepest penetration (m, >= 0) of the floor plane."""
    data = mujoco.MjData(model)
    names = tuple(parts)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, floor_geom)
    pairs: set[tuple[str, str]] = set()
    floor_depth = 0.0
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_fwdPosition(model, data)
        for c in data.contact[: data.ncon]:
            if floor >= 0 and floor in (c.geom1, c.geom2):
                floor_depth = max(floor_depth, -float(c.dist))
                continue
            if c.dist >= -tol:
                continue
            b1, b2 = model.body(model.geom_bodyid[c.geom1]).name, model.body(model.geom_bodyid[c.geom2]).name
            if b1 in names and b2 in names and b1 != b2:
                pairs.add(tuple(sorted((b1, b2), key=names.index)))  # type: ignore[arg-type]
    return sorted(pairs, key=lambda p: (names.index(p[0]), names.index(p[1]))), floor_depth


def export_mjcf(
    motion_path,
    out_dir,
    scene_path=None,
    geometry: str = "primitives",
    joints: str = "ball",
    model_path=None,
    threshold: float = CONCAVITY_THRESHOLD,
    free_joint: bool = False,
    keyframes: str = "first",
    exact_keyframes: bool = False,
) -> dict:
    """Write ``humanoid.xml``, ``scene.xml`` (+ ``assets/*.stl``) and ``motion_qpos.npz``.

    The files are made for MuJoCo's viewer and dm_control (``docs/physics_model.md``):

    * names without ``/`` (``contact/l_heel`` is written ``contact_l_heel``; the map is the
      npz's ``name_map``), so ``dm_control.mjcf.from_path`` reads them without
      ``escape_separators``;
    * ``humanoid.xml`` stands on z = 0 at its default pose (the pelvis raised by
      :func:`standing_lift`) and has no free joint unless ``free_joint`` (dm_control's
      ``arena.add_free_entity`` adds one on the attachment frame); the free joint, when
      written, is a ``<freejoint>`` (no default class);
    * ``scene.xml`` has the free joint ``root``, qpos0 = the rest pose standing on the floor
      at the first frame's position and heading, and keyframes ``frame<k>`` (qpos + qvel) of
      the first frame (``keyframes="first"``) or of every frame (``"all"``);
    * the keyframes are the motion raised by ``keyframe_lift_m``: the deepest penetration of
      the floor plane over the keyframes (0 when none; e.g. 24-45 mm where the box toes of a
      rolling foot dip below z = 0), so a keyframe stands on the floor instead of starting a
      simulation with a pop. ``exact_keyframes`` writes them unraised. The motion itself
      (``qpos`` in the npz) is never changed;
    * part pairs that penetrate each other deeper than :data:`KEYFRAME_PENETRATION_TOL_M`
      in a keyframe are excluded from self-collision in both files (listed in the npz's
      ``keyframe_excluded_pairs``), so a simulation started from a keyframe does not begin
      with self-penetration; penetration of scene objects (not the floor) at frame 0 is the
      motion's own and is reported (``keyframe_scene_penetration_m``, a warning), not changed.

    Args:
        motion_path: AMASS-style motion npz (read with :func:`lemo_phys.io.amass.read_amass`);
            the body model is rebuilt from its ``body_model`` and ``betas``.
        out_dir: output folder (created).
        scene_path: scene file, opened by :func:`lemo_phys.scene.open_scene` (its floor
            height from the ``.json`` sidecar, else z = 0), or None for a floor plane at z = 0 only.
        geometry, joints: :class:`~lemo_phys.physics.humanoid.HumanoidConfig` choices.
        model_path: folder of SMPL-X model files when the motion uses SMPL-X.
        threshold: CoACD concavity threshold of the scene decomposition
            (default :data:`lemo_phys.physics.CONCAVITY_THRESHOLD`).
        free_joint: write the free joint ``root`` into ``humanoid.xml`` too.
        keyframes: ``"first"`` or ``"all"`` (:data:`KEYFRAME_MODES`).
        exact_keyframes: write the keyframes exactly as the motion's frames (no floor lift).

    Returns:
        ``{"humanoid_xml", "scene_xml", "qpos_npz", "mass_kg", "hulls", "frames", "keyframes",
        "keyframe_excluded_pairs", "keyframe_lift_m", "keyframe_scene_penetration_m", "standing_lift_m"}``.
    """
    import json
    import shutil
    from pathlib import Path

    import numpy as np

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import check_metres, read_amass
    from lemo_phys.physics.humanoid import ROOT_JOINT, HumanoidConfig, build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.utils.atomic import write_npz, write_text

    if keyframes not in KEYFRAME_MODES:
        raise OptionError(f"keyframes must be one of {', '.join(KEYFRAME_MODES)}, got {keyframes!r}")
    motion = check_metres(read_amass(motion_path), str(motion_path))
    kwargs = {} if model_path is None else {"model_path": model_path}
    body = load_body_model(motion.body_model, **kwargs)
    humanoid = build_humanoid(body, motion.betas, HumanoidConfig(geometry=geometry, joints=joints))  # type: ignore[arg-type]
    qpos = motion_to_qpos(humanoid, motion, body)
    fps = float(motion.fps)
    convex, visual, floor_z = None, None, 0.0
    if scene_path is not None:
        from lemo_phys.scene import open_scene

        scene = open_scene(scene_path)
        visual, floor_z = scene.mesh, float(scene.floor_z)
        convex = decompose_scene(visual, threshold=threshold)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "assets").is_dir():
        shutil.rmtree(out / "assets")  # stale meshes of an earlier export

    # the default poses: the rest pose with the lowest sole site on the floor
    lift = standing_lift(humanoid)
    pelvis_pos = np.asarray(humanoid.rest_offsets[0], dtype=np.float64) + [0.0, 0.0, lift]
    world = build_world(humanoid, convex, visual_mesh=visual, floor_z=floor_z)
    root = _pelvis(world)
    root.pos = [float(qpos[0, 0]), float(qpos[0, 1]), float(floor_z + pelvis_pos[2])]  # qpos0 only (free joint)
    root.quat = _yaw_quat(qpos[0, 3:7])
    key_rows = [0] if keyframes == "first" else list(range(len(qpos)))
    # self-penetration at the keyframes: exclude those part pairs (in both files)
    from lemo_phys.physics.scene import FLOOR_GEOM

    extra, floor_depth = _scan_keyframes(world.compile(), humanoid.part_names, qpos[key_rows], KEYFRAME_PENETRATION_TOL_M, FLOOR_GEOM)
    key_lift = 0.0 if exact_keyframes else floor_depth
    hum_spec = humanoid.spec.copy()
    for a, b in extra:
        world.add_exclude(bodyname1=a, bodyname2=b)
        hum_spec.add_exclude(bodyname1=a, bodyname2=b)
    qvel = _key_qvel(world.compile(), qpos, fps)
    for t in key_rows:
        key = world.add_key()
        key.name = f"frame{t}"
        key.time = t / fps
        key.qpos = (qpos[t] + np.r_[0.0, 0.0, key_lift, np.zeros(qpos.shape[1] - 3)]).tolist()
        key.qvel = qvel[t].tolist()

    # humanoid.xml: standing at the origin, free joint optional
    _pelvis(hum_spec).pos = pelvis_pos.tolist()
    free = [j for j in hum_spec.joints if j.name == ROOT_JOINT]
    if not free_joint:
        for j in free:
            hum_spec.delete(j)
        # a root welded to its parent (the world, or dm_control's fixed attachment frame) loses
        # MuJoCo's parent/child contact filter for its children: exclude those pairs explicitly
        for child in _pelvis(hum_spec).bodies:
            hum_spec.add_exclude(bodyname1="pelvis", bodyname2=child.name)
    name_map = export_names(hum_spec)
    name_map.update(export_names(world))
    externalize_meshes(hum_spec, out)
    hum_spec.compiler.degree = False
    humanoid_xml = write_text(out / "humanoid.xml", _freejoint_xml(_xml(hum_spec, out)))
    externalize_meshes(world, out)
    scene_xml = write_text(out / "scene.xml", _freejoint_xml(_xml(world, out)))
    model = mujoco.MjModel.from_xml_path(str(scene_xml))  # fail here, not in the user's loader
    if model.nq < humanoid.nq or model.nkey != len(key_rows):
        raise RuntimeError("exported scene.xml lost humanoid joints or keyframes (bug)")
    contacts = keyframe_contacts(model, 0)
    self_left = [c for c in contacts if c[0] < -KEYFRAME_PENETRATION_TOL_M and not _is_env(c[1]) and not _is_env(c[2])]
    if self_left:
        raise RuntimeError(f"exported scene.xml: frame 0 still self-penetrates {self_left[:3]} (bug)")
    scene_pen = max([-c[0] for c in contacts if _is_env(c[1]) != _is_env(c[2])], default=0.0)
    scene_pen = max(scene_pen, 0.0)
    if scene_pen > KEYFRAME_PENETRATION_TOL_M:
        worst = min((c for c in contacts if _is_env(c[1]) != _is_env(c[2])), key=lambda c: c[0])
        log.warning("keyframe frame0 is %.0f mm deep in the scene (%s / %s); the export keeps the pose as it is "
                    "(lemo-phys physics reports penetration, --refine can fix it)", 1000 * scene_pen, worst[1], worst[2])
    if key_lift > 0.0:
        log.info("scene.xml keyframes raised %.1f mm out of the floor (the deepest floor penetration of the keyframes; "
                 "motion_qpos.npz keeps the motion as it is; --exact-keyframes to write them unraised)", 1000 * key_lift)

    # dm_control: humanoid.xml attached with arena.add_free_entity -> the attachment frame's free joint
    # carries the pelvis body (at pelvis_pos in the frame): frame position = pelvis - R(root) pelvis_pos
    R = np.empty((len(qpos), 9))
    for t in range(len(qpos)):
        mujoco.mju_quat2Mat(R[t], qpos[t, 3:7])
    frame_pos = qpos[:, 0:3] - np.einsum("tij,j->ti", R.reshape(-1, 3, 3), pelvis_pos)
    entity_qpos = np.concatenate([frame_pos, qpos[:, 3:7], qpos[:, 7:]], axis=1)
    qpos_npz = write_npz(out / "motion_qpos.npz", {
        "qpos": qpos,
        "fps": np.array(fps),
        "qpos_layout": np.array(humanoid.qpos_layout()),
        "joint_names": np.array(humanoid.joint_names),
        "body_names": np.array(humanoid.part_names),
        "entity_qpos": entity_qpos,
        "humanoid_pelvis_pos": pelvis_pos,
        "name_map": np.array(json.dumps(name_map, sort_keys=True)),
        "keyframe_excluded_pairs": np.array(extra, dtype=str).reshape(-1, 2),
        "keyframe_lift_m": np.array(key_lift),
        "conventions": np.array(json.dumps({
            "up": "z", "units": "metres", "quaternion_order": "wxyz", "rotation": "quaternion (ball) / radians (hinge3)",
            "fps": fps, "joints": joints, "geometry": geometry, "body_model": motion.body_model,
            "mass_kg": humanoid.mass,
            "qpos_columns": "scene.xml qpos (free joint root first); humanoid.xml qpos == qpos[:, 7:] "
                            + ("(humanoid.xml written with --free-joint: == qpos)" if free_joint else "(no free joint)"),
            "entity_qpos": "humanoid.xml attached with dm_control arena.add_free_entity: the attachment frame's free "
                           "joint (position m, quaternion wxyz) then qpos[:, 7:]",
            "keyframes": f"scene.xml <key name='frame<k>'> for frame {'0' if keyframes == 'first' else '0..T-1'} "
                         "(qpos raised keyframe_lift_m out of the floor, and finite-difference qvel); the whole motion, "
                         "unraised, is 'qpos'",
            "names": f"'/' of lemo-phys names is written '{EXPORT_NAME_SEPARATOR}' (name_map: in-memory -> file)",
            "standing_lift_m": lift,
        })),
    })
    return {
        "humanoid_xml": humanoid_xml, "scene_xml": scene_xml, "qpos_npz": qpos_npz, "mass_kg": humanoid.mass,
        "hulls": 0 if convex is None else len(convex), "frames": int(qpos.shape[0]), "keyframes": len(key_rows),
        "keyframe_excluded_pairs": extra, "keyframe_lift_m": key_lift, "keyframe_scene_penetration_m": scene_pen,
        "standing_lift_m": lift,
    }


def _is_env(geom_name: str) -> bool:
    """An exported scene geom (the floor plane or a ``scene_...`` geom)."""
    from lemo_phys.physics.scene import FLOOR_GEOM, SCENE_PREFIX

    return geom_name == FLOOR_GEOM or geom_name.startswith(SCENE_PREFIX.replace("/", EXPORT_NAME_SEPARATOR))


def _freejoint_xml(xml: str) -> str:
    """``<joint type="free" class="main" .../>`` -> ``<freejoint .../>`` (MuJoCo's shortcut, which
    no default class touches: the same zero damping/armature, and nothing a dm_control
    namespace could leave dangling). Fails on a free joint with other attributes."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    changed = False
    for el in root.iter("joint"):
        if el.get("type") != "free":
            continue
        extra = set(el.attrib) - {"name", "type", "class", "group"}
        if extra or el.get("class", "main") != "main":
            raise RuntimeError(f"free joint {el.get('name')!r} has attributes {sorted(extra)} / class {el.get('class')!r} (bug)")
        el.tag = "freejoint"
        for attr in ("type", "class"):
            el.attrib.pop(attr, None)
        changed = True
    if not changed:
        return xml
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="unicode").replace(" />", "/>") + "\n"


def _xml(spec: mujoco.MjSpec, out_dir) -> str:
    """``spec`` as MJCF text, its relative ``meshdir`` resolved against ``out_dir``."""
    from pathlib import Path

    spec.modelfiledir = str(Path(out_dir).resolve()) + "/"
    spec.compile()
    return spec.to_xml()
