"""Physics checks on a tiny MuJoCo model (capsule body + two box feet on a plane), the
contact QP, the helpers, bad input and speed. Quaternions wxyz."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.physics.checks import CheckConfig, check_motion, finite_difference_qvel_qacc, support_distance
from lemo_phys.physics.contact_qp import ContactFrame, friction_pyramid, solve_contact_forces

SITES = ["contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe"]
FPS = 30.0


def add_toy_body(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    """The toy body of :func:`toy_model` (free capsule 'torso', two box feet with soles at z = 0
    when root z = 0, contact sites at the sole corners) added to ``spec``; returns the body."""
    b = spec.worldbody.add_body(name="torso")
    b.add_freejoint(name="root")
    b.add_geom(name="body/torso", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.12, 0.35, 0], pos=[0, 0, 0.6])
    for side, y in (("l", 0.12), ("r", -0.12)):
        b.add_geom(name=f"body/{side}_foot", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.12, 0.05, 0.03], pos=[0.04, y, 0.03])
        b.add_site(name=f"contact/{side}_heel", pos=[-0.07, y, 0.0])
        b.add_site(name=f"contact/{side}_toe", pos=[0.15, y, 0.0])
    return b


def toy_model(offset_mass: bool = False, with_box: bool = True) -> mujoco.MjModel:
    """Free capsule 'torso' with two box feet (soles at z = 0 when root z = 0), floor plane,
    a static scene box at x = 2; contact sites at the sole corners."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    if with_box:
        spec.worldbody.add_geom(name="scene/box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.2], pos=[2, 0, 0.2])
    b = add_toy_body(spec)
    if offset_mass:
        b.add_geom(name="body/weight", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.15, 0, 0], pos=[0.6, 0, 0.9], density=5000)
    return spec.compile()


def traj(T: int, z: float = 0.0, vx: float = 0.0, x0: float = 0.0) -> np.ndarray:
    q = np.zeros((T, 7))
    q[:, 3] = 1.0  # identity quaternion, wxyz
    q[:, 2] = z
    q[:, 0] = x0 + vx * np.arange(T) / FPS
    return q


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return toy_model()


def test_standing_still_is_plausible(model):
    r = check_motion(model, traj(40), FPS, contact_sites=SITES, claimed_contacts=np.ones((40, 4), bool))
    assert r.ok, r.passed
    assert r.summary["max_penetration_m"] == 0.0
    assert r.summary["median_ghost_force"] < 1e-3
    assert r.summary["median_required_root_force"] == pytest.approx(1.0, abs=1e-6)  # the floor carries the weight
    assert r.series["contact_normal_force"] == pytest.approx(np.ones(40), abs=1e-3)
    assert r.summary["skating_ratio"] == 0.0 and r.summary["unsupported_ratio"] == 0.0
    assert r.summary["quasi_static_frames"] == 40 and r.summary["unbalanced_ratio"] == 0.0
    assert np.allclose(r.series["site_height_m"], 0.0, atol=1e-9)
    assert r.series["ghost_force"].shape == (40,) and r.series["site_speed_m_per_s"].shape == (40, 4)
    assert set(r.details["feet"]) == {"left", "right"}
    assert all(v.status == "pass" for v in r.verdicts.values()) and "plausible" in r.headline()


def test_hovering_needs_a_ghost_force_and_floats(model):
    r = check_motion(model, traj(30, z=0.3), FPS, contact_sites=SITES, claimed_contacts=np.ones((30, 4), bool))
    assert r.summary["median_ghost_force"] == pytest.approx(1.0, abs=1e-6)
    assert r.summary["floating_ratio"] == 1.0 and r.summary["unsupported_ratio"] == 1.0
    assert not r.passed["ghost_force"] and not r.passed["floating"]
    assert np.allclose(r.series["site_height_m"], 0.3, atol=1e-9)
    v = r.verdicts["floating"]
    assert v.status == "fail" and "30.0 cm above" in v.reason
    assert [c.passed for c in v.criteria] == [False, False]
    assert "NOT physically plausible" in r.headline() and "floating" in r.headline()


def test_free_fall_is_not_unsupported(model):
    T = 20
    q = traj(T, z=1.0)
    q[:, 2] = 1.0 - 0.5 * 9.81 * (np.arange(T) / FPS) ** 2  # ballistic
    r = check_motion(model, q, FPS, contact_sites=SITES)
    assert r.summary["unsupported_ratio"] == 0.0
    assert r.summary["median_ghost_force"] < 0.02  # gravity explains the fall


def test_sunk_body_penetrates(model):
    r = check_motion(model, traj(20, z=-0.03), FPS, contact_sites=SITES)
    assert r.summary["mean_penetration_m"] == pytest.approx(0.03, abs=1e-6) and r.summary["mean_contact_penetration_m"] == pytest.approx(0.03, abs=1e-6)
    assert not r.passed["penetration"] and "30 mm deep in the scene on average while touching it" in r.verdicts["penetration"].reason
    assert set(r.details["penetration_by_part"]) == {"torso"}
    assert set(r.details["penetration_by_scene_geom"]) == {"floor"}
    assert r.details["penetration_by_part"]["torso"]["frames"] == 20


def test_walking_into_the_scene_box_penetrates_it(model):
    # feet at x = 1.78 .. 1.88 + body: the box spans x in [1.7, 2.3]
    r = check_motion(model, traj(10, z=0.0, x0=1.8), FPS, contact_sites=SITES)
    assert "scene/box" in r.details["penetration_by_scene_geom"]
    assert r.summary["max_penetration_m"] > 0.1


def test_sliding_feet_skate(model):
    r = check_motion(model, traj(40, vx=0.5), FPS, contact_sites=SITES)
    assert r.summary["skating_ratio"] == 1.0
    assert r.summary["mean_slide_speed_m_per_s"] == pytest.approx(0.5, rel=1e-6)
    assert not r.passed["skating"] and "slide at a median 50 cm/s" in r.verdicts["skating"].reason
    slow = check_motion(model, traj(40, vx=0.05), FPS, contact_sites=SITES)
    assert slow.summary["skating_ratio"] == 0.0 and slow.passed["skating"]


def test_skating_is_geometric_not_claimed(model):
    """A foot that slides on the floor skates whatever the motion's labels claim."""
    r = check_motion(model, traj(40, vx=0.5), FPS, contact_sites=SITES, claimed_contacts=np.zeros((40, 4), bool))
    assert r.summary["skating_ratio"] == 1.0


def test_a_foot_skimming_the_floor_is_not_in_contact(model):
    """A body passing fast over the floor, low for only 2 frames (a swinging foot), does not skate."""
    T = 40
    q = traj(T, vx=2.0)
    q[:, 2] = 0.2
    q[19:21, 2] = 0.005
    r = check_motion(model, q, FPS, contact_sites=SITES)
    assert r.summary["contact_foot_frames"] == 0 and r.summary["skating_ratio"] == 0.0


def test_teleport_of_a_standing_body_needs_a_ghost_burst(model):
    """A 10 cm jump between two frames: smoothing hides it (median ghost force ~0), the
    unsmoothed peak does not; the standing feet slip 10 cm."""
    q = traj(60)
    q[30:, 0] += 0.10
    r = check_motion(model, q, FPS, contact_sites=SITES)
    assert r.summary["median_ghost_force"] < 0.01 and r.summary["skating_ratio"] < 0.1
    assert r.summary["peak_ghost_force"] > 3.0  # 0.1 m / dt^2 = 9 g, less what friction can push
    assert not r.passed["ghost_force"] and "burst" in r.verdicts["ghost_force"].reason
    assert r.summary["max_slip_m"] == pytest.approx(0.10, abs=0.01)


def test_com_outside_support_is_unbalanced_and_needs_torque():
    r = check_motion(toy_model(offset_mass=True), traj(30), FPS, contact_sites=SITES)
    assert r.summary["unbalanced_ratio"] == 1.0 and not r.passed["balance"]
    assert r.summary["median_ghost_torque_m"] > 0.2  # COM ~0.4 m in front of the toes
    assert not r.passed["ghost_force"]


def test_support_distance():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    assert support_distance([0.5, 0.5], square) == pytest.approx(-0.5)
    assert support_distance([2.0, 0.5], square) == pytest.approx(1.0)
    assert support_distance([0.5, 2.0], np.array([[0, 0], [1, 0]], float)) == pytest.approx(2.0)  # segment
    assert support_distance([3.0, 4.0], np.zeros((1, 2))) == pytest.approx(5.0)


def test_finite_differences_are_exact_for_uniform_motion(model):
    T = 30
    q = traj(T, vx=0.7)
    ang = 0.9 * np.arange(T) / FPS  # yaw at 0.9 rad/s
    q[:, 3], q[:, 6] = np.cos(ang / 2), np.sin(ang / 2)
    qvel, qacc = finite_difference_qvel_qacc(model, q, FPS)
    assert np.allclose(qvel[:, 0], 0.7) and np.allclose(qvel[:, 5], 0.9)
    assert np.abs(qacc).max() < 1e-9


def test_contact_qp_friction_cone():
    # one contact at the root origin, normal +z: J_root = [I, 0]
    jac = np.zeros((1, 3, 6))
    jac[0, :, :3] = np.eye(3)
    fr = ContactFrame(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), jac, np.zeros(1, int), np.zeros(1, int), np.zeros(1))
    b = np.array([[0.3, 0.0, 1.0, 0, 0, 0], [2.0, 0.0, 1.0, 0, 0, 0], [0.0, 0.0, -1.0, 0, 0, 0]])
    for solver in ("daqp", "osqp", "qrqp"):
        sol = solve_contact_forces([fr, fr, fr], b, mu=0.8, facets=4, weight=1.0, reg=1e-8, solver=solver)
        assert np.abs(sol.residual[0]).max() < 1e-3  # inside the cone: explained
        # friction limited: the best force is b's projection on the cone edge fx = 0.8 fz
        u = np.array([0.8, 1.0]) / np.hypot(0.8, 1.0)
        proj = (np.array([2.0, 1.0]) @ u) * u
        assert sol.residual[1, [0, 2]] == pytest.approx(proj - [2.0, 1.0], abs=1e-3)
        assert sol.residual[2, 2] == pytest.approx(1.0, abs=1e-3)  # pulling is impossible
        assert sol.forces[2][0, 2] == pytest.approx(0.0, abs=1e-3)
    assert sol.ls_negative_normal[2] == pytest.approx(1.0)
    assert sol.ls_cone_violation[1] == pytest.approx(2.0 - 0.8)


def test_prune_contacts_keeps_the_spread():
    from lemo_phys.physics.checks import prune_contacts

    pts = np.array([[0, 0, 0], [0.01, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0], [5, 5, 5]], float)
    part = np.array([1, 1, 1, 1, 1, 1, 2])
    env = np.zeros(7, int)
    dist = np.array([0.0, -0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    keep = prune_contacts(pts, part, env, dist, 4)
    assert keep == [1, 2, 3, 4, 6]  # deepest + the three far corners; the other pair untouched


def test_friction_pyramid_edges():
    d = friction_pyramid(np.array([[0.0, 0.0, 1.0]]), mu=0.5, facets=8)
    assert d.shape == (1, 8, 3)
    assert np.allclose(d[0, :, 2], 1.0)
    assert np.allclose(np.linalg.norm(d[0, :, :2], axis=1), 0.5)


def test_bad_input(model):
    q = traj(10)
    q[4, 1] = np.nan
    with pytest.raises(InputFileError, match="frame 4"):
        check_motion(model, q, FPS, contact_sites=SITES)
    with pytest.raises(ValueError, match="shape"):
        check_motion(model, np.zeros((10, 5)), FPS)
    with pytest.raises(OptionError, match="contact site"):
        check_motion(model, traj(10), FPS, contact_sites=["nope"])
    with pytest.raises(ValueError, match="claimed_contacts"):
        check_motion(model, traj(10), FPS, contact_sites=SITES, claimed_contacts=np.ones((10, 2), bool))
    fixed = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="free joint"):
        check_motion(fixed, np.zeros((5, 1)), FPS)


def test_json_round_trip(model):
    import json

    r = check_motion(model, traj(12, z=0.3), FPS, contact_sites=SITES, name="hover")
    doc = json.loads(json.dumps(r.to_json()))
    assert doc["name"] == "hover" and doc["conventions"]["quaternion_order"] == "wxyz"
    assert len(doc["series"]["ghost_force"]) == 12
    assert doc["series"]["site_height_m"][0] == pytest.approx([0.3] * 4)
    assert doc["thresholds"]["mu"] == 0.8 and doc["passed"]["floating"] is False
    assert doc["verdicts"]["floating"]["status"] == "fail" and doc["verdicts"]["floating"]["criteria"][0]["unit"] == "%"
    assert doc["headline"].startswith("hover: NOT physically plausible")


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="mu"):
        CheckConfig(mu=float("nan"))
    with pytest.raises(ValueError, match="skate_speed"):
        CheckConfig(skate_speed=-1.0)


def test_scene_floor_hull_is_replaced_by_the_plane():
    """One floor: a scene's floor object at the plane's height is not added as a second support."""
    from lemo_phys.physics.scene import ConvexScene, add_scene

    box = np.array([[x, y, z] for x in (-2, 2) for y in (-2, 2) for z in (-0.1, 0.0)], float)
    table = box * [0.2, 0.2, 1.0] + [0.0, 0.0, 0.8]
    from scipy.spatial import ConvexHull

    hulls = [(b, ConvexHull(b).simplices) for b in (box, table)]
    spec = mujoco.MjSpec()
    add_scene(spec, ConvexScene(hulls, ["FloorB_01_001", "table_1"]), floor_z=0.0)
    names = [g.name for g in spec.geoms]
    assert "floor" in names and not any("FloorB" in n for n in names) and any("table_1" in n for n in names)
    spec2 = mujoco.MjSpec()
    add_scene(spec2, ConvexScene(hulls, ["FloorB_01_001", "table_1"]), floor_z=None)
    assert any("FloorB" in g.name for g in spec2.geoms)  # no plane: the scene's floor stays


def test_hundred_frames_are_fast(model):
    q = traj(100, vx=0.3)
    q[:, 2] = 0.01 * np.sin(np.arange(100) / 5)
    t0 = time.perf_counter()
    check_motion(model, q, FPS, contact_sites=SITES, cfg=CheckConfig(cone_facets=8))
    assert time.perf_counter() - t0 < 5.0


def test_support_on_one_of_several_scene_hulls_is_found_within_the_margin():
    """A body standing 15 mm above one of several scene boxes (no floor plane: the world body's
    geoms share one mid-phase tree, built without the checks' contact margin) is supported, as
    on the plane."""
    spec = mujoco.MjSpec()
    for i, x in enumerate((0.0, 3.0, -3.0, 6.0)):
        spec.worldbody.add_geom(name=f"scene/slab{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[1, 1, 0.1], pos=[x, 0, -0.1])
    add_toy_body(spec)
    slabs = spec.compile()
    r = check_motion(slabs, traj(30, z=0.015), FPS, contact_sites=SITES, claimed_contacts=np.ones((30, 4), bool))
    assert r.summary["median_ghost_force"] < 1e-3, r.summary
    assert r.summary["unsupported_ratio"] == 0.0
