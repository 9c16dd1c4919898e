"""Stance-foot hold in task space for the simulated humanoid: the legs keep a planted sole still.

Where the *reference's* foot is in stance (one of its sole points within ``ref_height_m`` of the
floor and horizontally slower than ``ref_speed_m_per_s``) and the *simulated* foot is down too (its
lowest sole point within ``sim_height_m`` of the floor), the foot's sole points on the foot body
(heel and ball: sites ``contact/<l|r>_heel``, ``contact/<l|r>_ball``) are held where they stood
when the hold began (their anchors). Per sole point ``i`` the task force is the operational-space
PD

    f = Lambda acc,   acc_i = kp (a_i - p_i) - kd v_i   (horizontal; vertical: ``- kd_z v_i,z`` only)

(``a_i`` the anchor, ``p_i`` / ``v_i`` the point's position and velocity; ``Lambda`` the points'
operational-space inertia under leg torques, the pseudo-inverse of ``J M^-1 J_leg^T``, so the
gains are accelerations and the explicit feedback stays stable on the light foot), clipped per
foot to ``max_force_m_g`` body weights, and the leg joints (hip, knee, ankle of that side) get
``tau = J_leg^T f``: the joint torques that push
the foot with ``f`` against the rest of the body, so the floor's friction, not an outside force,
holds it. No root rows: the task adds no residual. An anchor further than ``max_offset_m`` from its
point is dragged to that distance (a foot that slipped is held where it is, not pulled back far).
A foot whose reference is not in stance, or whose simulated sole is off the floor, gets no torque
and loses its anchor.

Joint-space part (``ik_gain`` > 0, :meth:`StanceFootTask.leg_targets`): the held legs' PD targets
are moved by ``ik_gain`` times the damped least-squares step that, with the *simulated* root and
the target's leg angles, puts the heel and ball on their anchors. The joint PD then holds the
planted foot where it stands instead of pulling it to where the reference's angles put it from a
root that is not the reference's.

Foot-flat part (``flat_gain`` > 0, :meth:`StanceFootTask.flat_targets`): while the reference's
foot is in stance, the ankle's PD target is the joint rotation that gives the foot the
reference's *world* orientation from the *simulated* shank (slerped from the reference's ankle
angle by ``flat_gain``), so the simulated foot lands and stands flat where the reference's does
instead of on one corner of its sole box (a point contact about which it turns and slides).

Conventions: world z-up, metres, seconds, newtons; torques are generalized forces of the
humanoid's dofs (``qfrc``), zero outside the legs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from lemo_phys.errors import ConfigError, InputError

#: per side: the leg's foot body and the sole sites on it that the hold acts on
FOOT_SITES: dict[str, tuple[str, tuple[str, ...]]] = {
    "left": ("left_ankle", ("contact/l_heel", "contact/l_ball")),
    "right": ("right_ankle", ("contact/r_heel", "contact/r_ball")),
}
#: per side: every sole site of the foot (the toes' too), for the "simulated foot is down" gate
SOLE_SITES: dict[str, tuple[str, ...]] = {
    "left": ("contact/l_heel", "contact/l_ball", "contact/l_toe"),
    "right": ("contact/r_heel", "contact/r_ball", "contact/r_toe"),
}


@dataclass(frozen=True)
class StanceFootConfig:
    """Gains and gates of the stance-foot hold (module doc).

    Attributes:
        kp_per_s2: anchor stiffness of the held points' commanded acceleration, 1/s^2; 0 with the
            dampings 0 and ``ik_gain`` 0: the hold is off.
        kd_per_s: horizontal sole-velocity damping of the commanded acceleration, 1/s (explicit,
            once per physics step: keep ``kd_per_s x timestep`` below 1).
        kd_vertical_per_s: vertical sole-velocity damping, 1/s (damps the foot's bounce on the
            floor; 0: none).
        max_force_m_g: per foot, the task force's norm is clipped to this, body weights.
        max_offset_m: an anchor is kept within this distance of its sole point, m.
        ref_height_m: a reference sole point is down within this height above the floor, m.
        ref_speed_m_per_s: ... and in stance while horizontally slower than this, m/s.
        sim_height_m: the simulated foot is down while its lowest sole point is within this
            height above the floor, m.
        ik_gain: fraction of the leg-target correction applied (0: none, 1: the whole
            damped least-squares step).
        ik_max_rad: the leg-target correction's norm is clipped to this, rad.
        ik_damping_m: damping of the least-squares step, m.
        flat_gain: share of the foot-flat ankle target (0: the reference's ankle angle, 1: the
            reference's world foot orientation from the simulated shank).
        flat_floor: the foot-flat target is the reference foot's heading only (its rotation
            from the rest pose reduced to the turn about the vertical): the sole box, flat at
            rest, lies flat on the floor; False: the reference foot's whole orientation.
    """

    kp_per_s2: float = 0.0
    kd_per_s: float = 0.0
    kd_vertical_per_s: float = 0.0
    max_force_m_g: float = 0.5
    max_offset_m: float = 0.05
    ref_height_m: float = 0.03
    ref_speed_m_per_s: float = 0.1
    sim_height_m: float = 0.02
    ik_gain: float = 0.0
    ik_max_rad: float = 0.3
    ik_damping_m: float = 0.01
    flat_gain: float = 0.0
    flat_floor: bool = False

    def __post_init__(self) -> None:
        for name in ("kp_per_s2", "kd_per_s", "kd_vertical_per_s", "max_force_m_g", "max_offset_m", "ref_height_m", "ref_speed_m_per_s",
                     "sim_height_m", "ik_gain", "ik_max_rad", "ik_damping_m",
                     "flat_gain"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"StanceFootConfig.{name} must be a finite number >= 0, got {v!r}")

    @property
    def active(self) -> bool:
        """True when the hold does anything (a gain > 0)."""
        return self.kp_per_s2 > 0 or self.kd_per_s > 0 or self.kd_vertical_per_s > 0 or self.ik_gain > 0 or self.flat_gain > 0

    def to_json(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def default_config() -> StanceFootConfig:
    """The defaults: the hold off (``docs/tracking.md`` "Round 9")."""
    return StanceFootConfig()


def reference_stance(ref_sole: np.ndarray, fps: float, floor_z_m: float, height_m: float, speed_m_per_s: float) -> np.ndarray:
    """``(T, K)`` reference sole points in stance: within ``height_m`` above the floor and
    horizontally slower than ``speed_m_per_s`` (central differences; one-sided at the ends).
    ``ref_sole`` ``(T, K, 3)`` world, m, z up."""
    low = (ref_sole[..., 2] - floor_z_m) < height_m
    if ref_sole.shape[0] < 2:
        return low
    v = np.linalg.norm(np.gradient(ref_sole[..., :2], axis=0), axis=-1) * fps
    return low & (v < speed_m_per_s)


def _leg_dofs(m: mujoco.MjModel, body: int) -> np.ndarray:
    """The non-free joint dofs between the root and ``body`` (inclusive), sorted."""
    dofs, k = [], body
    while k > 0:
        for j in range(int(m.body_jntadr[k]), int(m.body_jntadr[k]) + int(m.body_jntnum[k])):
            if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE):
                n = 3 if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL) else 1
                dofs += range(int(m.jnt_dofadr[j]), int(m.jnt_dofadr[j]) + n)
        k = int(m.body_parentid[k])
    return np.array(sorted(dofs), dtype=int)


class StanceFootTask:
    """The stance-foot hold of one simulated humanoid along one reference (module doc).

    Args:
        m: the simulated model (humanoid first, its free root at dof 0).
        ref_sole_world: ``(T, K, 3)`` the reference's sole sites (all sites named
            ``contact/...``, in model order), world m.
        site_ids: ``(K,)`` the model ids of those sites.
        fps: frames per second of the reference.
        floor_z_m: floor height, m.
        mass_kg: body mass, kg; gravity_m_per_s2: |g|.
        config: :class:`StanceFootConfig`.

    Attributes:
        ref_in_stance: ``(T, 2)`` bool, the reference's left / right foot in stance per frame.
        anchors: per side, ``(n, 3)`` the held points' anchors (world m) or None (not held).
    """

    def __init__(self, m: mujoco.MjModel, ref_sole_world: np.ndarray, site_ids: np.ndarray, fps: float, floor_z_m: float, mass_kg: float,
                 gravity_m_per_s2: float, config: StanceFootConfig) -> None:  # fmt: skip
        self.cfg = config
        self.floor_z_m = float(floor_z_m)
        self.mass_kg, self.weight = float(mass_kg), float(mass_kg * gravity_m_per_s2)
        names = [m.site(int(s)).name for s in site_ids]
        stance = reference_stance(np.asarray(ref_sole_world, dtype=float), fps, floor_z_m, config.ref_height_m, config.ref_speed_m_per_s)
        self.sides = ("left", "right")
        self.ref_in_stance = np.zeros((stance.shape[0], 2), dtype=bool)
        self.hold_sites: list[np.ndarray] = []
        self.sole_sites: list[np.ndarray] = []
        self.dofs: list[np.ndarray] = []
        for i, side in enumerate(self.sides):
            body_name, held = FOOT_SITES[side]
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body_name)
            missing = [s for s in held + SOLE_SITES[side] if s not in names]
            if b < 0 or missing:
                raise InputError(f"the simulated model lacks the {side} foot ({body_name!r}) or its sole sites {missing}")
            cols = [names.index(s) for s in SOLE_SITES[side]]
            self.ref_in_stance[:, i] = stance[:, cols].any(axis=1)
            self.hold_sites.append(np.array([int(site_ids[names.index(s)]) for s in held], dtype=int))
            self.sole_sites.append(np.array([int(site_ids[c]) for c in cols], dtype=int))
            self.dofs.append(_leg_dofs(m, b))
        self.anchors: list[np.ndarray | None] = [None, None]
        self._jacp = np.zeros((3, m.nv))
        # the ankles: body, parent, joint qpos address (ball joints only)
        self.ankles: list[tuple[int, int, int] | None] = []
        for side in self.sides:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, FOOT_SITES[side][0])
            j = int(m.body_jntadr[b])
            ok = int(m.body_jntnum[b]) == 1 and int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL)
            self.ankles.append((int(b), int(m.body_parentid[b]), int(m.jnt_qposadr[j])) if ok else None)
        self.ref_foot_quat: np.ndarray | None = None

    def set_reference(self, m: mujoco.MjModel, ref_qpos: np.ndarray) -> None:
        """Store the reference's world foot orientations ``(T, 2, 4)`` (wxyz) from its ``(T, nq)``
        qpos, for :meth:`flat_targets`."""
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        rest = [d.xquat[a[0]].copy() if a is not None else None for a in self.ankles]
        out = np.zeros((ref_qpos.shape[0], 2, 4))
        rel, inv, yaw = np.zeros(4), np.zeros(4), np.zeros(4)
        R = np.zeros(9)
        for t, q in enumerate(ref_qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            for i, a in enumerate(self.ankles):
                if a is None:
                    continue
                out[t, i] = d.xquat[a[0]]
                if self.cfg.flat_floor:  # the heading of the rotation from rest, applied to the rest orientation
                    mujoco.mju_negQuat(inv, rest[i])
                    mujoco.mju_mulQuat(rel, d.xquat[a[0]], inv)
                    mujoco.mju_quat2Mat(R, rel)
                    h = math.atan2(R[3], R[0])
                    yaw[:] = [math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)]
                    mujoco.mju_mulQuat(out[t, i], yaw, rest[i])
        self.ref_foot_quat = out

    def held(self, t: int, d: mujoco.MjData) -> list[bool]:
        """Per side: the hold acts at frame ``t`` in state ``d`` (reference in stance, simulated sole down)."""
        t = min(max(int(t), 0), self.ref_in_stance.shape[0] - 1)
        return [bool(self.ref_in_stance[t, i]) and float(d.site_xpos[self.sole_sites[i], 2].min()) - self.floor_z_m < self.cfg.sim_height_m
                for i in range(2)]  # fmt: skip

    def torques(self, m: mujoco.MjModel, d: mujoco.MjData, t: int, update: bool = True) -> np.ndarray:
        """``(nv,)`` the legs' joint torques of the hold at frame ``t`` from state ``d`` (its
        kinematics current). ``update``: set / drag / drop the anchors (the executed steps);
        False: use them as they are (a prediction)."""
        tau = np.zeros(m.nv)
        if not self.cfg.active:
            return tau
        c = self.cfg
        for i, on in enumerate(self.held(t, d)):
            if not on:
                if update:
                    self.anchors[i] = None
                continue
            sites = self.hold_sites[i]
            p = d.site_xpos[sites].copy()
            a = self.anchors[i]
            if a is None:
                a = p.copy()
            off = a - p
            n = np.linalg.norm(off, axis=1, keepdims=True)
            a = p + off * np.minimum(1.0, c.max_offset_m / np.maximum(n, 1e-12))
            if update:
                self.anchors[i] = a
            if not (c.kp_per_s2 > 0 or c.kd_per_s > 0 or c.kd_vertical_per_s > 0):
                continue
            dofs = self.dofs[i]
            J = np.empty((3 * len(sites), m.nv))
            for k, s in enumerate(sites):
                mujoco.mj_jacSite(m, d, self._jacp, None, int(s))
                J[3 * k : 3 * k + 3] = self._jacp
            v = (J @ d.qvel).reshape(-1, 3)
            acc = np.zeros_like(v)  # the points' commanded acceleration, m/s^2
            acc[:, :2] = c.kp_per_s2 * (a[:, :2] - p[:, :2]) - c.kd_per_s * v[:, :2]
            acc[:, 2] = -c.kd_vertical_per_s * v[:, 2]
            # operational-space inertia of the points under leg torques: A = J M^-1 J_leg^T
            J_leg = np.zeros_like(J)
            J_leg[:, dofs] = J[:, dofs]
            MinvJ = np.empty_like(J_leg)
            mujoco.mj_solveM(m, d, MinvJ, J_leg)
            A = J @ MinvJ.T
            f = (np.linalg.pinv(A, rcond=1e-3) @ acc.ravel()).reshape(-1, 3)
            fn = float(np.linalg.norm(f.sum(axis=0)))
            lim = c.max_force_m_g * self.weight
            if fn > lim:
                f *= lim / fn
            tau[dofs] += J[:, dofs].T @ f.ravel()
        return tau

    def leg_targets(self, m: mujoco.MjModel, d: mujoco.MjData, q_target: np.ndarray, t: int, scratch: mujoco.MjData) -> np.ndarray:
        """``q_target`` (nq,) with the held legs' joints moved so that, from the simulated root of
        ``d``, the heel and ball reach their anchors (module doc; ``ik_gain`` of the step, its norm
        clipped to ``ik_max_rad``); a copy, unchanged where no foot is held or has no anchor yet.
        ``scratch``: MjData for the kinematics."""
        c = self.cfg
        out = np.array(q_target, dtype=float, copy=True)
        if c.ik_gain <= 0:
            return out
        on = self.held(t, d)
        sides = [i for i in range(2) if on[i] and self.anchors[i] is not None]
        if not sides:
            return out
        q = out.copy()
        q[:7] = d.qpos[:7]
        scratch.qpos[:] = q
        mujoco.mj_kinematics(m, scratch)
        mujoco.mj_comPos(m, scratch)
        dq = np.zeros(m.nv)
        for i in sides:
            sites, dofs = self.hold_sites[i], self.dofs[i]
            J = np.empty((3 * len(sites), len(dofs)))
            for k, s in enumerate(sites):
                mujoco.mj_jacSite(m, scratch, self._jacp, None, int(s))
                J[3 * k : 3 * k + 3] = self._jacp[:, dofs]
            err = (self.anchors[i] - scratch.site_xpos[sites]).ravel()
            step = J.T @ np.linalg.solve(J @ J.T + c.ik_damping_m**2 * np.eye(len(err)), err)
            n = float(np.linalg.norm(step))
            if n > c.ik_max_rad:
                step *= c.ik_max_rad / n
            dq[dofs] = c.ik_gain * step
        mujoco.mj_integratePos(m, q, dq, 1.0)
        out[7:] = q[7:]
        return out

    def flat_targets(self, m: mujoco.MjModel, d: mujoco.MjData, q_target: np.ndarray, t: int) -> np.ndarray:
        """``q_target`` (nq,) with the ankles of the feet the reference has in stance at frame
        ``t`` turned towards the rotation that, from the simulated shank of ``d`` (kinematics
        current), gives the foot the reference's world orientation (module doc); a copy."""
        out = np.array(q_target, dtype=float, copy=True)
        g = self.cfg.flat_gain
        if g <= 0 or self.ref_foot_quat is None:
            return out
        t = min(max(int(t), 0), self.ref_in_stance.shape[0] - 1)
        base, want = np.zeros(4), np.zeros(4)
        for i, a in enumerate(self.ankles):
            if a is None or not self.ref_in_stance[t, i]:
                continue
            b, parent, qa = a
            mujoco.mju_mulQuat(base, d.xquat[parent], m.body_quat[b])
            inv = np.zeros(4)
            mujoco.mju_negQuat(inv, base)
            mujoco.mju_mulQuat(want, inv, self.ref_foot_quat[t, i])
            out[qa : qa + 4] = _slerp(out[qa : qa + 4], want, g)
        return out


def _slerp(qa: np.ndarray, qb: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (wxyz) from ``qa`` (u = 0) to ``qb`` (u = 1)."""
    qb = qb if float(np.dot(qa, qb)) >= 0 else -qb
    dq = np.zeros(4)
    inv = np.zeros(4)
    mujoco.mju_negQuat(inv, qa)
    mujoco.mju_mulQuat(dq, inv, qb)
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, dq, 1.0)
    out = qa.copy()
    mujoco.mju_quatIntegrate(out, v, u)
    mujoco.mju_normalize4(out)
    return out


def level_stance_feet(m: mujoco.MjModel, qpos: np.ndarray, fps: float, floor_z_m: float, ref_height_m: float = 0.03,
                      ref_speed_m_per_s: float = 0.1, iterations: int = 10, damping: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The reference with its stance feet levelled against the humanoid's sole boxes.

    For every frame where a foot stands flat (:func:`reference_stance` true for its heel and its
    ball site, so not a heel strike or a heel-off) the leg
    (hip, knee, ankle) is moved by damped least squares so that the foot body keeps only the
    heading of its rotation from the rest pose (the sole box, level at rest, lies level) and the
    heel and ball sites' midpoint stands on the floor where the reference's is horizontally. The
    root and the other joints are unchanged.

    Args:
        m: the humanoid's model (world), its sole sites named ``contact/...``.
        qpos: ``(T, nq_h)`` reference qpos (root quaternion wxyz).
        fps: frames per second; floor_z_m: floor height, m.
        ref_height_m, ref_speed_m_per_s: the stance test of :func:`reference_stance`.
        iterations: least-squares iterations per foot and frame; damping: their damping.

    Returns:
        ``(qpos_levelled (T, nq_h), levelled (T, 2) bool)``.
    """
    qpos = np.asarray(qpos, dtype=float)
    T, nqh = qpos.shape
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    site_ids = np.array([i for i in range(m.nsite) if m.site(i).name.startswith("contact/")], dtype=int)
    names = [m.site(int(s)).name for s in site_ids]
    sides = []
    for side in ("left", "right"):
        body_name, held = FOOT_SITES[side]
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body_name)
        if b < 0 or any(s not in names for s in held + SOLE_SITES[side]):
            raise InputError(f"the model lacks the {side} foot ({body_name!r}) or its sole sites")
        mid_local = np.mean([m.site_pos[int(site_ids[names.index(s)])] for s in held], axis=0)
        sides.append((b, _leg_dofs(m, b), [names.index(s) for s in SOLE_SITES[side]], [names.index(s) for s in held], mid_local,
                      d.xquat[b].copy()))  # fmt: skip
    full = np.tile(m.qpos0, (T, 1))
    full[:, :nqh] = qpos
    sole = np.empty((T, len(site_ids), 3))
    for t in range(T):
        d.qpos[:] = full[t]
        mujoco.mj_kinematics(m, d)
        sole[t] = d.site_xpos[site_ids]
    stance = reference_stance(sole, fps, floor_z_m, ref_height_m, ref_speed_m_per_s)
    out = full.copy()
    done = np.zeros((T, 2), dtype=bool)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    inv, rel, want, err_q = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3)
    R = np.zeros(9)
    for t in range(T):
        for i, (b, dofs, cols, held_cols, mid_local, rest) in enumerate(sides):
            if not stance[t, held_cols].all():  # heel and ball down: flat-foot stance (not a heel-off)
                continue
            d.qpos[:] = out[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mju_negQuat(inv, rest)
            mujoco.mju_mulQuat(rel, d.xquat[b], inv)
            mujoco.mju_quat2Mat(R, rel)
            h = math.atan2(R[3], R[0])
            mujoco.mju_mulQuat(want, np.array([math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)]), rest)
            goal = np.append(sole[t, held_cols, :2].mean(axis=0), floor_z_m)  # the held sites' midpoint on the floor
            Rw = np.zeros(9)
            mujoco.mju_quat2Mat(Rw, want)
            p_goal = goal - Rw.reshape(3, 3) @ mid_local  # the foot body's origin for that
            for _ in range(iterations):
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                mujoco.mj_jacBody(m, d, jacp, jacr, b)
                mujoco.mju_subQuat(err_q, want, d.xquat[b])  # in the foot's frame
                e = np.concatenate([p_goal - d.xpos[b], d.xmat[b].reshape(3, 3) @ err_q])
                J = np.vstack([jacp[:, dofs], jacr[:, dofs]])
                step = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
                dq = np.zeros(m.nv)
                dq[dofs] = step
                mujoco.mj_integratePos(m, d.qpos, dq, 1.0)
            out[t, 7:] = d.qpos[7:]
            done[t, i] = True
    return out[:, :nqh], done
