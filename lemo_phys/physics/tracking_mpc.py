"""Sampling-based model-predictive tracking (MPPI over ``mujoco.rollout``) with a budgeted root residual.

Same question as :mod:`lemo_phys.physics.tracking` (can a simulated body perform the motion with
joint torques, and how much extra root force does it need?), but the controller *plans with
MuJoCo's own contact model* instead of feeding back on the root, so the residual it applies is
the one its plans could not do without.

Nominal controller (the colleague's feed-forward, without the root feedback):

* joint torques ``tau_ff + kd v_ref + kp log(q^-1 q_ref)``: ``tau_ff`` the reference inverse
  dynamics minus friction-cone contact forces (:func:`lemo_phys.physics.tracking.reference_feedforward`),
  ``kp``/``kd`` the mass-scaled gains of :class:`~lemo_phys.physics.tracking.TrackingControlConfig`.
  The stiffness acts as a MuJoCo joint spring (``jnt_stiffness``, ``qpos_spring`` = the
  reference at the current frame) plus an open-loop term ``kp log(q_spring^-1 q_ref(t))`` for the
  target's motion within the horizon, so the rollouts are closed-loop PD (``mujoco.rollout``
  only takes open-loop controls); the ``-kd v`` half is MuJoCo joint damping (implicit).
* root residual wrench: the reference's ghost wrench ``tau_ff[:6]`` (``residual_nominal =
  "feedforward"``) or zero (``"zero"``), plus (``root_feedback``) a deterministic dead-band
  feedback computed every physics step from the simulated state, :func:`deadband_root_wrench`:
  ``M_root (kp_r dead(e) + kd_r g de)``, exactly zero while the root stays within
  ``root_tolerance_m`` / ``root_tolerance_rad`` of the reference, the root-inertia-weighted PD
  wrench on the excess beyond it (the least wrench that keeps the root within the tolerance; no
  sampling noise).

Optional stance-leg balance (``balance_gain`` > 0, :mod:`lemo_phys.physics.tracking_balance`): the
legs of the feet in contact add the joint torques that make the ground push the root with
``balance_gain x M_root (kp_r e + kd_r de)`` (the root's whole error), every physics step, inside
the torque limits; the rollouts get the torques of the replan's state over their first frame.

Optional stance-foot hold (``foot_hold_*``, :mod:`lemo_phys.physics.tracking_stance`; off by
default: on the tuning walks it did not plant the simulated feet, ``docs/tracking.md`` "Round 9"):
the legs of the feet the reference has in stance get the task-space PD torques ``J_leg^T f`` that
hold the heel and ball where they touched down, and/or their PD targets are corrected (IK onto the
anchors, a foot-flat ankle target); ``bounce_kd_per_s`` damps the root's vertical velocity error
through the stance legs; ``continuous_plan`` keeps the executed offsets continuous across replans;
``noslip_iterations`` turns on MuJoCo's no-slip pass.

MPC (every ``replan_every_frames`` frames): decision variables are offsets on ``knots`` knots
spanning ``horizon_s`` (linearly interpolated per physics step): joint torque offsets
``kp * delta`` (``delta`` in rad, on the ``offset_parts``) and, with ``plan_residual``, a
residual wrench offset (force and torque, body-weight units; off by default: sampled, it puts
sampling noise of about ``sigma_residual_m_g`` into the residual). ``samples`` perturbations (Gaussian, ``sigma_*``; sample 0 is
the plan itself) are rolled out from the simulated state in parallel (``mujoco.rollout``,
``threads`` threads), costed, and the plan moves to their exponentially weighted mean (MPPI,
temperature ``temperature`` x the cost spread); ``iterations`` rounds per replan. The plan is
warm-started from the previous one shifted by the elapsed time. Cost per rollout, averaged over
the horizon's frames: ``w_body`` mean squared distance of the 22 body origins (m^2) + ``w_root``
squared root position error (m^2) + ``w_root_rot`` squared root orientation error (rad^2) +
``w_root_vel`` squared root velocity error ((m/s)^2); averaged over the steps: ``w_residual``
|residual force| / (m g) + ``w_residual_torque`` |residual torque| / (m g m) (L1: a residual is
used where it buys tracking, not smeared); + ``w_offset`` mean squared offset / sigma. Optional
foot-phase terms (off by default: on the tuning walks they raised the joint error, see
``docs/tracking.md`` "Round 4"): ``w_support`` the mean squared distance of the reference's
support-side ankle and foot bodies (:func:`support_weights`, :func:`support_cost`) and
``w_foot_height`` the squared height error of all four foot bodies, each averaged over the
horizon's frames. ``antithetic`` draws the perturbations in mirrored pairs (:func:`perturbations`).

The executed step applies the plan's first frame with the joint torques clipped to the per-part
limits (the spring force is explicit, so the total ``spring + applied`` is clipped exactly; the
rollouts do not clip) and the residual clipped to the budget. Reported: the applied residual
(mean over each frame's steps), as in :class:`~lemo_phys.physics.tracking.TrackingResult`.

Conventions: world z-up, metres, seconds, newtons; qpos of :mod:`lemo_phys.physics.qpos` (root
xyz, root quaternion **wxyz**, then ball-joint wxyz quaternions). Residual force world frame,
torque root frame (rows 0-2 / 3-5 of the free joint), in body weights.

:func:`track_motion_mpc` is the entry point; ``docs/tracking.md`` has the calibration.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import mujoco
import mujoco.rollout
import numpy as np
from tqdm import tqdm

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking import (
    TrackingControlConfig,
    TrackingRecorder,
    TrackingResult,
    check_tracking_inputs,
    deadband_root_wrench,
    full_mass_matrix,
    prepare_tracking,
)
from lemo_phys.physics.tracking_balance import StanceLegs
from lemo_phys.physics.tracking_stance import StanceFootConfig, StanceFootTask, level_stance_feet

log = logging.getLogger(__name__)

#: the parts whose PD targets the MPC offsets by default (legs and trunk: they move the root
#: through the contacts; arms and head are left to the nominal controller)
DEFAULT_OFFSET_PARTS: tuple[str, ...] = ("hip", "knee", "ankle", "foot", "spine1", "spine2", "spine3")


@dataclass(frozen=True)
class MpcTrackingConfig:
    """Options of :func:`track_motion_mpc` (units in the names; ``docs/tracking.md``).

    Attributes:
        nominal: the nominal controller's gains, torque limits, residual budget, fall rules and
            floor height (``floor_z_m``); its root gains are not used (no root feedback).
        horizon_s: planning horizon, s.
        knots: spline knots over the horizon (>= 2; linear interpolation per physics step).
        samples: rollouts per MPPI iteration (sample 0 is the current plan).
        iterations: MPPI iterations per replan.
        replan_every_frames: replan every this many frames (the plan is executed in between).
        temperature: MPPI temperature, times the standard deviation of the samples' costs.
        offset_parts: parts (without ``left_``/``right_``) whose PD targets get offsets; () none.
        antithetic: draw the perturbations in mirrored pairs (``+eps``, ``-eps``): the same
            rollouts cover the plan's neighbourhood symmetrically (less sampling noise in the
            weighted mean).
        continuous_plan: the first knot (now) is not perturbed: every rollout starts from the
            offsets being executed (the previous plan's continuation), so the applied torques are
            continuous from frame to frame instead of jumping by a fresh perturbation's mean at
            each replan (the jumps make the body bounce on its feet); the later knots are sampled.
        sigma_offset_rad: sampling std of the PD-target offsets, rad (torque ``kp * delta``).
        sigma_residual_m_g: sampling std of the residual force offset, body weights.
        sigma_residual_torque_m_g_m: ... of the residual torque offset, body weight x m.
        residual_nominal: "feedforward" (the reference's ghost wrench) or "zero".
        plan_residual: True: residual wrench offsets are MPPI decision variables (sampled, so
            the applied residual carries sampling noise); False: none are sampled.
        root_feedback: add the deterministic root residual: the root-inertia-weighted PD wrench
            ``M_root (kp_r dead(e) + kd_r g de)`` that closes the part of the simulated root's
            error beyond a tolerance (``dead(e)`` shrinks the position / orientation error vector by
            ``root_tolerance_m`` / ``root_tolerance_rad``; ``g`` ramps the damping in from 0 at the
            tolerance to 1 at twice it), gains ``nominal.kp_root_per_s2`` / ``kd_root_per_s``. Zero
            while the root stays within tolerance: the minimal wrench that keeps it there.
        root_tolerance_m: root position error the residual leaves alone, m.
        root_tolerance_rad: root orientation error the residual leaves alone, rad.
        predict_root_feedback: the rollouts apply the dead-band residual too, open loop, computed
            along the previous replan's best rollout (``mujoco.rollout`` takes no feedback), and
            their cost counts it: the plans avoid needing it.
        balance_gain: stance-leg balance feedback (:mod:`lemo_phys.physics.tracking_balance`):
            the legs of the feet in contact get the joint torques that make the ground push the
            root with ``balance_gain x M_root (kp_r e + kd_r de)`` (the nominal config's root
            gains, the root's whole error to the reference), every physics step, within the
            torque limits; the rollouts get it held over their first frame. 0: off.
        bounce_kd_per_s: vertical bounce damping by the stance legs, 1/s: the legs of the feet in
            contact get the joint torques that make the ground push the root with
            ``m kd (vz_ref - vz)`` (body mass, the root's vertical velocity error), every physics
            step, like ``balance_gain`` (with which it adds up); 0: off.
        w_body: weight of the mean squared body-origin distance, 1/m^2.
        w_root: weight of the squared root position error, 1/m^2.
        w_root_rot: weight of the squared root orientation error, 1/rad^2.
        w_root_vel: weight of the squared root linear velocity error, (s/m)^2.
        w_residual: weight of |residual force| / (m g) (L1).
        w_residual_torque: weight of |residual torque| / (m g m) (L1).
        w_offset: weight of the mean squared offset / sigma.
        w_support: weight of the foot-phase term, 1/m^2: the mean squared distance of the
            simulated ankle and foot bodies of the reference's support side(s) to the reference's
            (:func:`support_weights`), averaged over the horizon's frames like ``w_body``; it
            rewards putting the stance foot down where and when the reference does. 0: off.
        w_foot_height: weight of the foot-height phase term, 1/m^2: the mean squared height
            error of the four ankle and foot bodies (both sides), averaged over the horizon's
            frames: the simulated feet lift and land when the reference's do, wherever the root
            is horizontally. 0: off.
        w_sole_slip: weight of the stance-sole term, (s/m)^2: the mean squared horizontal speed of
            the simulated sole points (sites ``contact/...``) over the horizon's frame pairs where
            both the reference's sole point is down (within ``sole_contact_height_m`` of the floor
            and slower than ``sole_contact_speed_m_per_s`` horizontally at both frames: the
            reference says contact) and the simulated one is within ``sole_contact_height_m`` of
            the floor at both frames, averaged over the horizon's frames like ``w_body``: the
            simulated stance foot holds where the reference's is down, instead of being dragged
            along with the root; a simulated foot in the air is free. 0: off.
        sole_contact_height_m: a sole point is on the floor within this height above it
            (``nominal.floor_z_m``), m.
        sole_contact_speed_m_per_s: a reference sole point on the floor is in contact while its
            horizontal speed (central difference over the frames) stays below this, m/s.
        elliptic_cone: simulate with MuJoCo's elliptic friction cones (False: the model's cone).
        impratio: MuJoCo's ``opt.impratio`` for the simulation (ratio of frictional to normal
            constraint impedance; > 1 makes friction harder, less creep; 0: the model's).
        foot_hold_kp_per_s2: stance-foot hold (:mod:`lemo_phys.physics.tracking_stance`): anchor
            stiffness, 1/s^2 (times the body mass over the held sole points); the legs of the feet
            the reference has in stance and whose simulated sole is down get the joint torques
            ``J_leg^T f`` of the operational-space PD that keeps the heel and ball where they
            stood at touchdown, every physics step; the rollouts get them held over their first
            frame. 0 with the two dampings 0: off.
        foot_hold_kd_per_s: ... horizontal sole-velocity damping, 1/s.
        foot_hold_kd_vertical_per_s: ... vertical sole-velocity damping, 1/s.
        foot_hold_max_force_m_g: ... per foot, the task force's norm at most this, body weights.
        foot_hold_max_offset_m: ... an anchor stays within this of its sole point, m.
        foot_hold_ik: ... fraction of the joint-space correction of the held legs' PD targets
            (:meth:`~lemo_phys.physics.tracking_stance.StanceFootTask.leg_targets`: the heel and
            ball on their anchors from the simulated root), applied to the joint springs every
            frame, so the rollouts see it; 0: off.
        foot_hold_flat: ... share of the foot-flat ankle target while the reference's foot is in
            stance (:meth:`~lemo_phys.physics.tracking_stance.StanceFootTask.flat_targets`: the
            reference's world foot orientation from the simulated shank), on the joint springs
            every frame (the rollouts see it); 0: off.
        foot_hold_flat_floor: ... the foot-flat target keeps only the reference foot's heading
            (the sole box flat on the floor); False: its whole orientation.
        foot_hold_ref_speed_m_per_s: ... a reference sole point within 3 cm of the floor is in
            stance while horizontally slower than this, m/s.
        level_reference_feet: track the reference with its stance feet levelled against the
            sole boxes (:func:`~lemo_phys.physics.tracking_stance.level_stance_feet`: the legs
            moved so that each stance foot's box lies level on the floor), the feed-forward, the
            targets and the joint error included; False: the reference as given.
        noslip_iterations: MuJoCo's ``opt.noslip_iterations`` for the simulation and the rollouts
            (the no-slip post-pass that removes the soft friction constraints' creep: a loaded
            sole within its friction cone stays put); 0: the model's.
        support_tolerance_m: a side is support while its lowest body (ankle or foot) is within
            this height of the reference's lowest foot body, m (both sides in double support).
        timestep_s: physics step, s (rounded to whole steps per frame; 0: the model's).
        threads: rollout threads.
        seed: sampling seed.
    """

    nominal: TrackingControlConfig = field(default_factory=TrackingControlConfig)
    horizon_s: float = 0.3
    knots: int = 3
    samples: int = 64
    iterations: int = 1
    replan_every_frames: int = 1
    temperature: float = 0.3
    offset_parts: tuple[str, ...] = DEFAULT_OFFSET_PARTS
    antithetic: bool = False
    continuous_plan: bool = False
    sigma_offset_rad: float = 0.1
    sigma_residual_m_g: float = 0.05
    sigma_residual_torque_m_g_m: float = 0.01
    residual_nominal: str = "feedforward"
    plan_residual: bool = False
    root_feedback: bool = True
    root_tolerance_m: float = 0.05
    root_tolerance_rad: float = 0.2
    predict_root_feedback: bool = False
    balance_gain: float = 0.0
    bounce_kd_per_s: float = 0.0
    w_body: float = 1000.0
    w_root: float = 1000.0
    w_root_rot: float = 10.0
    w_root_vel: float = 10.0
    w_residual: float = 0.5
    w_residual_torque: float = 0.5
    w_offset: float = 0.01
    w_support: float = 0.0
    support_tolerance_m: float = 0.02
    w_foot_height: float = 0.0
    w_sole_slip: float = 0.0
    sole_contact_height_m: float = 0.03
    sole_contact_speed_m_per_s: float = 0.3
    foot_hold_kp_per_s2: float = 0.0
    foot_hold_kd_per_s: float = 0.0
    foot_hold_kd_vertical_per_s: float = 0.0
    foot_hold_max_force_m_g: float = 0.5
    foot_hold_max_offset_m: float = 0.05
    foot_hold_ref_speed_m_per_s: float = 0.1
    foot_hold_ik: float = 0.0
    foot_hold_flat: float = 0.0
    foot_hold_flat_floor: bool = False
    level_reference_feet: bool = False
    noslip_iterations: int = 0
    elliptic_cone: bool = False
    impratio: float = 0.0
    timestep_s: float = 1.0 / 150.0
    threads: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("horizon_s", "temperature", "sigma_offset_rad", "sigma_residual_m_g", "sigma_residual_torque_m_g_m", "w_body",
                     "w_root", "w_root_rot", "w_root_vel", "w_residual", "w_residual_torque", "w_offset", "timestep_s",
                     "root_tolerance_m", "root_tolerance_rad", "balance_gain", "bounce_kd_per_s", "w_support", "support_tolerance_m",
                     "w_foot_height", "w_sole_slip", "sole_contact_height_m", "sole_contact_speed_m_per_s", "impratio",
                     "foot_hold_kp_per_s2", "foot_hold_kd_per_s", "foot_hold_kd_vertical_per_s", "foot_hold_max_force_m_g",
                     "foot_hold_max_offset_m", "foot_hold_ref_speed_m_per_s", "foot_hold_ik", "foot_hold_flat"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"MpcTrackingConfig.{name} must be a finite number >= 0, got {v!r}")
        if self.horizon_s <= 0:
            raise ConfigError(f"MpcTrackingConfig.horizon_s must be > 0, got {self.horizon_s}")
        for name, lo in (("knots", 2), ("samples", 1), ("iterations", 0), ("replan_every_frames", 1), ("threads", 1),
                        ("noslip_iterations", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= lo):
                raise ConfigError(f"MpcTrackingConfig.{name} must be an integer >= {lo}, got {v!r}")
        if self.residual_nominal not in ("feedforward", "zero"):
            raise ConfigError(f"MpcTrackingConfig.residual_nominal must be 'feedforward' or 'zero', got {self.residual_nominal!r}")

    def stance_foot(self) -> StanceFootConfig:
        """The stance-foot hold's configuration (the ``foot_hold_*`` fields)."""
        return StanceFootConfig(kp_per_s2=self.foot_hold_kp_per_s2, kd_per_s=self.foot_hold_kd_per_s,
                                kd_vertical_per_s=self.foot_hold_kd_vertical_per_s, max_force_m_g=self.foot_hold_max_force_m_g,
                                max_offset_m=self.foot_hold_max_offset_m, ref_speed_m_per_s=self.foot_hold_ref_speed_m_per_s,
                                ik_gain=self.foot_hold_ik, flat_gain=self.foot_hold_flat,
                                flat_floor=self.foot_hold_flat_floor)  # fmt: skip

    def with_floor_z(self, floor_z_m: float) -> MpcTrackingConfig:
        """The same options with the nominal controller's floor height set."""
        return replace(self, nominal=replace(self.nominal, floor_z_m=float(floor_z_m)))

    def to_json(self) -> dict[str, object]:
        d: dict[str, object] = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "nominal"}
        d["offset_parts"] = list(self.offset_parts)
        d["nominal"] = self.nominal.to_json()
        d["controller"] = "mpc"
        return d


def default_config() -> MpcTrackingConfig:
    """The defaults (see ``docs/tracking.md``)."""
    return MpcTrackingConfig()


@dataclass
class MpcTrackingResult(TrackingResult):
    """:class:`~lemo_phys.physics.tracking.TrackingResult` of :func:`track_motion_mpc` plus the
    MPC's bookkeeping (``config`` holds the nominal controller's configuration).

    Attributes:
        mpc_config: the MPC configuration.
        rollouts: rollouts run in all.
        plan_seconds: wall time spent planning (rollouts and costs), s.
        plan_cost: ``(T,)`` cost of the executed plan at each replan (NaN between replans).
    """

    mpc_config: MpcTrackingConfig = field(default_factory=MpcTrackingConfig, repr=False)
    rollouts: int = 0
    plan_seconds: float = 0.0
    plan_cost: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def summary(self) -> dict[str, float | int | bool | str | None]:
        s = super().summary()
        s.update({"controller": "mpc", "rollouts": self.rollouts, "plan_seconds": self.plan_seconds,
                  "median_plan_cost": float(np.nanmedian(self.plan_cost)) if np.isfinite(self.plan_cost).any() else None})  # fmt: skip
        return s


def _quat_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions (..., 4) wxyz, rad."""
    dot = np.abs(np.sum(qa * qb, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def perturbations(rng: np.random.Generator, n: int, knots: int, sigma: np.ndarray, antithetic: bool = False) -> np.ndarray:
    """``(n, knots, len(sigma))`` MPPI perturbations: Gaussian with std ``sigma`` per variable,
    sample 0 zero (the plan itself); ``antithetic``: samples ``2j - 1`` and ``2j`` are ``+eps`` and
    ``-eps`` of the same draw (an odd ``n - 1`` leaves the last one unpaired)."""
    eps = rng.standard_normal((n, knots, len(sigma))) * sigma
    if antithetic and n > 2:
        half = (n - 1) // 2
        eps[2 : 2 * half + 1 : 2] = -eps[1 : 2 * half : 2]
    eps[0] = 0.0
    return eps


def foot_bodies(names: list[str]) -> np.ndarray | None:
    """``(2, 2)`` indices into ``names`` of the left and right (ankle, foot) bodies; None without them."""
    side = [[k for k, n in enumerate(names) if n in (f"{lr}_ankle", f"{lr}_foot")] for lr in ("left", "right")]
    return np.array(side, dtype=int) if all(len(x) == 2 for x in side) else None


def support_weights(ref_pos: np.ndarray, feet: np.ndarray | None, tolerance_m: float) -> np.ndarray:
    """``(T, B)`` per frame and body: 1 on the ankle and foot bodies of the reference's support
    side(s), 0 elsewhere.

    A side supports while its lowest body is within ``tolerance_m`` of the lowest of both sides
    (the lower side always; both in double support). ``ref_pos`` ``(T, B, 3)`` world, z up;
    ``feet`` of :func:`foot_bodies` (None: all zeros).
    """
    T, B = ref_pos.shape[:2]
    w = np.zeros((T, B))
    if feet is None:
        return w
    low = ref_pos[:, feet, 2].min(axis=2)  # (T, 2) lowest body height per side
    on = low <= low.min(axis=1, keepdims=True) + tolerance_m  # (T, 2)
    for side in range(2):
        w[:, feet[side]] = on[:, side, None]
    return w


def support_cost(x: np.ndarray, ref_pos: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Foot-phase term: mean squared distance (m^2) of the support bodies (``w`` > 0) to the
    reference's, weighted by ``w``.

    Args:
        x: ``(..., B, 3)`` simulated body origins, m.
        ref_pos: ``(..., B, 3)`` (broadcast) reference body origins, m.
        w: ``(..., B)`` (broadcast) support weights of :func:`support_weights`.

    Returns:
        ``(...)`` the weighted mean squared distance; 0 where no body supports.
    """
    d2 = np.sum((x - ref_pos) ** 2, axis=-1)
    ws = np.broadcast_to(w, d2.shape)
    return np.sum(ws * d2, axis=-1) / np.maximum(np.sum(ws, axis=-1), 1e-12)


def reference_soles_down(ref_sole: np.ndarray, fps: float, floor_z_m: float, height_m: float, speed_m_per_s: float) -> np.ndarray:
    """``(T, K)`` the reference's sole points in contact: within ``height_m`` above the floor and
    horizontally slower than ``speed_m_per_s`` (central differences; one-sided at the ends).
    ``ref_sole`` ``(T, K, 3)`` world, m; z up."""
    low = (ref_sole[..., 2] - floor_z_m) < height_m
    if ref_sole.shape[0] < 2:
        return low
    v = np.linalg.norm(np.gradient(ref_sole[..., :2], axis=0), axis=-1) * fps
    return low & (v < speed_m_per_s)


def sole_slip_cost(xs: np.ndarray, down: np.ndarray, per_s: np.ndarray, low_z_m: float) -> np.ndarray:
    """Stance-sole term: per rollout and horizon frame, the mean squared horizontal speed
    ((m/s)^2) of the simulated sole points that stand below ``low_z_m`` at both ends of the frame
    pair where the reference's are in contact at both ends.

    Args:
        xs: ``(n, F + 1, K, 3)`` simulated sole points now and at the horizon's ``F`` frames, m.
        down: ``(F + 1, K)`` the reference's sole point is in contact at those times
            (:func:`reference_soles_down`).
        per_s: ``(F,)`` 1 / the duration of each pair, 1/s.
        low_z_m: world height below which a simulated sole point is on the floor, m.

    Returns:
        ``(n, F)``; 0 where no sole point counts.
    """
    v2 = np.sum(np.diff(xs[..., :2], axis=1) ** 2, axis=-1) * (per_s**2)[None, :, None]  # (n, F, K)
    sim_low = xs[..., 2] < low_z_m  # (n, F + 1, K)
    both = (down[1:] & down[:-1])[None] & sim_low[:, 1:] & sim_low[:, :-1]  # (n, F, K)
    return np.sum(np.where(both, v2, 0.0), axis=-1) / np.maximum(both.sum(axis=-1), 1)


def track_motion_mpc(model: mujoco.MjModel, qpos: np.ndarray, fps: float, config: MpcTrackingConfig | None = None) -> MpcTrackingResult:
    """Track ``qpos`` in simulation with sampling-based MPC (module doc).

    Args:
        model: compiled world (humanoid first, then the scene); not modified (a copy is used).
        qpos: ``(T >= 3, nq_h)`` reference qpos of the humanoid, root quaternion wxyz.
        fps: frames per second of the reference.
        config: :class:`MpcTrackingConfig`; None = :func:`default_config`.

    Returns:
        :class:`MpcTrackingResult` (a :class:`~lemo_phys.physics.tracking.TrackingResult`).

    Raises:
        InputError: bad shapes, non-finite values, bad fps, a model without the root body.
    """
    mc = config if config is not None else default_config()
    cfg = mc.nominal
    qpos = check_tracking_inputs(model, qpos, fps)
    t_start = time.perf_counter()
    if mc.level_reference_feet:
        qpos = level_stance_feet(model, qpos, fps, cfg.floor_z_m)[0]
    setup = prepare_tracking(model, qpos, fps, cfg, mc.timestep_s)
    m, act, weight, S = setup.m, setup.act, setup.weight, setup.substeps  # S: physics steps per frame
    ref, v_ref, tau_ff, v_mid, kp_j, kd_j = setup.ref, setup.v_ref, setup.tau_ff, setup.v_mid, setup.kp_j, setup.kd_j
    body_ids, ref_pos = setup.body_ids, setup.ref_pos
    T = qpos.shape[0]
    nv = m.nv
    if mc.elliptic_cone:
        m.opt.cone = int(mujoco.mjtCone.mjCONE_ELLIPTIC)
    if mc.impratio > 0:
        m.opt.impratio = float(mc.impratio)
    if mc.noslip_iterations > 0:
        m.opt.noslip_iterations = int(mc.noslip_iterations)

    # the simulated model (joint damping kd, implicit) plus joint springs kp towards qpos_spring
    kp_dof = np.zeros(nv)
    kp_dof[act.dofs] = kp_j
    joints = [j for j in range(m.njnt) if int(m.jnt_bodyid[j]) in set(act.bodies.tolist()) and int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE)]
    for j in joints:
        m.jnt_stiffness[j] = kp_dof[int(m.jnt_dofadr[j])]
    jnt_q = np.concatenate([np.arange(int(m.jnt_qposadr[j]), int(m.jnt_qposadr[j]) + (4 if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL) else 1))
                            for j in joints]).astype(int) if joints else np.zeros(0, int)  # fmt: skip

    # per physics step k (global, 0 .. (T-1) S): targets on the frames' geodesics, feed-forward
    n_steps = (T - 1) * S
    H = max(1, int(round(mc.horizon_s * fps * S)))  # horizon, steps
    q_tgt = np.empty((n_steps + H, m.nq))
    ff_step = np.empty((n_steps + H, nv))
    for k in range(n_steps + H):
        t, s = min(k // S, T - 2), (k % S) + 1
        alpha = s / S
        if k >= n_steps:  # beyond the motion: hold the last frame
            t, alpha = T - 2, 1.0
        q_tgt[k] = ref[t]
        mujoco.mj_integratePos(m, q_tgt[k], v_mid[t], alpha / fps)
        vr = (1.0 - alpha) * v_ref[t] + alpha * v_ref[t + 1]
        ff = (1.0 - alpha) * tau_ff[t] + alpha * tau_ff[t + 1]
        ff_step[k] = ff
        ff_step[k, act.dofs] += kd_j * vr[act.dofs]
        if mc.residual_nominal == "zero":
            ff_step[k, :6] = 0.0
    ref_vroot = np.empty((n_steps + H, 3))
    ref_vroot[:n_steps] = np.repeat(v_ref[:-1, :3], S, axis=0)
    ref_vroot[n_steps:] = v_ref[-1, :3]
    # the root's reference velocity (6: linear world, angular root frame) at the end of each step
    kk = np.arange(n_steps + H)
    tt, aa = np.minimum(kk // S, T - 2), ((kk % S) + 1) / S
    aa[kk >= n_steps] = 1.0
    v_root_step = (1.0 - aa)[:, None] * v_ref[tt, :6] + aa[:, None] * v_ref[tt + 1, :6]
    M = np.zeros((nv, nv))
    e_root = np.empty(nv)

    d_k = mujoco.MjData(m)  # the rollouts' kinematics

    # decision variables: per knot, offsets on the chosen dofs (rad) and the residual (m g)
    def part_base(p: str) -> str:
        return p.removeprefix("left_").removeprefix("right_")

    off_cols = []  # positions within act.dofs
    for cols, pi, _ in act.groups:
        p = act.part_names[pi]
        if p in mc.offset_parts or part_base(p) in mc.offset_parts:
            off_cols += list(cols)
    off_dofs = act.dofs[np.array(off_cols, dtype=int)] if off_cols else np.zeros(0, int)
    n_off = len(off_dofs)
    n_res = 6 if mc.plan_residual else 0
    nz = n_off + n_res
    K = mc.knots
    sigma = np.concatenate([np.full(n_off, mc.sigma_offset_rad), np.full(3, mc.sigma_residual_m_g), np.full(3, mc.sigma_residual_torque_m_g_m)])[:nz]
    # knot -> step interpolation weights over the horizon (linear)
    knot_t = np.linspace(0.0, H, K)
    W = np.zeros((H, K))
    for h in range(H):
        x = h + 1.0
        i = min(int(np.searchsorted(knot_t, x, side="right")) - 1, K - 2)
        u = (x - knot_t[i]) / (knot_t[i + 1] - knot_t[i])
        W[h, i], W[h, i + 1] = 1.0 - min(u, 1.0), min(u, 1.0)
    scale = np.concatenate([kp_dof[off_dofs], np.full(3, weight), np.full(3, weight)])[:nz]  # z -> generalized force
    z_cols = np.concatenate([off_dofs, np.arange(n_res)]).astype(int)

    cspec = int(mujoco.mjtState.mjSTATE_QFRC_APPLIED)
    sspec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    nstate = mujoco.mj_stateSize(m, sspec)
    iq = 1  # FULLPHYSICS: time, qpos, qvel, ...
    iv = 1 + m.nq
    N = mc.samples
    rng = np.random.default_rng(mc.seed)
    datas = [mujoco.MjData(m) for _ in range(mc.threads)]
    frames_h = np.arange(S - 1, H, S)  # steps at frame boundaries within the horizon
    if not len(frames_h):
        frames_h = np.array([H - 1])
    rec = TrackingRecorder(setup, cfg)
    max_f, max_t = rec.max_f, rec.max_t
    plan = np.zeros((K, nz))
    state0 = np.empty(nstate)
    e = np.empty(nv)
    spring = np.empty(nv)

    def nominal_controls(k0: int, qs: np.ndarray) -> np.ndarray:
        """(H, nv) open-loop generalized forces of the nominal controller from step k0."""
        u = ff_step[k0 : k0 + H].copy()
        for h in range(H):
            mujoco.mj_differentiatePos(m, e, 1.0, qs, q_tgt[k0 + h])
            u[h, act.dofs] += kp_j * e[act.dofs]
        return u

    feet = foot_bodies([m.body(int(b)).name for b in body_ids])
    w_sup = support_weights(ref_pos, feet, mc.support_tolerance_m)  # (T, B)
    xb = np.zeros((N, len(frames_h), len(body_ids), 3))
    soles = setup.sole_sites
    use_soles = mc.w_sole_slip > 0 and len(soles) > 0
    xs = np.zeros((N, len(frames_h) + 1, len(soles), 3))  # sole points: now, then the horizon's frames
    ref_sole_down = reference_soles_down(setup.ref_sole_pos, fps, cfg.floor_z_m, mc.sole_contact_height_m, mc.sole_contact_speed_m_per_s)

    def costs(states: np.ndarray, z_steps: np.ndarray, z_knots: np.ndarray, u_nom: np.ndarray, k0: int) -> np.ndarray:
        """Cost per rollout (module doc), vectorised over rollouts and the horizon's frames."""
        n = states.shape[0]
        qh = states[:, frames_h, iq : iq + m.nq]  # (n, F, nq)
        ok = np.all(np.isfinite(qh), axis=(1, 2))
        for i in range(n):
            if not ok[i]:
                continue
            for f in range(len(frames_h)):
                d_k.qpos[:] = qh[i, f]
                mujoco.mj_kinematics(m, d_k)
                xb[i, f] = d_k.xpos[body_ids]
                if use_soles:
                    xs[i, f + 1] = d_k.site_xpos[soles]
        kstep = k0 + frames_h + 1
        tf = np.minimum(kstep // S, T - 1)  # frames the steps land on (frames_h at frame boundaries)
        x = xb[:n]
        per = mc.w_body * np.mean(np.sum((x - ref_pos[tf][None]) ** 2, axis=-1), axis=-1)
        per += mc.w_root * np.sum((qh[..., :3] - ref[tf, :3][None]) ** 2, axis=-1)
        per += mc.w_root_rot * _quat_angle(qh[..., 3:7], ref[tf, 3:7][None]) ** 2
        per += mc.w_root_vel * np.sum((states[:, frames_h, iv : iv + 3] - ref_vroot[np.minimum(kstep, len(ref_vroot) - 1)][None]) ** 2, axis=-1)
        if mc.w_support > 0:
            per += mc.w_support * support_cost(x, ref_pos[tf][None], w_sup[tf][None])
        if use_soles:
            xs[:n, 0] = data.site_xpos[soles]  # the simulated state the rollouts start from
            per += mc.w_sole_slip * sole_slip_cost(xs[:n], ref_sole_down[np.concatenate([[min(k0 // S, T - 1)], tf])],
                                                   fps * S / np.diff(np.concatenate([[k0], kstep])), cfg.floor_z_m + mc.sole_contact_height_m)  # fmt: skip
        if mc.w_foot_height > 0 and feet is not None:
            fb = feet.ravel()
            per += mc.w_foot_height * np.mean((x[..., fb, 2] - ref_pos[tf][None][..., fb, 2]) ** 2, axis=-1)
        c = np.where(ok, np.mean(np.where(ok[:, None], per, 0.0), axis=1), np.inf)
        if nz:
            res = u_nom[None, :, :6].copy()
            if n_res:
                res = res + z_steps[:, :, n_off:] * weight
            c += mc.w_residual * np.linalg.norm(res[..., :3], axis=-1).mean(axis=1) / weight
            c += mc.w_residual_torque * np.linalg.norm(res[..., 3:6], axis=-1).mean(axis=1) / weight
            c += mc.w_offset * np.mean((z_knots / sigma) ** 2, axis=(1, 2))
        return c

    pcost = np.full(T, np.nan)
    data = setup.start_data()
    n_roll, plan_s = 0, 0.0
    exec_u = np.zeros((0, nv))
    pred: np.ndarray | None = None  # (H, nq + nv) the previous replan's best rollout states
    pred_k0 = 0

    legs = StanceLegs(m, setup.info.env_geom) if mc.balance_gain > 0 or mc.bounce_kd_per_s > 0 else None
    stance: list = []
    bal = np.zeros(nv)

    def balance_torques(k: int) -> np.ndarray:
        """(nv,) the stance legs' torques for the root's error at step k (module doc); zeros without stance."""
        if not stance:
            return np.zeros(nv)
        mujoco.mj_differentiatePos(m, e_root, 1.0, data.qpos, q_tgt[k])
        W = mc.balance_gain * (M_root @ (cfg.kp_root_per_s2 * e_root[:6] + cfg.kd_root_per_s * (v_root_step[k] - data.qvel[:6])))
        if mc.bounce_kd_per_s > 0:  # the vertical bounce damped: m kd (vz_ref - vz), made by the stance legs
            W[2] += setup.info.mass_kg * mc.bounce_kd_per_s * (v_root_step[k, 2] - data.qvel[2])
        return StanceLegs.torques(stance, W, nv)

    sf = mc.stance_foot()
    hold = StanceFootTask(m, setup.ref_sole_pos, soles, fps, cfg.floor_z_m, setup.info.mass_kg, setup.info.gravity_m_per_s2, sf) if sf.active else None
    hold_tau = np.zeros(nv)
    if hold is not None and sf.flat_gain > 0:
        hold.set_reference(m, ref)

    rec.record(0, data)
    with mujoco.rollout.Rollout(nthread=mc.threads) as roller:
        for t in tqdm(range(T - 1), desc="MPC tracking", unit="frame", leave=False, disable=None):  # a bar on a terminal only
            k0 = t * S
            if mc.root_feedback or legs is not None:
                full_mass_matrix(m, data, M)
                M_root = M[:6, :6].copy()
            if legs is not None:
                stance = legs.gains(m, data)
            qs = ref[t].copy()
            # the springs' target: the reference, or with the held legs' correction (total target
            # q_tgt + (qs_spring - qs): the open-loop terms stay differences from qs)
            qs_spring = hold.leg_targets(m, data, qs, t, d_k) if hold is not None and sf.ik_gain > 0 else qs
            if hold is not None and sf.flat_gain > 0:
                qs_spring = hold.flat_targets(m, data, qs_spring, t)
            m.qpos_spring[jnt_q] = qs_spring[jnt_q]
            if t % mc.replan_every_frames == 0:
                tp = time.perf_counter()
                u_nom = nominal_controls(k0, qs)
                mujoco.mj_getState(m, data, state0, sspec)
                u_roll = u_nom
                if legs is not None and stance:  # the balance torques of now, held over the first frame
                    u_roll = u_nom.copy()
                    u_roll[:S] += balance_torques(k0)
                if hold is not None:  # the stance-foot hold of now, held over the first frame
                    u_roll = u_roll.copy()
                    u_roll[:S] += hold.torques(m, data, t, update=False)
                if mc.root_feedback and mc.predict_root_feedback:
                    # the rollouts get the dead-band residual along the previous best rollout's
                    # states (the first step's from the simulated state): open-loop, so predicted
                    u_roll = u_roll.copy()
                    for h in range(H):
                        if h == 0 or pred is None:
                            qh, vh = data.qpos, data.qvel
                        else:
                            j = min(h - 1 + k0 - pred_k0, H - 1)
                            qh, vh = pred[j, : m.nq], pred[j, m.nq :]
                        mujoco.mj_differentiatePos(m, e_root, 1.0, qh, q_tgt[k0 + h])
                        u_roll[h, :6] += deadband_root_wrench(M_root, e_root[:6], v_root_step[k0 + h] - vh[:6], cfg.kp_root_per_s2,
                                                              cfg.kd_root_per_s, mc.root_tolerance_m, mc.root_tolerance_rad)  # fmt: skip
                        if pred is None:
                            break
                best_cost = np.nan
                for _ in range(mc.iterations if nz else 0):
                    eps = perturbations(rng, N, K, sigma, mc.antithetic)
                    if mc.continuous_plan:
                        eps[:, 0] = 0.0
                    z_knots = plan[None] + eps
                    z_steps = np.einsum("hk,nkz->nhz", W, z_knots)
                    ctrl = np.repeat(u_roll[None], N, axis=0)
                    ctrl[:, :, z_cols] += z_steps * scale
                    if n_res:  # the budget holds in the plans too
                        fn = np.linalg.norm(ctrl[:, :, :3], axis=-1, keepdims=True)
                        ctrl[:, :, :3] *= np.minimum(1.0, max_f / np.maximum(fn, 1e-12))
                        tn = np.linalg.norm(ctrl[:, :, 3:6], axis=-1, keepdims=True)
                        ctrl[:, :, 3:6] *= np.minimum(1.0, max_t / np.maximum(tn, 1e-12))
                    st, _ = roller.rollout(m, datas, np.tile(state0, (N, 1)), ctrl, control_spec=cspec, nstep=H,
                                           initial_warmstart=np.tile(data.qacc_warmstart, (N, 1)))  # fmt: skip
                    n_roll += N
                    c = costs(st, z_steps, z_knots, u_roll, k0)
                    best_cost = float(c[0])
                    ib = int(np.argmin(np.where(np.isfinite(c), c, np.inf)))
                    pred = np.concatenate([st[ib, :, iq : iq + m.nq], st[ib, :, iv : iv + nv]], axis=1)
                    pred_k0 = k0
                    fin = np.isfinite(c)
                    if not fin.any():
                        break
                    cf = c[fin]
                    lam = max(mc.temperature * float(np.std(cf)), 1e-12)
                    w = np.exp(-(cf - cf.min()) / lam)
                    w /= w.sum()
                    plan = np.einsum("n,nkz->kz", w, z_knots[fin])
                pcost[t] = best_cost
                z_steps1 = W @ plan if nz else np.zeros((H, 0))
                exec_u = u_nom.copy()
                exec_u[:, z_cols] += z_steps1 * scale
                # shift the plan: the knots at the next replan time, the last held
                dt_steps = mc.replan_every_frames * S
                new_t = knot_t + dt_steps
                plan = np.stack([np.array([np.interp(x, knot_t, plan[:, j]) for x in new_t]) for j in range(nz)], axis=1) if nz else plan
                exec_k0 = k0
                plan_s += time.perf_counter() - tp
            for s in range(S):
                h = k0 + s - exec_k0
                u = exec_u[min(h, H - 1)] if h < H else nominal_controls(k0 + s, qs)[0]
                # joints: the total torque (explicit spring + applied) within the limits
                mujoco.mj_differentiatePos(m, spring, 1.0, data.qpos, qs_spring)
                sp = kp_j * spring[act.dofs]
                step_sat = np.zeros(len(act.part_names))
                if legs is not None:
                    bal = balance_torques(k0 + s)
                if hold is not None:
                    hold_tau = hold.torques(m, data, t)
                tj = act.clip(sp + u[act.dofs] + bal[act.dofs] + hold_tau[act.dofs], step_sat)
                w = u[:6]
                if mc.root_feedback:
                    mujoco.mj_differentiatePos(m, e_root, 1.0, data.qpos, q_tgt[k0 + s])
                    w = w + deadband_root_wrench(M_root, e_root[:6], v_root_step[k0 + s] - data.qvel[:6], cfg.kp_root_per_s2,
                                                 cfg.kd_root_per_s, mc.root_tolerance_m, mc.root_tolerance_rad)  # fmt: skip
                rec.step(data, w, tj, tj - sp, step_sat)
            if rec.end_frame(t, data):
                break
    seconds = time.perf_counter() - t_start
    res = MpcTrackingResult(**rec.result_fields(fps, seconds), mpc_config=mc, rollouts=n_roll, plan_seconds=plan_s, plan_cost=pcost)
    log.info("MPC tracking of %d frames (%d steps/frame, %d rollouts) in %.2f s: %s, median residual %.3f m g", T, S, n_roll, seconds,
             f"fell at {res.time_to_fall_s:.2f} s ({res.fall_reason})" if res.fell else "no fall", float(np.nanmedian(res.residual_force_m_g)))  # fmt: skip
    return res
