"""One MuJoCo world: the MJCF humanoid plus a convex-decomposed scene.

World z-up, metres, seconds; quaternions wxyz. The humanoid's bodies come first, so the
world's ``qpos[:humanoid.nq]`` is the humanoid's qpos (layout in
:mod:`lemo_phys.physics.qpos`) and the static scene adds no degrees of freedom. Robots can
be attached afterwards with ``spec.attach(robot_spec, prefix="robot/", frame=...)``.
"""

from __future__ import annotations

import mujoco

from lemo_phys.errors import InputError
from lemo_phys.physics.humanoid import Humanoid
from lemo_phys.physics.scene import ConvexScene, add_scene
from lemo_phys.scene.mesh import SceneMesh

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
        raise InputError(f"timestep must be > 0 s, got {timestep}")
    names = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
             "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "rk4": mujoco.mjtIntegrator.mjINT_RK4}
    if integrator.lower() not in names:
        raise InputError(f"unknown integrator {integrator!r}; use one of {sorted(names)}")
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


def export_mjcf(
    motion_path,
    out_dir,
    scene_path=None,
    geometry: str = "primitives",
    joints: str = "ball",
    model_path=None,
    threshold: float = 0.05,
) -> dict:
    """Write ``humanoid.xml``, ``scene.xml`` (+ ``assets/*.stl``) and ``motion_qpos.npz``.

    Args:
        motion_path: AMASS-style motion npz (read with :func:`lemo_phys.io.amass.read_amass`);
            the body model is rebuilt from its ``body_model`` and ``betas``.
        out_dir: output folder (created).
        scene_path: scene mesh (a ``.ply`` with its ``.json`` sidecar gives the floor height
            too) or None for a floor plane at z = 0 only.
        geometry, joints: :class:`~lemo_phys.physics.humanoid.HumanoidConfig` choices.
        model_path: folder of SMPL-X model files when the motion uses SMPL-X.
        threshold: CoACD concavity threshold of the scene decomposition.

    Returns:
        ``{"humanoid_xml", "scene_xml", "qpos_npz", "mass_kg", "hulls", "frames"}``.
    """
    import json
    import shutil
    from pathlib import Path

    import numpy as np

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.physics.humanoid import HumanoidConfig, build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.utils.atomic import write_npz, write_text

    from lemo_phys.io.amass import check_metres

    motion = check_metres(read_amass(motion_path), str(motion_path))
    kwargs = {} if model_path is None else {"model_path": model_path}
    body = load_body_model(motion.body_model, **kwargs)
    humanoid = build_humanoid(body, motion.betas, HumanoidConfig(geometry=geometry, joints=joints))  # type: ignore[arg-type]
    qpos = motion_to_qpos(humanoid, motion, body)
    convex, visual, floor_z = None, None, 0.0
    if scene_path is not None:
        scene_path = Path(scene_path)
        if not scene_path.is_file():
            raise InputError(f"{scene_path}: scene file not found")
        if scene_path.suffix.lower() == ".ply" and scene_path.with_suffix(".json").is_file():
            from lemo_phys.scene import load_scene

            scene = load_scene(scene_path)
            visual, floor_z = scene.mesh, float(scene.floor_z)
        else:
            from lemo_phys.scene import load_scene_mesh

            visual = load_scene_mesh(scene_path)
        convex = decompose_scene(visual, threshold=threshold)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "assets").is_dir():
        shutil.rmtree(out / "assets")  # stale meshes of an earlier export
    hum_spec = humanoid.spec.copy()
    externalize_meshes(hum_spec, out)
    hum_spec.compiler.degree = False
    humanoid_xml = write_text(out / "humanoid.xml", _xml(hum_spec, out))
    world = build_world(humanoid, convex, visual_mesh=visual, floor_z=floor_z)
    externalize_meshes(world, out)
    scene_xml = write_text(out / "scene.xml", _xml(world, out))
    model = mujoco.MjModel.from_xml_path(str(scene_xml))  # fail here, not in the user's loader
    if model.nq < humanoid.nq:
        raise InputError("exported scene.xml lost humanoid joints (bug)")
    qpos_npz = write_npz(out / "motion_qpos.npz", {
        "qpos": qpos,
        "fps": np.array(float(motion.fps)),
        "qpos_layout": np.array(humanoid.qpos_layout()),
        "joint_names": np.array(humanoid.joint_names),
        "body_names": np.array(humanoid.part_names),
        "conventions": np.array(json.dumps({
            "up": "z", "units": "metres", "quaternion_order": "wxyz", "rotation": "quaternion (ball) / radians (hinge3)",
            "fps": float(motion.fps), "joints": joints, "geometry": geometry, "body_model": motion.body_model,
            "mass_kg": humanoid.mass, "qpos_columns": "humanoid.xml qpos == scene.xml qpos[:nq]",
        })),
    })
    return {
        "humanoid_xml": humanoid_xml, "scene_xml": scene_xml, "qpos_npz": qpos_npz, "mass_kg": humanoid.mass,
        "hulls": 0 if convex is None else len(convex), "frames": int(qpos.shape[0]),
    }


def _xml(spec: mujoco.MjSpec, out_dir) -> str:
    """``spec`` as MJCF text, its relative ``meshdir`` resolved against ``out_dir``."""
    from pathlib import Path

    spec.modelfiledir = str(Path(out_dir).resolve()) + "/"
    spec.compile()
    return spec.to_xml()
