"""Motion-clip helpers for the synthesiser: posing, slicing, statistics, a synthetic walk.

All positions are metres in the clip's world frame (z up); ``fps`` frames per second.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS
from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams, pose_motion
from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from lemo_phys.errors import OptionError
from lemo_phys.io.amass import AmassMotion

log = logging.getLogger(__name__)

_J = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
FOOT_JOINTS: tuple[str, ...] = ("left_ankle", "right_ankle", "left_foot", "right_foot")


def root_rest_position(model: BodyModel, betas: np.ndarray) -> np.ndarray:
    """``(3,)`` the root joint's rest position ``j_root_rest(betas)`` (so ``trans + j`` is the root)."""
    params = model.empty_params(1)
    params.betas = torch.as_tensor(np.asarray(betas, dtype=np.float64).reshape(1, -1), dtype=torch.float32)
    with torch.no_grad():
        out = model(params, return_vertices=False)
    return out.joints[0, 0].double().numpy()


def sole_points(model: BodyModel, params: BodyParams) -> np.ndarray:
    """``(T, N, 3)`` points under the feet: Anny's sole contact vertices, else LEMO's foot markers."""
    if model.name == "anny":
        from lemo_phys.body.markers import anny_contact_sets

        sets = anny_contact_sets()
        ids = np.concatenate([sets["left_sole"], sets["right_sole"]])
        return pose_motion(model, params, vertex_ids=ids)[1]
    return pose_motion(model, params, markers=FOOT_CONTACT_MARKERS)[2]


def seat_points(model: BodyModel, params: BodyParams) -> np.ndarray:
    """``(T, N, 3)`` points a seated body rests on: Anny's gluteus set, else the LBUM/RBUM markers."""
    if model.name == "anny":
        from lemo_phys.body.markers import anny_contact_sets

        ids = np.asarray(anny_contact_sets()["gluteus"])
        return pose_motion(model, params, vertex_ids=ids)[1]
    return pose_motion(model, params, markers=("LBUM", "RBUM"))[2]


def clip_floor_height(model: BodyModel, params: BodyParams, fps: float = 30.0) -> float:
    """The clip's floor (metres): the median lowest sole point of its stance frames
    (:func:`lemo_phys.mocap.grounding.floor_height_from_soles`; the 5th percentile of the lowest
    sole point when no foot ever stands still)."""
    from lemo_phys.mocap.grounding import floor_height_from_soles, foot_sole_points

    return floor_height_from_soles(*foot_sole_points(model, params), fps)


def facing_directions(joints: np.ndarray) -> np.ndarray:
    """``(T, 2)`` unit horizontal facing direction per frame: ``(left_hip - right_hip) x z``."""
    lr = joints[:, _J["left_hip"]] - joints[:, _J["right_hip"]]
    f = np.stack([lr[:, 1], -lr[:, 0]], axis=1)
    return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-9)


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or x.shape[0] < 3:
        return x
    k = min(k, x.shape[0])
    pad = np.concatenate([np.repeat(x[:1], k // 2, axis=0), x, np.repeat(x[-1:], k - 1 - k // 2, axis=0)])
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), pad]), axis=0)
    return (c[k:] - c[:-k]) / k


def motion_statistics(joints: np.ndarray, fps: float, floor_z: float = 0.0) -> dict[str, float]:
    """Simple statistics of a motion from its canonical joints ``(T, 22, 3)`` (metres).

    Returns ``root_speed_m_per_s`` (median horizontal pelvis speed, 0.3 s smoothing),
    ``path_length_m``, ``extent_m`` (diagonal of the pelvis's horizontal bounding box),
    ``yaw_change_deg`` (|net heading change|), ``yaw_range_deg``, ``pelvis_height_m``
    (median above ``floor_z``), ``pelvis_min_m`` (2nd percentile), ``pelvis_drop_m`` (90th
    percentile minus the minimum of the smoothed height), ``sit_frame`` (lowest smoothed
    pelvis) and ``feet_at_sit_m`` (lowest foot joint above the floor there).
    """
    joints = np.asarray(joints, dtype=np.float64)
    T = joints.shape[0]
    k = max(1, int(round(0.3 * fps)))
    pelvis = _smooth(joints[:, 0], k)
    step = np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=1) if T > 1 else np.zeros(1)
    speed = step * fps
    heading = np.unwrap(np.arctan2(*facing_directions(joints).T[::-1]))
    z = pelvis[:, 2] - floor_z
    sit = int(np.argmin(z))
    feet = joints[:, [_J[n] for n in FOOT_JOINTS], 2].min(axis=1) - floor_z
    ext = pelvis[:, :2].max(axis=0) - pelvis[:, :2].min(axis=0)
    return {
        "frames": float(T),
        "root_speed_m_per_s": float(np.median(speed)) if T > 1 else 0.0,
        "path_length_m": float(step.sum()),
        "extent_m": float(np.hypot(*ext)),
        "yaw_change_deg": float(abs(math.degrees(heading[-1] - heading[0]))),
        "yaw_range_deg": float(math.degrees(np.ptp(heading))),
        "pelvis_height_m": float(np.median(z)),
        "pelvis_min_m": float(np.percentile(z, 2)),
        "pelvis_drop_m": float(np.percentile(z, 90) - z.min()),
        "sit_frame": float(sit),
        "feet_at_sit_m": float(feet[sit]),
    }


def classify_motion(stats: dict[str, float]) -> str:
    """``sit``, ``turn``, ``walk`` or ``idle`` from :func:`motion_statistics` (first match)."""
    if stats["pelvis_drop_m"] >= 0.3 and stats["pelvis_min_m"] <= 0.7 and stats["feet_at_sit_m"] <= 0.2:
        return "sit"
    if stats["yaw_change_deg"] >= 90.0:
        return "turn"
    if stats["root_speed_m_per_s"] >= 0.5:
        return "walk"
    return "idle"


def synthetic_walk(
    model: BodyModel,
    n_frames: int = 30,
    fps: float = 30.0,
    speed_m_per_s: float = 1.0,
    heading: float = 0.0,
    arm_drop_rad: float = 0.9,
    swing_rad: float = 0.35,
) -> AmassMotion:
    """A simple walking-like motion (legs and arms swinging, body gliding) standing on z = 0.

    Not mocap: for tests, benchmarks and examples. The body walks along its facing
    direction rotated by ``heading`` (radians about z) at ``speed_m_per_s``.
    """
    if n_frames < 1:
        raise OptionError(f"n_frames must be >= 1, got {n_frames}")
    J = model.joint_names
    T = n_frames
    t = np.arange(T) / fps
    phase = 2.0 * math.pi * 0.9 * t
    pose = np.zeros((T, len(J), 3))
    # the rest pose faces the facing_directions() of the zero pose; swing legs about the lateral axis
    params0 = model.empty_params(1)
    with torch.no_grad():
        j0 = model(params0, return_vertices=False).joints.double().numpy()
    face0 = facing_directions(j0)[0]
    fwd3 = np.array([face0[0], face0[1], 0.0])
    side = np.cross(fwd3, [0.0, 0.0, 1.0])
    if "left_hip" in J:
        pose[:, J.index("left_hip")] = np.outer(swing_rad * np.sin(phase), side)
        pose[:, J.index("right_hip")] = np.outer(-swing_rad * np.sin(phase), side)
    if "left_knee" in J:
        pose[:, J.index("left_knee")] = np.outer(-0.5 * swing_rad * (1 - np.cos(phase)), side)
        pose[:, J.index("right_knee")] = np.outer(-0.5 * swing_rad * (1 + np.cos(phase)), side)
    # arms down from the A-pose, swinging in opposition to the legs
    if "left_shoulder" in J:
        pose[:, J.index("left_shoulder")] = np.outer(np.full(T, -arm_drop_rad), fwd3) + np.outer(-0.3 * np.sin(phase), side)
        pose[:, J.index("right_shoulder")] = np.outer(np.full(T, arm_drop_rad), fwd3) + np.outer(0.3 * np.sin(phase), side)
    Rh = axis_angle_to_matrix([0.0, 0.0, heading])
    root = np.tile(matrix_to_axis_angle(Rh), (T, 1))
    direction = Rh @ fwd3
    trans = np.outer(t * speed_m_per_s, direction)
    betas = model.default_betas().double().numpy()[0]
    params = BodyParams(
        torch.as_tensor(root, dtype=torch.float32), torch.as_tensor(trans, dtype=torch.float32),
        torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(betas[None], dtype=torch.float32),
    )  # fmt: skip
    floor = float(np.percentile(sole_points(model, params)[..., 2].min(axis=1), 5))  # gliding feet: no stance to ground on
    trans[:, 2] -= floor
    return AmassMotion(
        trans=trans, root_orient=root, poses=pose.reshape(T, -1), betas=betas, fps=fps, gender="neutral",
        body_model=model.name, joint_names=tuple(J), source="synthetic_walk",
    )  # fmt: skip


__all__ = [
    "FOOT_JOINTS",
    "classify_motion",
    "clip_floor_height",
    "facing_directions",
    "motion_statistics",
    "root_rest_position",
    "seat_points",
    "sole_points",
    "synthetic_walk",
]
