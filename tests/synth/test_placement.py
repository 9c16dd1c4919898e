"""Placing clips in scenes: rigid floor-plane transforms, walk/sit/stand placements, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputError
from lemo_phys.scene.primitives import make_room
from lemo_phys.body.model import pose_motion
from lemo_phys.io.motion import motion_params
from lemo_phys.synth.motion import (
    classify_motion,
    clip_floor_height,
    facing_directions,
    motion_statistics,
    seat_points,
    sole_points,
    synthetic_walk,
)
from lemo_phys.synth.placement import (
    Placement,
    PlacementConfig,
    apply_placement,
    box_distance_xy,
    obstacle_boxes,
    place_motion,
    rotz,
    seat_frame,
)


@pytest.fixture(scope="module")
def walk(anny_model):
    return synthetic_walk(anny_model, 24, speed_m_per_s=1.0)


@pytest.fixture(scope="module")
def room():
    return make_room(5, size=(6.0, 5.0), furniture=("sofa", "table", "chair", "chair"))


@pytest.fixture(scope="module")
def short_walk(anny_model):
    return synthetic_walk(anny_model, 3, speed_m_per_s=1.0, heading=0.3)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    yaw=st.floats(-math.pi, math.pi, allow_nan=False),
    tx=st.floats(-5.0, 5.0, allow_nan=False),
    ty=st.floats(-5.0, 5.0, allow_nan=False),
    tz=st.floats(-1.0, 1.0, allow_nan=False),
)
def test_apply_placement_is_rigid(anny_model, short_walk, yaw, tx, ty, tz):
    pl = Placement(yaw, [tx, ty, tz])
    before = pose_motion(anny_model, motion_params(short_walk, anny_model))[0]
    placed = apply_placement(short_walk, pl, anny_model)
    after = pose_motion(anny_model, motion_params(placed, anny_model))[0]
    # every joint moves by x -> Rz x + t (float32 model: ~1e-5 m)
    np.testing.assert_allclose(after, before @ rotz(yaw).T + [tx, ty, tz], atol=1e-4)
    # joint distances are kept
    d0 = np.linalg.norm(before[:, :, None] - before[:, None], axis=-1)
    d1 = np.linalg.norm(after[:, :, None] - after[:, None], axis=-1)
    np.testing.assert_allclose(d1, d0, atol=1e-4)
    # the floor contact moves with tz only
    f0 = clip_floor_height(anny_model, motion_params(short_walk, anny_model))
    f1 = clip_floor_height(anny_model, motion_params(placed, anny_model))
    assert abs((f1 - f0) - tz) < 1e-4
    # the heading turns by yaw
    h0, h1 = facing_directions(before)[0], facing_directions(after)[0]
    turned = math.atan2(h1[1], h1[0]) - math.atan2(h0[1], h0[0])
    assert abs((turned - yaw + math.pi) % (2 * math.pi) - math.pi) < 1e-4


def test_walk_placement_clear_of_furniture(anny_model, walk, room):
    cfg = PlacementConfig(mode="walk")
    pl = place_motion(walk, room, anny_model, cfg, seed=2)
    assert pl.mode == "walk"
    placed = apply_placement(walk, pl, anny_model)
    joints = pose_motion(anny_model, motion_params(placed, anny_model))[0]
    foot = joints[:, [CANONICAL_JOINTS.index(n) for n in ("pelvis", "left_ankle", "right_ankle", "left_foot", "right_foot")]]
    boxes, _ = obstacle_boxes(room, top_z=2.0)
    assert box_distance_xy(foot.reshape(-1, 3), boxes).min() >= cfg.body_radius_m
    floor = room.object("floor")
    assert (foot[..., :2] > floor.bbox_min[:2]).all() and (foot[..., :2] < floor.bbox_max[:2]).all()
    # feet on the scene floor
    assert abs(clip_floor_height(anny_model, motion_params(placed, anny_model)) - room.floor_z) < 1e-4
    # same seed, same placement; another seed, another one
    again = place_motion(walk, room, anny_model, cfg, seed=2)
    assert again.yaw == pl.yaw and np.array_equal(again.translation, pl.translation)
    other = place_motion(walk, room, anny_model, cfg, seed=3)
    assert (other.yaw, *other.translation) != (pl.yaw, *pl.translation)


def test_walk_too_long_for_room(anny_model):
    long_walk = synthetic_walk(anny_model, 240, speed_m_per_s=1.5)  # 12 m
    with pytest.raises(InputError, match="does not fit"):
        place_motion(long_walk, make_room(1, size=(3.0, 3.0), furniture=("table",)), anny_model, PlacementConfig(mode="walk"))


def _crouch(anny_model, n: int = 45):
    """A clip that goes down into a sitting posture and back up (hips and knees flexed)."""
    from lemo_phys.io.amass import AmassMotion

    base = synthetic_walk(anny_model, n, speed_m_per_s=0.0, swing_rad=0.0)
    J = anny_model.joint_names
    s = np.sin(np.linspace(0.0, math.pi, n)) * 1.45  # 0 -> 1.45 rad -> 0
    poses = base.poses.reshape(n, -1, 3).copy()
    for side in ("left", "right"):
        poses[:, J.index(f"{side}_hip"), 0] = -s  # thigh forward (the body faces -y)
        poses[:, J.index(f"{side}_knee"), 0] = s
    params = motion_params(base, anny_model)
    import torch

    params.body_pose = torch.as_tensor(poses, dtype=torch.float32)
    feet = sole_points(anny_model, params)[..., 2].min(axis=1)
    trans = base.trans.copy()
    trans[:, 2] -= feet - feet[0]  # keep the feet on the floor
    return AmassMotion(trans=trans, root_orient=base.root_orient, poses=poses.reshape(n, -1), betas=base.betas, fps=30.0,
                       gender="neutral", body_model="anny", joint_names=base.joint_names, source="crouch")


def test_sit_placement_on_seat(anny_model, room):
    motion = _crouch(anny_model)
    chair = room.object("chair_0")
    pl = place_motion(motion, room, anny_model, PlacementConfig(mode="sit", target="chair_0"), seed=0)
    assert pl.mode == "sit" and pl.target == "chair_0"
    placed = apply_placement(motion, pl, anny_model)
    glut = seat_points(anny_model, motion_params(placed, anny_model))
    t_s = pl.info["sit_frame"]
    assert abs(glut[t_s, :, 2].min() - chair.seat.height) < 1e-4
    assert chair.seat.contains(glut[t_s, :, :2].mean(axis=0)[None])[0]
    joints = pose_motion(anny_model, motion_params(placed, anny_model))[0]
    face = facing_directions(joints[t_s : t_s + 1])[0]
    np.testing.assert_allclose(face, seat_frame(room, chair).front, atol=1e-3)


def test_strict_seat_refuses_a_seat_of_the_wrong_height(anny_model, room):
    motion = _crouch(anny_model)
    loose = place_motion(motion, room, anny_model, PlacementConfig(mode="sit", target="chair_0"), seed=0)
    gap = abs(loose.info["seat_mismatch_m"])
    ok = place_motion(motion, room, anny_model, PlacementConfig(mode="sit", target="chair_0", strict_seat=True,
                                                               max_seat_mismatch_m=gap + 0.01), seed=0)
    assert ok.target == "chair_0"
    with pytest.raises(InputError, match="no seat matches"):
        place_motion(motion, room, anny_model, PlacementConfig(mode="sit", target="chair_0", strict_seat=True,
                                                               max_seat_mismatch_m=gap * 0.5), seed=0)


def test_auto_mode_and_statistics(anny_model, walk):
    stats = motion_statistics(pose_motion(anny_model, motion_params(walk, anny_model))[0], walk.fps)
    assert classify_motion(stats) == "walk"
    assert 0.8 < stats["root_speed_m_per_s"] < 1.2 and stats["yaw_change_deg"] < 5
    still = synthetic_walk(anny_model, 30, speed_m_per_s=0.0, swing_rad=0.0)
    s2 = motion_statistics(pose_motion(anny_model, motion_params(still, anny_model))[0], 30.0)
    assert classify_motion(s2) == "idle"
    crouch = _crouch(anny_model)
    s3 = motion_statistics(pose_motion(anny_model, motion_params(crouch, anny_model))[0], 30.0)
    assert classify_motion(s3) == "sit" and 15 <= s3["sit_frame"] <= 30
    # a walk that turns by 180 degrees on the spot
    from lemo_phys.io.amass import AmassMotion
    from scipy.spatial.transform import Rotation

    n = 30
    yaw = np.linspace(0.0, math.pi, n)
    turn = AmassMotion(trans=still.trans, root_orient=Rotation.from_euler("z", yaw[:, None]).as_rotvec(), poses=still.poses,
                       betas=still.betas, fps=30.0, gender="neutral", body_model="anny", joint_names=still.joint_names)
    s4 = motion_statistics(pose_motion(anny_model, motion_params(turn, anny_model))[0], 30.0)
    assert classify_motion(s4) == "turn" and abs(s4["yaw_change_deg"] - 180) < 10


def test_stand_placement_beside_furniture(anny_model, room):
    still = synthetic_walk(anny_model, 20, speed_m_per_s=0.0, swing_rad=0.0)
    cfg = PlacementConfig(mode="stand", target="sofa_0")
    pl = place_motion(still, room, anny_model, cfg, seed=1)
    assert pl.mode == "stand" and pl.target == "sofa_0"
    placed = apply_placement(still, pl, anny_model)
    joints = pose_motion(anny_model, motion_params(placed, anny_model))[0]
    sofa = room.object("sofa_0")
    foot = joints[:, [CANONICAL_JOINTS.index(n) for n in ("pelvis", "left_ankle", "right_ankle", "left_foot", "right_foot")]]
    d = box_distance_xy(foot.reshape(-1, 3), np.stack([np.stack([sofa.bbox_min, sofa.bbox_max])]))
    assert cfg.body_radius_m - 1e-6 <= d.min() <= cfg.body_radius_m + cfg.stand_gap_m[1] + 1e-6
    # the person faces the furniture
    face = facing_directions(joints).mean(axis=0)
    to_obj = (sofa.bbox_min[:2] + sofa.bbox_max[:2]) / 2 - joints[:, 0, :2].mean(axis=0)
    assert float(np.dot(face, to_obj)) > 0


def test_seat_frames_of_primitive_rooms(room):
    for obj in room.sittable_objects():
        front = seat_frame(room, obj).front
        np.testing.assert_allclose(front, rotz(obj.yaw)[:2, :2] @ [0.0, 1.0], atol=1e-9)


def test_placement_config_validation():
    with pytest.raises(ConfigError):
        PlacementConfig(mode="fly")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        PlacementConfig(yaw=0.3)
