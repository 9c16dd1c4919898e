"""Physics check by PD tracking: can the humanoid follow the motion with joint torques alone?

The world model (from :func:`lemo_phys.physics.world.build_world`) is simulated forward
from the motion's first frame. Every non-root degree of freedom of the humanoid gets a PD
torque towards the reference; the free root gets **no** force, so the body only moves
through contacts with the floor/scene -- a motion that needs "ghost" root forces (skating,
floating, leaning on nothing) drifts or falls.

Conventions: world z-up, metres, seconds; qpos layout of :mod:`lemo_phys.physics.qpos`
(root xyz, root quaternion **wxyz**, then ball-joint wxyz quaternions or hinge angles).
Between frames the reference is interpolated along the geodesic
(``mj_differentiatePos``/``mj_integratePos``). The damping part of the PD law is put
into the model's joint damping so the implicit integrator treats it stably.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from tqdm import tqdm

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import OptionError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackingConfig:
    """Thresholds and options of :func:`simulate_tracking`.

    Attributes:
        fall_height_fraction: the body has fallen when the root (pelvis) height above
            ``floor_z`` drops below this fraction of the *reference* root height in the same
            frame (for a standing reference: of the initial height).
        fall_tilt_deg: ... or when the torso's up axis (``spine3`` z axis) tilts more than
            this many degrees beyond the reference's tilt in the same frame.
        floor_z: floor height, metres.
        stop_on_fall: stop simulating at the fall (remaining frames' errors are NaN).
        torque_limit: N m, clip of every applied torque component ``kp * err + kd * qvel_ref``
            (the ``-kd * qvel`` part acts through joint damping and is not clipped; None = unlimited).
        torso_body: body whose z axis defines the torso tilt.
        root_body: body whose height defines the fall.
        progress: show a tqdm bar for long clips (more than 300 frames).
    """

    fall_height_fraction: float = 0.5
    fall_tilt_deg: float = 60.0
    floor_z: float = 0.0
    stop_on_fall: bool = True
    torque_limit: float | None = None
    torso_body: str = "spine3"
    root_body: str = "pelvis"
    progress: bool = True


@dataclass
class TrackingResult:
    """Outcome of :func:`simulate_tracking` (``T`` frames at ``fps``).

    Attributes:
        qpos: ``(T, nq)`` simulated qpos at each frame time (NaN after a stop at a fall).
        joint_error: ``(T,)`` metres, mean distance between simulated and reference
            positions of the humanoid's 22 body origins (= body-model joints).
        root_height: ``(T,)`` metres above ``floor_z`` of the simulated root.
        torso_tilt_deg: ``(T,)`` degrees between the simulated torso up axis and world z.
        fell: whether a fall was detected.
        fall_frame: first fallen frame (None if it did not fall).
        time_to_fall: seconds from the first frame to the fall (None if it did not fall).
        fps: frame rate of the reference.
        seconds: wall-clock time of the simulation.
        torques: ``(T, nu)`` N m, the mean PD torque of each actuated dof per frame.
        dof_names: the actuated dofs (``<joint>`` or ``<joint>[k]`` for ball joints).
    """

    qpos: np.ndarray
    joint_error: np.ndarray
    root_height: np.ndarray
    torso_tilt_deg: np.ndarray
    fell: bool
    fall_frame: int | None
    time_to_fall: float | None
    fps: float
    seconds: float
    torques: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    dof_names: tuple[str, ...] = ()

    def summary(self) -> dict[str, object]:
        """JSON-ready summary (metres, seconds, degrees)."""
        err = self.joint_error[np.isfinite(self.joint_error)]
        return {
            "frames": int(len(self.joint_error)),
            "fps": self.fps,
            "fell": self.fell,
            "fall_frame": self.fall_frame,
            "time_to_fall_s": self.time_to_fall,
            "mean_joint_error_m": float(err.mean()) if len(err) else None,
            "max_joint_error_m": float(err.max()) if len(err) else None,
            "sim_seconds": self.seconds,
        }


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(N, 4)`` wxyz quaternions."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=1)


def _quat_log(q: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors of ``(N, 4)`` wxyz unit quaternions (shortest arc)."""
    q = np.where(q[:, :1] < 0, -q, q)
    v = q[:, 1:]
    s = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 0])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale[:, None]


_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)


class _Layout:
    """Actuated joints of the humanoid inside a world model (ball joints first, then hinges)."""

    def __init__(self, model: mujoco.MjModel, root_body: str) -> None:
        try:
            root_id = model.body(root_body).id
        except KeyError:
            raise ValueError(f"the world model has no body {root_body!r}: build it with build_world(humanoid, ...)") from None
        jtype = [int(t) for t in model.jnt_type]
        free = [j for j in range(model.njnt) if jtype[j] == _FREE and int(model.jnt_bodyid[j]) == root_id]
        if not free:
            raise ValueError(f"body {root_body!r} has no free joint; the humanoid root must be free")
        self.root_qpos = int(model.jnt_qposadr[free[0]])
        sub = {root_id}  # bodies of the root's subtree (parents precede children)
        for b in range(root_id + 1, model.nbody):
            if int(model.body_parentid[b]) in sub:
                sub.add(b)
        joints = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) in sub and jtype[j] != _FREE]
        balls = [j for j in joints if jtype[j] == _BALL]
        hinges = [j for j in joints if jtype[j] in (_HINGE, _SLIDE)]
        self.ball_q = [int(model.jnt_qposadr[j]) for j in balls]
        self.ball_v = [int(model.jnt_dofadr[j]) for j in balls]
        self.hinge_q = [int(model.jnt_qposadr[j]) for j in hinges]
        self.hinge_v = [int(model.jnt_dofadr[j]) for j in hinges]
        self.ball_qidx = (np.array(self.ball_q, dtype=int)[:, None] + np.arange(4)).reshape(-1)
        self.ball_vidx = (np.array(self.ball_v, dtype=int)[:, None] + np.arange(3)).reshape(-1)
        self.dofs = np.concatenate([self.ball_vidx, np.array(self.hinge_v, dtype=int)]).astype(int)
        names: list[str] = []
        for j in balls:
            names += [f"{model.joint(j).name}[{k}]" for k in range(3)]
        names += [model.joint(j).name for j in hinges]
        self.dof_names = tuple(names)
        self.body_ids = np.array([model.body(n).id for n in CANONICAL_JOINTS if _has_body(model, n)])


def _has_body(model: mujoco.MjModel, name: str) -> bool:
    try:
        model.body(name)
        return True
    except KeyError:
        return False


def _gains(value: float | np.ndarray | dict[str, float], layout: _Layout, what: str) -> np.ndarray:
    """Per-actuated-dof gain array from a scalar, an array or a ``{joint name: gain}`` dict."""
    n = len(layout.dofs)
    if isinstance(value, dict):
        out = np.zeros(n)
        for k, name in enumerate(layout.dof_names):
            base = name.split("[")[0]
            part = base if base in value else _part_of_joint(base)
            if part not in value:
                raise OptionError(f"{what}: no gain for joint {part!r}")
            out[k] = value[part]
        return out
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy() if np.ndim(value) == 0 else np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise OptionError(f"{what} must be a scalar, a dict per joint or an array of {n} values, got shape {arr.shape}")
    if np.any(arr < 0) or not np.all(np.isfinite(arr)):
        raise OptionError(f"{what} must be finite and >= 0")
    return arr


#: default stiffness per joint, N m/rad per kg of total humanoid mass (PHC/SMPLSim-like
#: proportions: legs and spine hold the whole body, arms and head little)
KP_PER_KG: dict[str, float] = {
    "left_hip": 20.0, "right_hip": 20.0, "left_knee": 20.0, "right_knee": 20.0,
    "left_ankle": 20.0, "right_ankle": 20.0, "left_foot": 4.0, "right_foot": 4.0,
    "spine1": 20.0, "spine2": 20.0, "spine3": 20.0, "neck": 4.0, "head": 4.0,
    "left_collar": 6.0, "right_collar": 6.0, "left_shoulder": 6.0, "right_shoulder": 6.0,
    "left_elbow": 4.0, "right_elbow": 4.0, "left_wrist": 2.0, "right_wrist": 2.0,
}


def _part_of_joint(name: str) -> str:
    return name[:-2] if name[-2:] in ("_x", "_y", "_z") else name


def default_gains(model: mujoco.MjModel, root_body: str = "pelvis", kd_ratio: float = 0.1) -> tuple[dict[str, float], dict[str, float]]:
    """Mass-scaled PD gains per humanoid joint: ``kp = KP_PER_KG[part] * total mass`` N m/rad
    (4 for unknown joints). The ankles' 20 N m/rad/kg exceeds the
    inverted-pendulum toppling stiffness ``m g h`` (~9 N m/rad/kg at h ~ 0.9 m), so a
    balanced standing pose stays up, ``kd = kd_ratio * kp`` N m s/rad.

    Returns ``(kp, kd)`` as ``{part name: gain}`` (hinge3 joints share their part's gain).
    """
    mass = float(model.body_subtreemass[model.body(root_body).id])
    kp: dict[str, float] = {}
    for j in range(model.njnt):
        if int(model.jnt_type[j]) == _FREE:
            continue
        part = _part_of_joint(model.joint(j).name)
        kp[part] = KP_PER_KG.get(part, 4.0) * mass
    return kp, {k: kd_ratio * v for k, v in kp.items()}


def simulate_tracking(
    world_model: mujoco.MjModel,
    qpos_ref: np.ndarray,
    fps: float,
    kp: float | np.ndarray | dict[str, float] | None = None,
    kd: float | np.ndarray | dict[str, float] | None = None,
    config: TrackingConfig = TrackingConfig(),
) -> TrackingResult:
    """Forward-simulate PD tracking of ``qpos_ref`` from its first frame (no root forces).

    Args:
        world_model: compiled world (humanoid + scene); not modified (a copy is used).
        qpos_ref: ``(T, nq_h)`` reference qpos of the humanoid (``nq_h <= world nq``; the
            humanoid's columns come first in the world, see :mod:`lemo_phys.physics.world`).
        fps: frames per second of the reference.
        kp: N m/rad stiffness: scalar, ``{joint: gain}`` or per-dof array; None =
            :func:`default_gains`.
        kd: N m s/rad damping, same forms; None = :func:`default_gains`.
        config: fall thresholds and options.

    Returns:
        :class:`TrackingResult` with per-frame joint-position error (m), root height,
        torso tilt and the time to fall.
    """
    qpos_ref = np.asarray(qpos_ref, dtype=np.float64)
    if qpos_ref.ndim != 2 or qpos_ref.shape[0] < 2 or qpos_ref.shape[1] > world_model.nq:
        raise ValueError(f"qpos_ref must be (T >= 2, nq <= {world_model.nq}), got {qpos_ref.shape}")
    if not np.all(np.isfinite(qpos_ref)):
        raise ValueError("qpos_ref has non-finite values")
    if not fps > 0:
        raise OptionError(f"fps must be > 0, got {fps}")
    model = copy.deepcopy(world_model)
    layout = _Layout(model, config.root_body)
    if kp is None or kd is None:
        dkp, dkd = default_gains(model, config.root_body)
        kp = dkp if kp is None else kp
        kd = dkd if kd is None else kd
    kp_arr = _gains(kp, layout, "kp")
    kd_arr = _gains(kd, layout, "kd")
    model.dof_damping[layout.dofs] = kd_arr  # implicit damping (stable)
    model.opt.timestep = min(model.opt.timestep, 1.0 / fps)
    substeps = max(1, int(round(1.0 / (fps * model.opt.timestep))))
    model.opt.timestep = 1.0 / (fps * substeps)
    dt = model.opt.timestep
    T, nqh = qpos_ref.shape
    full_ref = np.tile(model.qpos0, (T, 1))
    full_ref[:, :nqh] = qpos_ref
    # reference velocities between frames (geodesic) and reference body positions
    vel_ref = np.zeros((T, model.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(model, vel_ref[t], 1.0 / fps, full_ref[t], full_ref[t + 1])
    vel_ref[-1] = vel_ref[-2]
    ref_data = mujoco.MjData(model)
    torso = model.body(config.torso_body).id if _has_body(model, config.torso_body) else layout.body_ids[0]
    root = model.body(config.root_body).id
    ref_pos = np.empty((T, len(layout.body_ids), 3))
    ref_h = np.empty(T)
    ref_tilt = np.empty(T)
    for t in range(T):
        ref_data.qpos[:] = full_ref[t]
        mujoco.mj_kinematics(model, ref_data)
        ref_pos[t] = ref_data.xpos[layout.body_ids]
        ref_h[t] = ref_data.xpos[root, 2] - config.floor_z
        ref_tilt[t] = np.degrees(np.arccos(np.clip(ref_data.xmat[torso].reshape(3, 3)[2, 2], -1, 1)))

    data = mujoco.MjData(model)
    data.qpos[:] = full_ref[0]
    data.qvel[:] = vel_ref[0]
    mujoco.mj_forward(model, data)
    nb = len(layout.ball_q)
    q_target = np.empty(model.nq)
    qpos_out = np.full((T, model.nq), np.nan)
    err = np.full(T, np.nan)
    height = np.full(T, np.nan)
    tilt = np.full(T, np.nan)
    torques = np.full((T, len(layout.dofs)), np.nan)
    fall_frame = None
    hq = np.array(layout.hinge_q, dtype=int)
    hv = np.array(layout.hinge_v, dtype=int)
    t_start = time.perf_counter()
    bar = tqdm(total=T, desc="PD tracking", unit="frame", disable=not config.progress or T <= 300)

    def record(t: int) -> None:
        qpos_out[t] = data.qpos
        err[t] = float(np.linalg.norm(data.xpos[layout.body_ids] - ref_pos[t], axis=1).mean())
        height[t] = data.xpos[root, 2] - config.floor_z
        tilt[t] = np.degrees(np.arccos(np.clip(data.xmat[torso].reshape(3, 3)[2, 2], -1, 1)))

    record(0)
    for t in range(T - 1):
        tau_sum = np.zeros(len(layout.dofs))
        for s in range(substeps):
            q_target[:] = full_ref[t]
            mujoco.mj_integratePos(model, q_target, vel_ref[t], s * dt)
            tau = np.empty(len(layout.dofs))
            if nb:
                q_cur = data.qpos[layout.ball_qidx].reshape(nb, 4)
                q_des = q_target[layout.ball_qidx].reshape(nb, 4)
                conj = q_cur * np.array([1.0, -1.0, -1.0, -1.0])
                e = _quat_log(_quat_mul(conj, q_des)).reshape(-1)  # local-frame error, rad
                tau[: 3 * nb] = kp_arr[: 3 * nb] * e + kd_arr[: 3 * nb] * vel_ref[t, layout.ball_vidx]
            if len(hq):
                tau[3 * nb:] = kp_arr[3 * nb:] * (q_target[hq] - data.qpos[hq]) + kd_arr[3 * nb:] * vel_ref[t, hv]
            if config.torque_limit is not None:
                np.clip(tau, -config.torque_limit, config.torque_limit, out=tau)
            data.qfrc_applied[:] = 0.0
            data.qfrc_applied[layout.dofs] = tau
            tau_sum += tau
            mujoco.mj_step(model, data)
        torques[t] = tau_sum / substeps
        mujoco.mj_kinematics(model, data)
        record(t + 1)
        bar.update(1)
        if fall_frame is None and (
            height[t + 1] < config.fall_height_fraction * ref_h[t + 1] or tilt[t + 1] - ref_tilt[t + 1] > config.fall_tilt_deg
        ):
            fall_frame = t + 1
            if config.stop_on_fall:
                break
    bar.close()
    seconds = time.perf_counter() - t_start
    result = TrackingResult(
        qpos=qpos_out[:, :nqh],
        joint_error=err,
        root_height=height,
        torso_tilt_deg=tilt,
        fell=fall_frame is not None,
        fall_frame=fall_frame,
        time_to_fall=None if fall_frame is None else fall_frame / fps,
        fps=float(fps),
        seconds=seconds,
        torques=torques,
        dof_names=layout.dof_names,
    )
    log.info("PD tracking of %d frames (%d substeps/frame) in %.2f s: %s", T, substeps, seconds,
             "fell at %.2f s" % result.time_to_fall if result.fell else "no fall")
    return result
