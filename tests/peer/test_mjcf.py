"""The MJCF outputs opened the way dm_control and MuJoCo users open them (issue 19, item 2).

* ``humanoid.xml``: ``dm_control.mjcf.from_path(path)`` (no ``escape_separators``), attached to a
  ``dm_control.locomotion.arenas.floors.Floor()`` arena as a free entity
  (``arena.add_free_entity``) and fixed (``arena.mjcf_model.attach``), compiled with
  ``mjcf.Physics.from_mjcf_model`` and stepped; its default pose stands on the floor.
* ``scene.xml``: ``mujoco.MjModel.from_xml_path`` + ``mj_resetDataKeyframe(model, data, 0)`` +
  ``mj_forward``: no contact deeper than 1 mm; one floor.
* ``robot_scene.xml``: its folder copied elsewhere, with the robot's own files gone, still loads.

World z-up, metres; quaternions wxyz.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.io.amass import read_amass, write_motion_npz
from lemo_phys.physics.humanoid import build_humanoid
from lemo_phys.physics.qpos import motion_to_qpos
from lemo_phys.physics.world import KEYFRAME_PENETRATION_TOL_M, build_world
from lemo_phys.scene import DEMO_SCENE_PLY
from lemo_phys.synth.motion import synthetic_walk

IN_MEMORY_SITES = ("contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe", "contact/l_ball", "contact/r_ball")
EXPORTED_SITES = tuple(s.replace("/", "_") for s in IN_MEMORY_SITES)
SINK_M = 0.03
DEMO_SINK_M = 0.02


def _floor_depth(anny_model, walk) -> float:
    """Metres the in-memory humanoid's first frame of ``walk`` is below the floor (0: not)."""
    hum = build_humanoid(anny_model, walk.betas)
    model = build_world(hum, None, floor_z=0.0).compile()
    data = mujoco.MjData(model)
    data.qpos[:] = motion_to_qpos(hum, walk, anny_model)[0]
    mujoco.mj_fwdPosition(model, data)
    floor = model.geom("floor").id
    return max([-c.dist for c in data.contact[: data.ncon] if floor in (c.geom1, c.geom2)], default=0.0)


def _grounded_walk(anny_model):
    """The synthetic walk raised so that, for this humanoid, its first frame rests on z = 0
    (its box toes dip 24 mm into the floor as synthesised)."""
    walk = synthetic_walk(anny_model, n_frames=20)
    depth = _floor_depth(anny_model, walk)
    trans = walk.trans + np.array([0.0, 0.0, max(depth, 0.0)])
    joints = None if walk.joints is None else walk.joints + np.array([0.0, 0.0, max(depth, 0.0)])
    markers = None if walk.markers is None else walk.markers + np.array([0.0, 0.0, max(depth, 0.0)])
    return dataclasses.replace(walk, trans=trans, joints=joints, markers=markers)


@pytest.fixture(scope="module")
def exported(anny_model, tmp_path_factory) -> Path:
    """``lemo-phys export-mjcf`` of the synthetic walk, ``DEMO_SINK_M`` lower (a motion whose feet
    are in the floor, as fitted motions' often are), in the demo room (defaults: primitives, ball)."""
    tmp = tmp_path_factory.mktemp("peer_mjcf")
    walk = synthetic_walk(anny_model, n_frames=20)
    walk = dataclasses.replace(walk, trans=walk.trans - [0.0, 0.0, DEMO_SINK_M], joints=None, markers=None)
    motion = write_motion_npz(tmp / "walk.npz", walk)
    out = tmp / "export"
    res = CliRunner().invoke(app, ["export-mjcf", str(motion), "--scene", str(DEMO_SCENE_PLY), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def exported_all(anny_model, tmp_path_factory) -> tuple[Path, dict]:
    """Hull geometry, hinge joints, the free joint in humanoid.xml, every frame a keyframe, exact
    (unraised) keyframes of a walk sunk ``SINK_M`` into the floor, no scene (the floor plane only)."""
    from lemo_phys.physics.world import export_mjcf

    tmp = tmp_path_factory.mktemp("peer_mjcf_all")
    walk = _grounded_walk(anny_model)
    sunk = dataclasses.replace(walk, trans=walk.trans - [0.0, 0.0, SINK_M], joints=None, markers=None)
    motion = write_motion_npz(tmp / "sunk.npz", sunk)
    out = tmp / "export"
    res = export_mjcf(motion, out, geometry="hulls", joints="hinge3", free_joint=True, keyframes="all", exact_keyframes=True)
    return out, res


def _names_and_classes(path: Path) -> tuple[list[str], set[str], set[str]]:
    root = ET.parse(path).getroot()
    names = [el.get("name") for el in root.iter() if el.get("name")]
    defined = {el.get("class") for el in root.iter("default") if el.get("class")}
    used = {el.get(a) for el in root.iter() for a in ("class", "childclass") if el.tag != "default" and el.get(a)}
    return names, defined, used


def _floor_arena_physics(model, free: bool):
    from dm_control import composer, mjcf
    from dm_control.locomotion.arenas import floors

    arena = floors.Floor()
    if free:
        arena.add_free_entity(composer.ModelWrapperEntity(model))
    else:
        arena.mjcf_model.attach(model)
    return mjcf.Physics.from_mjcf_model(arena.mjcf_model)


def test_humanoid_xml_attaches_to_a_dm_control_floor_arena_standing(exported: Path) -> None:
    from dm_control import mjcf

    path = exported / "humanoid.xml"
    names, defined, used = _names_and_classes(path)
    assert names and not [n for n in names if "/" in n], "names with '/' need escape_separators"
    assert used <= defined and "main" not in used, f"dangling default classes {used - defined}"
    for free in (True, False):
        model = mjcf.from_path(str(path))  # as a dm_control user loads it: no escape_separators
        assert model.find("joint", "root") is None  # dm_control's add_free_entity adds the free joint
        physics = _floor_arena_physics(model, free)
        assert physics.model.nq == (7 if free else 0) + 4 * 21
        physics.forward()
        sites = [physics.bind(model.find("site", s)).xpos.copy() for s in EXPORTED_SITES]
        pelvis = physics.bind(model.find("body", "pelvis"))
        z0 = float(pelvis.xpos[2])
        # the default pose stands on the floor: the lowest sole site at z = 0, nothing in the floor
        assert abs(min(s[2] for s in sites)) < 1e-3, sites
        assert z0 > 0.7
        assert min([c.dist for c in physics.data.contact], default=0.0) > -KEYFRAME_PENETRATION_TOL_M
        for _ in range(10):
            physics.step()
        assert np.isfinite(physics.data.qpos).all()
        assert abs(float(pelvis.xpos[2]) - z0) < 0.01  # stands: no fall through the floor, no pop


def test_entity_qpos_replays_the_motion_in_dm_control(exported: Path) -> None:
    """``entity_qpos`` poses humanoid.xml attached with add_free_entity exactly as ``qpos`` poses scene.xml."""
    from dm_control import mjcf

    with np.load(exported / "motion_qpos.npz") as z:
        qpos, entity_qpos = z["qpos"], z["entity_qpos"]
        name_map = json.loads(str(z["name_map"]))
        conventions = json.loads(str(z["conventions"]))
    assert entity_qpos.shape == qpos.shape and "add_free_entity" in conventions["entity_qpos"]
    assert {name_map[s] for s in IN_MEMORY_SITES} == set(EXPORTED_SITES)
    assert name_map["body/pelvis/box"] == "body_pelvis_box" and name_map["light/top"] == "light_top"
    model = mjcf.from_path(str(exported / "humanoid.xml"))
    physics = _floor_arena_physics(model, free=True)
    scene = mujoco.MjModel.from_xml_path(str(exported / "scene.xml"))
    data = mujoco.MjData(scene)
    for t in (0, len(qpos) // 2, len(qpos) - 1):
        physics.data.qpos[:] = entity_qpos[t]
        physics.forward()
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(scene, data)
        for body in ("pelvis", "left_wrist", "right_foot", "head"):
            np.testing.assert_allclose(physics.bind(model.find("body", body)).xpos, data.xpos[scene.body(body).id], atol=1e-6)


def test_scene_xml_first_keyframe_has_no_penetration_and_one_floor(exported: Path, anny_model) -> None:
    from dm_control import mjcf

    from lemo_phys.physics.scene import FLOOR_HULL_TOLERANCE_M
    from lemo_phys.scene.scene import category_of

    path = exported / "scene.xml"
    names, defined, used = _names_and_classes(path)
    assert not [n for n in names if "/" in n] and used <= defined and "main" not in used
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nkey >= 1 and model.key(0).name == "frame0"
    with np.load(exported / "motion_qpos.npz") as z:
        qpos = z["qpos"]
        excluded = [tuple(p) for p in z["keyframe_excluded_pairs"]]
        lift = float(z["keyframe_lift_m"])
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    # frame 0, raised out of the floor by its depth there (the walk's own toe dip + DEMO_SINK_M)
    walk = read_amass(exported.parent / "walk.npz")
    assert lift >= DEMO_SINK_M and abs(lift - _floor_depth(anny_model, walk)) < 1e-4
    np.testing.assert_allclose(data.qpos, qpos[0] + np.r_[0, 0, lift, np.zeros(qpos.shape[1] - 3)], atol=1e-5)  # 6 significant digits
    contacts = [(c.dist, model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]]
    floor = model.geom("floor").id
    gap = min(mujoco.mj_geomDistance(model, data, floor, g, 0.5, None) for g in range(model.ngeom) if model.geom_bodyid[g] > 0)
    assert abs(gap) < 1e-4, gap  # raised no more than out of the floor: it touches it
    assert min(c[0] for c in contacts) > -KEYFRAME_PENETRATION_TOL_M, sorted(contacts)[:3]
    # the arms hang into the torso primitives in the walk: those pairs are excluded (and listed)
    assert ("spine1", "left_elbow") in excluded
    # the same frame in the in-memory model (rest-pose exclusions only) does self-penetrate
    hum = build_humanoid(anny_model, walk.betas)
    mem = build_world(hum, None, floor_z=0.0).compile()
    mem_data = mujoco.MjData(mem)
    mem_data.qpos[:] = qpos[0]
    mujoco.mj_fwdPosition(mem, mem_data)
    assert min(c.dist for c in mem_data.contact[: mem_data.ncon]) < -0.01
    assert all(mem.site(s).id >= 0 for s in IN_MEMORY_SITES)  # the in-memory names are unchanged
    # the viewer's reset pose (qpos0): the rest pose standing on the floor where the motion starts
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    soles = [data.site_xpos[model.site(s).id][2] for s in EXPORTED_SITES]
    assert abs(min(soles)) < 1e-3
    np.testing.assert_allclose(data.qpos[:2], qpos[0, :2], atol=1e-5)
    assert min([c.dist for c in data.contact[: data.ncon]], default=0.0) > -KEYFRAME_PENETRATION_TOL_M
    # one floor: the plane; the room's floor hull is not in the file
    planes = [model.geom(i).name for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE]
    assert planes == ["floor"]
    mujoco.mj_kinematics(model, data)
    floor_like = []
    for i in range(model.ngeom):
        name = model.geom(i).name
        if model.geom_type[i] != mujoco.mjtGeom.mjGEOM_MESH or not name.startswith("scene_hull_"):
            continue
        m = model.geom_dataid[i]
        v = model.mesh_vert[model.mesh_vertadr[m]: model.mesh_vertadr[m] + model.mesh_vertnum[m]]
        top = float((v @ data.geom_xmat[i].reshape(3, 3).T + data.geom_xpos[i])[:, 2].max())
        label = name.split("_", 3)[-1]
        if category_of(label) == "floor" and abs(top) <= FLOOR_HULL_TOLERANCE_M:
            floor_like.append(name)
    assert not floor_like, floor_like
    assert len([n for n in names if n.startswith("scene_hull_")]) > 50  # the room's hulls are there
    # dm_control reads the scene too
    assert mjcf.Physics.from_mjcf_model(mjcf.from_path(str(path))).model.nkey == model.nkey


def test_all_keyframes_hinges_hulls_and_free_joint(exported_all: tuple[Path, dict]) -> None:
    from dm_control import composer, mjcf
    from dm_control.locomotion.arenas import floors

    out, res = exported_all
    with np.load(out / "motion_qpos.npz") as z:
        qpos = z["qpos"]
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    assert model.nkey == len(qpos) == res["keyframes"]
    assert [model.key(k).name for k in (0, 5)] == ["frame0", "frame5"]
    np.testing.assert_allclose(model.key_time[5], 5 / 30.0, atol=1e-6)
    np.testing.assert_allclose(model.key_qpos[5], qpos[5], atol=1e-5)  # exact keyframes: the motion's frames
    data = mujoco.MjData(model)
    floor = model.geom("floor").id
    for k in range(model.nkey):
        mujoco.mj_resetDataKeyframe(model, data, k)
        mujoco.mj_forward(model, data)
        own = [c.dist for c in data.contact[: data.ncon] if floor not in (c.geom1, c.geom2)]
        assert min(own, default=0.0) > -KEYFRAME_PENETRATION_TOL_M  # no self-penetration in any keyframe
    # --exact-keyframes: the walk sunk 3 cm stays sunk and the export says so
    assert res["keyframe_lift_m"] == 0.0 and abs(res["keyframe_scene_penetration_m"] - SINK_M) < 2e-3
    # humanoid.xml with --free-joint: a <freejoint> (no default class), standing, loads standalone
    text = (out / "humanoid.xml").read_text()
    assert '<freejoint name="root"/>' in text and 'class="main"' not in text
    hum = mujoco.MjModel.from_xml_path(str(out / "humanoid.xml"))
    assert hum.nq == 7 + 3 * 21 and hum.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert float(hum.dof_damping[:6].max()) == 0.0 and float(hum.dof_armature[:6].max()) == 0.0
    hd = mujoco.MjData(hum)
    mujoco.mj_kinematics(hum, hd)
    assert abs(min(hd.site_xpos[hum.site(s).id][2] for s in EXPORTED_SITES)) < 1e-3
    # hull meshes through dm_control (assets resolved from the XML's folder), on a floor, stepped
    arena = floors.Floor()
    no_free = mjcf.from_path(str(out / "humanoid.xml"))
    no_free.find("joint", "root").remove()
    arena.add_free_entity(composer.ModelWrapperEntity(no_free))
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for _ in range(10):
        physics.step()
    assert np.isfinite(physics.data.qpos).all()


def test_export_mjcf_keyframes_option_is_validated() -> None:
    from lemo_phys.app.commands import physics as commands
    from lemo_phys.physics import world

    assert commands.KEYFRAME_MODES == world.KEYFRAME_MODES
    res = CliRunner().invoke(app, ["export-mjcf", "m.npz", "--out", "o", "--keyframes", "every"])
    assert res.exit_code == 2 and "--keyframes" in res.output


def _robot_with_file_assets(root: Path) -> Path:
    """A copy of dm_control's CMU humanoid whose head carries a mesh from an STL file and a
    material with a PNG texture (robot files as Unitree's ship them: meshdir-relative)."""
    import trimesh
    from PIL import Image

    from lemo_phys.paths import PACKAGE_DATA_DIR

    suite = Path(__import__("dm_control").__file__).parent / "suite"
    mj = root / "mjcf"
    shutil.copytree(suite / "common", mj / "common")
    xml = (suite / "humanoid_CMU.xml").read_text()
    xml = xml.replace('<statistic extent="2" center="0 0 1"/>',
                      '<statistic extent="2" center="0 0 1"/>\n  <compiler meshdir="meshes" texturedir="textures"/>\n'
                      '  <asset>\n    <mesh name="hat" file="parts/hat.stl"/>\n'
                      '    <texture name="hat_tex" type="2d" file="hat.png"/>\n'
                      '    <material name="hat_mat" texture="hat_tex"/>\n  </asset>', 1)
    xml = xml.replace('<body name="head" pos="0 0.09 0">',
                      '<body name="head" pos="0 0.09 0">\n                  <geom name="hat" type="mesh" mesh="hat" material="hat_mat" '
                      'contype="0" conaffinity="0" mass="0.01"/>', 1)
    (mj / "humanoid_CMU_hat.xml").write_text(xml)
    (mj / "meshes" / "parts").mkdir(parents=True)
    trimesh.creation.box(extents=[0.1, 0.1, 0.04]).export(mj / "meshes" / "parts" / "hat.stl")
    (mj / "textures").mkdir()
    Image.fromarray(np.full((8, 8, 3), 200, np.uint8)).save(mj / "textures" / "hat.png")
    text = (PACKAGE_DATA_DIR / "robots" / "cmu_humanoid.yaml").read_text()
    text = text.replace("mjcf: {package: dm_control, file: suite/humanoid_CMU.xml}", "mjcf: mjcf/humanoid_CMU_hat.xml")
    text = text.replace("name: cmu_humanoid", "name: cmu_hat")
    assert "mjcf/humanoid_CMU_hat.xml" in text
    (root / "cmu_hat.yaml").write_text(text)
    return root / "cmu_hat.yaml"


def test_robot_scene_xml_loads_after_its_folder_moves(anny_model, tmp_path: Path) -> None:
    robot_dir = tmp_path / "robot"
    yaml_path = _robot_with_file_assets(robot_dir)
    motion = write_motion_npz(tmp_path / "walk.npz", synthetic_walk(anny_model, n_frames=12))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["retarget", str(motion), "--robot", str(yaml_path), "--scene", str(DEMO_SCENE_PLY), "--out", str(out),
                                   "--no-video", "--no-physics-report"])
    assert res.exit_code == 0, res.output
    compiler = ET.parse(out / "robot_scene.xml").getroot().find("compiler")
    for attr in ("meshdir", "texturedir", "assetdir"):
        assert not Path(compiler.get(attr, "")).is_absolute(), compiler.attrib
    assert (out / "assets" / "parts" / "hat.stl").is_file() and (out / "assets" / "hat.png").is_file()
    # the robot's own files are gone and the output folder is moved: it still loads
    shutil.move(str(robot_dir), str(tmp_path / "robot_gone"))
    moved = tmp_path / "elsewhere" / "capture"
    shutil.copytree(out, moved)
    shutil.rmtree(out)
    model = mujoco.MjModel.from_xml_path(str(moved / "robot_scene.xml"))
    hat = model.geom("hat")
    assert model.mesh_vertnum[hat.dataid[0]] >= 8 and model.ntex >= 1
    assert len([g for g in range(model.ngeom) if model.geom(g).name.startswith("scene/")]) > 50  # in its scene
    with np.load(moved / "robot_motion.npz") as z:
        assert model.nq == z["qpos"].shape[1]
        np.testing.assert_allclose(model.key_qpos[0], z["qpos"][0], atol=1e-5)


def test_robot_scene_xml_of_the_cmu_humanoid_has_no_absolute_paths(anny_model, tmp_path: Path) -> None:
    motion = write_motion_npz(tmp_path / "walk.npz", synthetic_walk(anny_model, n_frames=8))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["retarget", str(motion), "--robot", "cmu_humanoid", "--out", str(out), "--no-video", "--no-physics-report"])
    assert res.exit_code == 0, res.output
    compiler = ET.parse(out / "robot_scene.xml").getroot().find("compiler")
    assert compiler.get("meshdir") is None and compiler.get("texturedir") is None, compiler.attrib
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    assert mujoco.MjModel.from_xml_path(str(moved / "robot_scene.xml")).nkey == 1
