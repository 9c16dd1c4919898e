"""Tracking in MuJoCo by inverse-dynamics feed-forward, PD feedback and a residual root wrench.

Can a simulated body perform a motion with joint torques, and how much of an extra force on
its root ("residual force control", UHC/SimPoE) does it need?

1. **Feed-forward** (:func:`reference_feedforward`, once per frame, on the reference): inverse
   dynamics ``tau = mj_inverse(q_ref, v_ref, a_ref)`` (constraints off; ``v_ref``/``a_ref`` the
   Savitzky-Golay derivatives of :func:`lemo_phys.physics.checks.replay.finite_difference_qvel_qacc`),
   the reference's body-environment contacts within ``contact_margin_m`` (pooled over the
   smoothing window, as the ghost-force check does), forces ``f`` in linearised friction cones that
   best supply the root rows ``tau[:6]`` -- the problem of :mod:`lemo_phys.physics.contact_qp`
   (``min ||A lam - b||^2 + reg ||lam||^2, lam >= 0``, body-weight units), solved as a
   non-negative least squares (``scipy.optimize.nnls``: exact, no solver set-up) -- and
   ``tau_ff = tau - J^T f``: its joint rows are the joint torques the motion needs, its root rows
   what no contact supplies (the reference's ghost force).
2. **Every physics step** (``model.opt.timestep``, 1/300 s by default, rounded to whole steps per
   frame): joint torques ``tau_ff + kp (q_ref - q) + kd v_ref`` (``q_ref`` on the geodesic between
   frames; the ``-kd v`` half of the damping is MuJoCo joint damping, integrated implicitly),
   clipped to the per-part limits; on the root the residual wrench ``tau_ff[:6] + M_root (kp_r e
   + kd_r de)`` (``M_root`` the 6x6 root block of the mass matrix), clipped to the budget
   ``max_residual_force_m_g`` / ``max_residual_torque_m_g_m``. MuJoCo steps with its own
   contacts, so the trajectory is physically valid up to the residual, which is reported.

With ``residual_from_sim_contacts`` the residual is instead the root wrench (reference inverse
dynamics plus feedback) that the friction cones of the *simulated* body's current contacts
cannot supply (an experiment: it lets the body lean on contacts the joints do not realise).

Conventions: world z-up, metres, seconds, newtons; qpos of :mod:`lemo_phys.physics.qpos` (root
xyz, root quaternion **wxyz**, then ball-joint wxyz quaternions or hinge angles). The residual
force (rows 0-2 of the free joint) is a world-frame force at the root, its torque (rows 3-5)
is in the root body's frame; normalised by body weight ``m g`` (force, dimensionless) and
``m g`` times one metre (torque: a lever arm in metres).

:func:`track_motion` is the entry point; :func:`write_simulated_npz` writes the trajectory the
simulated body performed in the project's motion format.

The set-up and the bookkeeping are shared with the MPC tracker
(:mod:`lemo_phys.physics.tracking_mpc`): :func:`check_tracking_inputs`, :func:`prepare_tracking`
(stepped model, reference, feed-forward, reference body kinematics) and :class:`TrackingRecorder`
(applies torques and the budgeted residual per physics step, :func:`contact_force_on_body`, the
fall rules of :func:`fall_reason`, the :class:`TrackingResult` fields).
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import mujoco
import numpy as np
from scipy.optimize import nnls

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputError
from lemo_phys.physics.checks.replay import analyse_model, finite_difference_qvel_qacc, prune_contacts
from lemo_phys.physics.contact_qp import friction_pyramid
from lemo_phys.physics.simulate import KP_PER_KG

log = logging.getLogger(__name__)

_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)

#: sites whose names start with this are the sole points (heel, ball, toe of each foot; physics/humanoid.py)
SOLE_SITE_PREFIX = "contact/"

#: default joint torque limits per body part, N m (a ~70 kg adult's maximal voluntary joint
#: torques, rounded up: hip/knee/ankle extensors 150-300 N m, trunk ~200, shoulder ~100,
#: elbow ~70, neck ~50, wrist ~20). Left and right share a limit; a ball joint's limit
#: bounds the norm of its 3-D torque, a hinge's its component.
DEFAULT_TORQUE_LIMITS_N_M: Mapping[str, float] = MappingProxyType({
    "hip": 300.0, "knee": 300.0, "ankle": 200.0, "foot": 100.0,
    "spine1": 300.0, "spine2": 300.0, "spine3": 300.0, "neck": 100.0, "head": 50.0,
    "collar": 100.0, "shoulder": 150.0, "elbow": 100.0, "wrist": 30.0,
})  # fmt: skip


@dataclass(frozen=True)
class TrackingControlConfig:
    """Options of :func:`track_motion` (units in the names; defaults calibrated on the tuning
    split of ``scripts/bench_tracking.py``, see ``docs/tracking.md``).

    Attributes:
        joint_kp_n_m_per_rad_per_kg: joint stiffness per body part (name without ``left_``/``right_``
            or the full part name), N m/rad per kg of body mass (the PD tracker's mass-scaled
            gains, :data:`lemo_phys.physics.simulate.KP_PER_KG`).
        default_joint_kp_n_m_per_rad_per_kg: stiffness of unlisted parts.
        joint_kd_s: joint damping = ``joint_kd_s * kp``, N m s/rad (applied as MuJoCo joint
            damping, so the implicit integrator treats it stably).
        kp_root_per_s2: root (position and orientation) feedback stiffness, 1/s^2: the residual's
            feedback is ``M_root (kp e + kd de)`` with ``M_root`` the 6x6 root block of the
            mass matrix.
        kd_root_per_s: root feedback damping, 1/s.
        torque_limits_n_m: per body part (name without ``left_``/``right_``), N m; parts not
            listed get ``default_torque_limit_n_m``.
        default_torque_limit_n_m: limit of unlisted parts, N m (``inf``: unlimited).
        max_residual_force_m_g: budget of the residual root force, body weights (the applied
            residual is clipped to it; ``inf``: unlimited).
        max_residual_torque_m_g_m: budget of the residual root torque, body weight x metres.
        mu: friction coefficient of the contact cones (dimensionless).
        cone_facets: friction-pyramid edges.
        qp_reg: Tikhonov weight on the pyramid coefficients (body-weight units).
        contact_margin_m: body-environment pairs closer than this count as contacts the QP
            may use (MuJoCo applies force only on touch: ``geom_gap`` = margin).
        max_contacts_per_pair: at most this many contacts per (body part, scene geom) pair.
        max_contacts: at most this many contacts per step (the closest).
        smooth_window_s: Savitzky-Golay window of the reference velocity/acceleration, s.
        residual_from_sim_contacts: the residual is the root wrench (the reference's inverse
            dynamics plus the root feedback) that the friction cones of the *simulated* body's
            current contacts cannot supply; False: the reference's own residual (feed-forward)
            plus the whole root feedback.
        root_tolerance_m: the root feedback acts only on the root position error beyond this, m
            (:func:`deadband_root_wrench`; 0: on all of it).
        root_tolerance_rad: ... on the root orientation error beyond this, rad.
        timestep_s: physics step, s (rounded to a whole number of steps per frame; 0: the
            model's ``opt.timestep``).
        fall_height_fraction: fallen when the root height above ``floor_z_m`` drops below this
            fraction of the reference's in the same frame.
        fall_tilt_deg: ... or the torso's up axis tilts this much more than the reference's.
        lost_error_m: ... or the mean joint position error exceeds this, m (lost track).
        floor_z_m: floor height, m.
        stop_on_fall: stop at a fall (later frames NaN).
        torso_body, root_body: bodies of the tilt and of the height/free joint.
    """

    joint_kp_n_m_per_rad_per_kg: Mapping[str, float] = field(default_factory=lambda: MappingProxyType(dict(KP_PER_KG)))
    default_joint_kp_n_m_per_rad_per_kg: float = 4.0
    joint_kd_s: float = 0.1
    kp_root_per_s2: float = 100.0
    kd_root_per_s: float = 20.0
    torque_limits_n_m: Mapping[str, float] = field(default_factory=lambda: DEFAULT_TORQUE_LIMITS_N_M)
    default_torque_limit_n_m: float = 100.0
    max_residual_force_m_g: float = math.inf
    max_residual_torque_m_g_m: float = math.inf
    mu: float = 0.8
    cone_facets: int = 4
    qp_reg: float = 1e-4
    contact_margin_m: float = 0.02
    max_contacts_per_pair: int = 4
    max_contacts: int = 24
    smooth_window_s: float = 0.2
    timestep_s: float = 0.0
    residual_from_sim_contacts: bool = False
    root_tolerance_m: float = 0.0
    root_tolerance_rad: float = 0.0
    fall_height_fraction: float = 0.5
    fall_tilt_deg: float = 60.0
    lost_error_m: float = 0.5
    floor_z_m: float = 0.0
    stop_on_fall: bool = True
    torso_body: str = "spine3"
    root_body: str = "pelvis"

    def __post_init__(self) -> None:
        for name in ("default_joint_kp_n_m_per_rad_per_kg", "joint_kd_s", "kp_root_per_s2", "kd_root_per_s", "default_torque_limit_n_m",
                     "max_residual_force_m_g", "max_residual_torque_m_g_m", "mu", "qp_reg", "contact_margin_m", "smooth_window_s",
                     "root_tolerance_m", "root_tolerance_rad",
                     "fall_height_fraction", "fall_tilt_deg", "lost_error_m"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not math.isnan(v) and v >= 0):
                raise ConfigError(f"TrackingControlConfig.{name} must be a number >= 0, got {v!r}")
        if self.cone_facets < 3:
            raise ConfigError(f"TrackingControlConfig.cone_facets must be >= 3, got {self.cone_facets}")
        for k, v in self.torque_limits_n_m.items():
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ConfigError(f"TrackingControlConfig.torque_limits_n_m: the limit of {k!r} must be >= 0 N m, got {v!r}")

    def to_json(self) -> dict[str, object]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d = {k: dict(v) if isinstance(v, Mapping) else v for k, v in d.items()}
        return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in d.items()}


def default_config() -> TrackingControlConfig:
    """The calibrated defaults (see ``docs/tracking.md``)."""
    return TrackingControlConfig()


@dataclass
class TrackingResult:
    """Outcome of :func:`track_motion` (``T`` frames at ``fps``; NaN after a stop at a fall).

    Attributes:
        qpos: ``(T, nq)`` simulated qpos at the frame times (the humanoid's columns).
        joint_error_m: ``(T,)`` mean distance between simulated and reference body origins
            (the body model's joints), m.
        joint_torques_n_m: ``(T, n_dof)`` applied joint torque per actuated dof, mean over the
            frame's physics steps, N m (``dof_names``).
        dof_names: actuated dofs (``<joint>[k]`` for ball joints).
        part_names: the actuated parts; ``torque_limit_n_m`` their limits, N m.
        torque_limit_n_m: ``(P,)`` N m.
        saturation: ``(T, P)`` fraction of each frame's steps where the part's torque was clipped.
        contact_force_n: ``(T, 3)`` sum of MuJoCo's body-environment contact forces on the body,
            world frame, N (mean over the frame's steps).
        contact_force_qp_n: ``(T, 3)`` the reference's friction-cone contact forces (feed-forward), world sum, N.
        residual_force_n: ``(T, 3)`` applied residual root force, world frame, N.
        residual_torque_n_m: ``(T, 3)`` applied residual root torque, root frame, N m.
        residual_force_m_g: ``(T,)`` ``|residual force| / (m g)``.
        residual_torque_m_g_m: ``(T,)`` ``|residual torque| / (m g)``, m.
        required_residual_force_m_g: ``(T,)`` the residual force asked for before the budget clip.
        feedforward_residual_force_m_g: ``(T,)`` its feed-forward part: the reference's root force
            no friction-cone contact force supplies (the ghost force of inverse dynamics).
        root_height_m, torso_tilt_deg: ``(T,)`` of the simulated body.
        fall_frame, time_to_fall_s: first fallen frame and its time, or None.
        fall_reason: "unstable" (non-finite state), "height", "tilt", "lost" or None.
        mass_kg, fps, seconds, n_substeps: body mass, frame rate, wall time, physics steps per frame.
        config: the configuration used.
        root_error_m: ``(T, 3)`` simulated minus reference root (pelvis) position, world frame, m.
        support_height_error_m: ``(T,)`` simulated minus reference height of the support foot, m:
            per frame the side (ankle and foot bodies) lower in the reference, mean of its two
            bodies' vertical errors. A simulated foot cannot stand above the floor, so a reference
            whose support foot hovers gives a negative value (the body sinks onto the floor).
        support_error_xy_m: ``(T, 2)`` the same side's horizontal error (world x, y), m.
        support_side: ``(T,)`` that side: 0 left, 1 right (-1: not simulated or no feet).
        support_contact: ``(T,)`` the simulated foot of that side touches the environment.
        contact_slip_m_per_s: ``(T,)`` normal-force-weighted mean speed of the simulated body's
            contact points along the contact planes over the frame's physics steps, m/s
            (:func:`contact_slip_on_body`; NaN where the body touches nothing).
        contact_slip_velocity_m_per_s: ``(T, 3)`` the same weighted mean of the contact points'
            velocity vectors (world frame), m/s: vibration of the contacts averages out over frames,
            a sustained drag does not (:meth:`contact_drift_m_per_s`): planted feet ~0, a body
            that follows a sliding reference without a residual drags its feet at the slide's
            velocity.
        sole_pos_m: ``(T, K, 3)`` the simulated sole points (sites ``contact/...``), world, m.
        ref_sole_pos_m: ``(T, K, 3)`` the reference's, m (:meth:`planted_sole_slip_m_per_s`).
    """

    def support_slip_m_per_s(self, in_contact: bool = False, window_s: float = 0.0) -> np.ndarray:
        """``(T - w,)`` mean speed at which the support foot's horizontal error changes over
        ``w`` frames (``window_s`` rounded, at least 1) with the same support side throughout (NaN
        elsewhere), m/s: a planted simulated foot under a reference foot that slides at ``v``
        gives ``v``; clean stance ~0 (plus the frame-to-frame jitter over ``w``).
        ``in_contact``: only where the simulated support foot touches the environment throughout."""
        w = max(1, int(round(window_s * self.fps)))
        if len(self.support_side) <= w:
            return np.zeros(0)
        ok = (self.support_side[1:] == self.support_side[:-1]) & (self.support_side[1:] >= 0)
        if in_contact and len(self.support_contact) == len(self.support_side):
            ok &= self.support_contact[1:] & self.support_contact[:-1]
        breaks = np.concatenate([[0], np.cumsum(~ok)])  # frame t and t - w in one unbroken run: same count
        d = np.linalg.norm(self.support_error_xy_m[w:] - self.support_error_xy_m[:-w], axis=1) * self.fps / w
        return np.where(breaks[w:] == breaks[:-w], d, np.nan)


    qpos: np.ndarray
    joint_error_m: np.ndarray
    joint_torques_n_m: np.ndarray
    dof_names: tuple[str, ...]
    part_names: tuple[str, ...]
    torque_limit_n_m: np.ndarray
    saturation: np.ndarray
    contact_force_n: np.ndarray
    contact_force_qp_n: np.ndarray
    residual_force_n: np.ndarray
    residual_torque_n_m: np.ndarray
    residual_force_m_g: np.ndarray
    residual_torque_m_g_m: np.ndarray
    required_residual_force_m_g: np.ndarray
    feedforward_residual_force_m_g: np.ndarray
    root_height_m: np.ndarray
    torso_tilt_deg: np.ndarray
    fall_frame: int | None
    time_to_fall_s: float | None
    fall_reason: str | None
    mass_kg: float
    fps: float
    seconds: float
    n_substeps: int
    config: TrackingControlConfig = field(default_factory=TrackingControlConfig, repr=False)
    root_error_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    support_height_error_m: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    support_error_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    support_side: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)
    support_contact: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool), repr=False)
    contact_slip_m_per_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    contact_slip_velocity_m_per_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    sole_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)), repr=False)
    ref_sole_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)), repr=False)

    def planted_sole_slip_m_per_s(self, height_m: float = 0.03, speed_m_per_s: float = 0.1) -> np.ndarray:
        """``(T - 1,)`` mean horizontal speed of the reference's sole points over the simulated
        sole points that stand planted from frame ``t`` to ``t + 1`` (within ``height_m`` above the
        floor ``config.floor_z_m`` at both frames, moving slower than ``speed_m_per_s``
        horizontally), m/s; NaN where none is planted. The simulated body stands where it stands:
        clean stance ~0 (the reference's planted sole is still too), a reference whose stance foot
        glides at ``v`` gives ``v``."""
        sim, ref = self.sole_pos_m, self.ref_sole_pos_m
        if sim.ndim != 3 or sim.shape[0] < 2 or sim.shape[1] == 0 or ref.shape != sim.shape:
            return np.zeros(0)
        low = (sim[..., 2] - float(self.config.floor_z_m)) < height_m
        v_sim = np.linalg.norm(np.diff(sim[..., :2], axis=0), axis=-1) * self.fps
        v_ref = np.linalg.norm(np.diff(ref[..., :2], axis=0), axis=-1) * self.fps
        planted = low[1:] & low[:-1] & (v_sim < speed_m_per_s)
        n = planted.sum(axis=1)
        return np.where(n > 0, np.sum(np.where(planted, v_ref, 0.0), axis=1) / np.maximum(n, 1), np.nan)

    def stance_gap_rates(self, height_m: float = 0.03, speed_m_per_s: float = 0.3, min_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """:func:`stance_gap_rates` of the simulated and reference sole points: ``(rates (R,) m/s,
        durations (R,) s)`` per stance of a sole point."""
        return stance_gap_rates(self.sole_pos_m, self.ref_sole_pos_m, self.fps, float(self.config.floor_z_m), height_m, speed_m_per_s, min_s)

    def stance_gap_rate_m_per_s(self, height_m: float = 0.03, speed_m_per_s: float = 0.3, min_s: float = 0.1) -> float | None:
        """Duration-weighted mean of :meth:`stance_gap_rates`, m/s: how fast the reference's
        planted soles glide over the simulated planted ones (None: no stance). The defaults (a
        simulated sole point slower than 0.3 m/s from frame to frame counts as planted: the
        simulated feet chatter in stance, ``docs/tracking.md`` "Round 6") were chosen on the
        tuning windows of ``scripts/bench_tracking.py``."""
        return _duration_weighted_mean(*self.stance_gap_rates(height_m, speed_m_per_s, min_s))

    def stance_glide_m_per_s(self, height_m: float = 0.03, speed_m_per_s: float = 0.3, min_s: float = 0.1) -> float | None:
        """:func:`stance_glide_m_per_s` of the simulated and reference sole points, m/s: how fast,
        in one direction, the reference's planted soles glide over the simulated planted ones
        (None: no stance; the stances of :meth:`stance_gap_rates`)."""
        return stance_glide_m_per_s(self.sole_pos_m, self.ref_sole_pos_m, self.fps, float(self.config.floor_z_m), height_m, speed_m_per_s,
                                    min_s)[0]  # fmt: skip

    def contact_drift_m_per_s(self, window_s: float = 1.0) -> np.ndarray:
        """``(T - w + 1,)`` speed of the mean contact slip velocity over each ``w`` consecutive
        frames (``window_s`` rounded, at least 1; frames without contact left out, NaN for a
        window without any), m/s: the sustained sliding of the body's contacts."""
        v = self.contact_slip_velocity_m_per_s
        if len(v) == 0:
            return np.zeros(0)
        w = min(max(1, int(round(window_s * self.fps))), len(v))
        ok = np.isfinite(v).all(axis=1)
        c_v = np.concatenate([np.zeros((1, 3)), np.cumsum(np.where(ok[:, None], v, 0.0), axis=0)])
        c_n = np.concatenate([[0], np.cumsum(ok)])
        n = c_n[w:] - c_n[:-w]
        mean = (c_v[w:] - c_v[:-w]) / np.maximum(n, 1)[:, None]
        return np.where(n > 0, np.linalg.norm(mean, axis=1), np.nan)

    def residual_peak_m_g(self, window_s: float = 0.3) -> float | None:
        """Largest mean residual force over ``window_s`` (rounded to frames, at least 1), body
        weights: the sustained push a corrupted stretch needs, which the window's median misses
        (None: nothing simulated)."""
        return _rolling_max(self.residual_force_m_g, max(1, int(round(window_s * self.fps))))

    def contact_slip_peak_m_per_s(self, window_s: float = 0.3) -> float | None:
        """Largest mean contact slip (:attr:`contact_slip_m_per_s`) over ``window_s``, m/s (frames
        without contact are left out of each window's mean; None: no contact)."""
        return _rolling_max(self.contact_slip_m_per_s, max(1, int(round(window_s * self.fps))))

    def root_error_jump_m(self) -> np.ndarray:
        """``(T - 1,)`` frame-to-frame change of the root error vector, m: the reference's root
        displacement in a frame minus the simulated body's; a one-frame jump of the reference
        (teleport) that the body cannot make shows up whole here, even where the controller
        spreads the error over the frames around it."""
        if len(self.root_error_m) < 2:
            return np.zeros(0)
        return np.linalg.norm(np.diff(self.root_error_m, axis=0), axis=1)

    @property
    def fell(self) -> bool:
        return self.fall_frame is not None

    @property
    def n_frames(self) -> int:
        return int(self.joint_error_m.shape[0])

    def valid_frames(self) -> int:
        """Frames simulated (all of them, or those up to the fall with ``stop_on_fall``)."""
        ok = np.isfinite(self.qpos).all(axis=1)
        return int(ok.sum())

    def summary(self) -> dict[str, float | int | bool | str | None]:
        """JSON-ready scalars (units in the keys)."""
        def stat(x: np.ndarray, f) -> float | None:
            x = x[np.isfinite(x)]
            return float(f(x)) if len(x) else None

        absmax = np.nanmax(np.abs(self.joint_torques_n_m), axis=0) if self.valid_frames() else np.zeros(len(self.dof_names))
        sole_slip = self.planted_sole_slip_m_per_s()
        drift_1s = self.contact_drift_m_per_s(1.0)
        gap_change, gap_s = stance_gap_changes(self.sole_pos_m, self.ref_sole_pos_m, self.fps, float(self.config.floor_z_m))
        return {
            "frames": self.n_frames,
            "frames_simulated": self.valid_frames(),
            "fps": self.fps,
            "fell": self.fell,
            "fall_frame": self.fall_frame,
            "time_to_fall_s": self.time_to_fall_s,
            "fall_reason": self.fall_reason,
            "mean_joint_error_m": stat(self.joint_error_m, np.mean),
            "max_joint_error_m": stat(self.joint_error_m, np.max),
            "median_residual_force_m_g": stat(self.residual_force_m_g, np.median),
            "mean_residual_force_m_g": stat(self.residual_force_m_g, np.mean),
            "p90_residual_force_m_g": stat(self.residual_force_m_g, lambda x: np.percentile(x, 90)),
            "p95_residual_force_m_g": stat(self.residual_force_m_g, lambda x: np.percentile(x, 95)),
            "max_residual_force_m_g": stat(self.residual_force_m_g, np.max),
            "median_residual_torque_m_g_m": stat(self.residual_torque_m_g_m, np.median),
            "median_required_residual_force_m_g": stat(self.required_residual_force_m_g, np.median),
            "median_feedforward_residual_force_m_g": stat(self.feedforward_residual_force_m_g, np.median),
            "mean_root_height_error_m": stat(self.root_error_m[:, 2], np.mean) if self.root_error_m.size else None,
            "max_root_error_m": stat(np.linalg.norm(self.root_error_m, axis=1), np.max) if self.root_error_m.size else None,
            "mean_support_height_error_m": stat(self.support_height_error_m, np.mean),
            "median_support_height_error_m": stat(self.support_height_error_m, np.median),
            "mean_support_height_error_in_contact_m": (stat(self.support_height_error_m[self.support_contact], np.mean)
                                                       if self.support_contact.any() else None),
            "median_support_slip_m_per_s": stat(self.support_slip_m_per_s(), np.median),
            "mean_support_slip_m_per_s": stat(self.support_slip_m_per_s(), np.mean),
            "median_support_slip_in_contact_m_per_s": stat(self.support_slip_m_per_s(in_contact=True), np.median),
            "median_support_slip_03s_m_per_s": stat(self.support_slip_m_per_s(in_contact=True, window_s=0.3), np.median),
            "median_contact_slip_m_per_s": stat(self.contact_slip_m_per_s, np.median) if self.contact_slip_m_per_s.size else None,
            "mean_contact_slip_m_per_s": stat(self.contact_slip_m_per_s, np.mean) if self.contact_slip_m_per_s.size else None,
            "p90_contact_slip_m_per_s": (stat(self.contact_slip_m_per_s, lambda x: np.percentile(x, 90))
                                         if self.contact_slip_m_per_s.size else None),
            "max_contact_slip_03s_m_per_s": self.contact_slip_peak_m_per_s(0.3) if self.contact_slip_m_per_s.size else None,
            "median_planted_sole_slip_m_per_s": stat(sole_slip, np.median),
            "stance_gap_rate_m_per_s": _duration_weighted_mean(_gap_rates(gap_change, gap_s), gap_s),
            "stance_seconds": float(np.sum(gap_s)),
            "stance_glide_m_per_s": _glide(gap_change, gap_s),
            "mean_planted_sole_slip_m_per_s": stat(sole_slip, np.mean),
            "planted_sole_share": float(np.isfinite(sole_slip).mean()) if len(sole_slip) else None,
            "median_contact_drift_1s_m_per_s": stat(drift_1s, np.median),
            "max_contact_drift_1s_m_per_s": stat(drift_1s, np.max),
            "median_contact_drift_03s_m_per_s": stat(self.contact_drift_m_per_s(0.3), np.median),
            "max_residual_force_03s_m_g": self.residual_peak_m_g(0.3),
            "max_residual_force_1s_m_g": self.residual_peak_m_g(1.0),
            "max_root_error_jump_m": stat(self.root_error_jump_m(), np.max),
            "max_joint_torque_n_m": float(absmax.max()) if len(absmax) else 0.0,
            "torque_saturation_ratio": stat(self.saturation.mean(axis=1), np.mean) if self.saturation.size else 0.0,
            "mass_kg": self.mass_kg,
            "seconds": self.seconds,
            "seconds_per_100_frames": 100.0 * self.seconds / max(1, self.valid_frames()),
        }

    def per_part(self) -> dict[str, dict[str, float]]:
        """Per actuated part: limit, peak |torque| (ball joints: norm), saturated step fraction."""
        out: dict[str, dict[str, float]] = {}
        for p, name in enumerate(self.part_names):
            cols = [k for k, d in enumerate(self.dof_names) if d.split("[")[0] == name or d.split("[")[0][:-2] == name]
            tq = self.joint_torques_n_m[:, cols]
            peak = np.nanmax(np.linalg.norm(tq, axis=1)) if len(cols) and np.isfinite(tq).any() else 0.0
            out[name] = {"limit_n_m": float(self.torque_limit_n_m[p]), "peak_n_m": float(peak),
                         "saturated_ratio": float(np.nanmean(self.saturation[:, p])) if np.isfinite(self.saturation[:, p]).any() else 0.0}  # fmt: skip
        return out


def stance_gap_changes(sim: np.ndarray, ref: np.ndarray, fps: float, floor_z_m: float = 0.0, height_m: float = 0.03,
                       speed_m_per_s: float = 0.3, min_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per stance of a sole point, the horizontal change of the gap ``reference - simulated``
    from the stance's first to its last frame: ``(changes (R, 2) m, world x y; durations (R,) s)``.

    ``sim``, ``ref``: ``(T, K, 3)`` simulated and reference sole points (world, z up, m) at ``fps``.
    A stance is a run of at least ``min_s`` (rounded to frames, at least 2 frame pairs) of
    consecutive frame pairs where the simulated sole point is planted (within ``height_m`` above
    ``floor_z_m`` at both frames, slower than ``speed_m_per_s`` horizontally) and the reference's
    is within ``height_m`` of the floor too. All sole points, stance after stance per point;
    empty without a stance."""
    if sim.ndim != 3 or sim.shape[0] < 3 or sim.shape[1] == 0 or ref.shape != sim.shape:
        return np.zeros((0, 2)), np.zeros(0)
    low = ((sim[..., 2] - floor_z_m) < height_m) & ((ref[..., 2] - floor_z_m) < height_m)
    v_sim = np.linalg.norm(np.diff(sim[..., :2], axis=0), axis=-1) * fps
    planted = low[1:] & low[:-1] & (v_sim < speed_m_per_s)  # (T - 1, K) frame pairs
    gap = ref[..., :2] - sim[..., :2]  # (T, K, 2)
    min_pairs = max(2, int(round(min_s * fps)))
    K = planted.shape[1]
    pad = np.zeros((1, K), dtype=bool)
    edges = np.diff(np.concatenate([pad, planted, pad]).astype(np.int8), axis=0)  # (T, K): +1 a run starts, -1 it ended
    ts, ks = np.nonzero(edges == 1)
    te, ke = np.nonzero(edges == -1)
    by_start, by_end = np.lexsort((ts, ks)), np.lexsort((te, ke))
    start, end, k = ts[by_start], te[by_end], ks[by_start]  # runs in the same order per point: pairs start .. end - 1
    keep = (end - start) >= min_pairs
    start, end, k = start[keep], end[keep], k[keep]
    return gap[end, k] - gap[start, k], (end - start) / fps


def stance_gap_rates(sim: np.ndarray, ref: np.ndarray, fps: float, floor_z_m: float = 0.0, height_m: float = 0.03,
                     speed_m_per_s: float = 0.3, min_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per stance of a sole point (:func:`stance_gap_changes`), how fast the reference's sole
    moves away from the simulated one while both stand on the floor: ``(rates (R,) m/s,
    durations (R,) s)``, the length of the stance's gap change over its duration. A simulated
    foot that holds under a reference foot that holds gives ~0 (the frame-to-frame jitter cancels
    over the stance), one under a reference foot that glides at ``v`` gives ``v``."""
    change, dur = stance_gap_changes(sim, ref, fps, floor_z_m, height_m, speed_m_per_s, min_s)
    return _gap_rates(change, dur), dur


def stance_glide_m_per_s(sim: np.ndarray, ref: np.ndarray, fps: float, floor_z_m: float = 0.0, height_m: float = 0.03,
                         speed_m_per_s: float = 0.3, min_s: float = 0.1) -> tuple[float | None, float]:  # fmt: skip
    """How fast, in one direction, the reference's planted soles glide over the simulated planted
    ones: ``(|sum of the stances' gap changes| / their summed duration, m/s (None without a
    stance); the summed duration, s)`` (:func:`stance_gap_changes`). A reference that glides
    at ``v`` over held feet gives ``v``, as the stance-gap rate does; changes that point different
    ways from stance to stance (the simulated feet creeping and chattering under a reference that
    holds) cancel, where the stance-gap rate adds their lengths."""
    change, dur = stance_gap_changes(sim, ref, fps, floor_z_m, height_m, speed_m_per_s, min_s)
    return _glide(change, dur), float(np.sum(dur))


def _gap_rates(change: np.ndarray, dur: np.ndarray) -> np.ndarray:
    """``(R,)`` m/s: each stance's gap-change length over its duration (:func:`stance_gap_rates`)."""
    return np.linalg.norm(change, axis=-1) / np.maximum(dur, 1e-12)


def _glide(change: np.ndarray, dur: np.ndarray) -> float | None:
    """The stances' summed gap change's length over their summed duration, m/s; None without a
    stance (:func:`stance_glide_m_per_s`)."""
    return float(np.linalg.norm(change.sum(axis=0)) / np.sum(dur)) if len(dur) else None


def _duration_weighted_mean(rate: np.ndarray, dur: np.ndarray) -> float | None:
    """``sum(rate * dur) / sum(dur)`` of :func:`stance_gap_rates`' output; None without a stance."""
    return float(np.sum(rate * dur) / np.sum(dur)) if len(rate) else None


def _rolling_max(x: np.ndarray, w: int) -> float | None:
    """Largest mean of ``x`` over ``w`` consecutive entries, NaNs left out of each mean (a
    shorter ``x``: its mean); None when ``x`` has no finite entry."""
    ok = np.isfinite(x)
    if not ok.any():
        return None
    w = min(w, len(x))
    c_val = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    c_n = np.concatenate([[0], np.cumsum(ok)])
    n = c_n[w:] - c_n[:-w]
    mean = np.where(n > 0, (c_val[w:] - c_val[:-w]) / np.maximum(n, 1), -np.inf)
    return float(mean.max())


class _Actuated:
    """Actuated joints of the humanoid (the free root's subtree) and their torque limits."""

    def __init__(self, model: mujoco.MjModel, cfg: TrackingControlConfig) -> None:
        try:
            self.root_id = model.body(cfg.root_body).id
        except KeyError:
            raise InputError(f"the world model has no body {cfg.root_body!r}: build it with build_world(humanoid, ...)") from None
        jtype = [int(t) for t in model.jnt_type]
        free = [j for j in range(model.njnt) if jtype[j] == _FREE and int(model.jnt_bodyid[j]) == self.root_id]
        if not free or int(model.jnt_dofadr[free[0]]) != 0:
            raise InputError(f"body {cfg.root_body!r} must carry the model's first (free) joint")
        sub = {self.root_id}
        for b in range(self.root_id + 1, model.nbody):
            if int(model.body_parentid[b]) in sub:
                sub.add(b)
        self.bodies = np.array(sorted(sub), dtype=int)
        joints = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) in sub and jtype[j] != _FREE]
        parts: list[str] = []
        groups: list[list[int]] = []  # dof indices per limit group (ball: 3 dofs, hinge: 1)
        names: list[str] = []
        self.nv_h = 6
        for j in joints:
            nm = model.joint(j).name
            adr = int(model.jnt_dofadr[j])
            part = nm[:-2] if nm[-2:] in ("_x", "_y", "_z") else nm
            if part not in parts:
                parts.append(part)
            if jtype[j] == _BALL:
                groups.append([adr, adr + 1, adr + 2])
                names += [f"{nm}[{k}]" for k in range(3)]
            else:
                groups.append([adr])
                names.append(nm)
            self.nv_h = max(self.nv_h, adr + len(groups[-1]))
        self.dofs = np.array([d for g in groups for d in g], dtype=int)
        self.dof_names = tuple(names)
        self.part_names = tuple(parts)

        def limit(part: str) -> float:
            base = part.removeprefix("left_").removeprefix("right_")
            return float(cfg.torque_limits_n_m.get(part, cfg.torque_limits_n_m.get(base, cfg.default_torque_limit_n_m)))

        self.part_limit = np.array([limit(p) for p in parts])
        # per group: its dofs (positions inside self.dofs), its part index, whether it is a ball
        pos = 0
        self.groups: list[tuple[np.ndarray, int, bool]] = []
        for j, g in zip(joints, groups):
            nm = model.joint(j).name
            part = nm[:-2] if nm[-2:] in ("_x", "_y", "_z") else nm
            self.groups.append((np.arange(pos, pos + len(g)), parts.index(part), len(g) == 3))
            pos += len(g)
        self.ball_groups = [g for g in self.groups if g[2]]
        self.hinge_groups = [g for g in self.groups if not g[2]]
        self.dof_limit = np.concatenate([np.full(len(g[0]), self.part_limit[g[1]]) for g in self.groups]) if self.groups else np.zeros(0)
        self.ball_cols = np.array([g[0] for g in self.ball_groups], dtype=int).reshape(-1, 3)
        self.ball_part = np.array([g[1] for g in self.ball_groups], dtype=int)
        self.hinge_cols = np.array([g[0][0] for g in self.hinge_groups], dtype=int)
        self.hinge_part = np.array([g[1] for g in self.hinge_groups], dtype=int)

    def gains(self, model: mujoco.MjModel, cfg: TrackingControlConfig) -> tuple[np.ndarray, np.ndarray]:
        """Per actuated dof ``(kp N m/rad, kd N m s/rad)``: mass-scaled stiffness per part."""
        mass = float(model.body_subtreemass[self.root_id])
        table = cfg.joint_kp_n_m_per_rad_per_kg

        def per_kg(part: str) -> float:
            base = part.removeprefix("left_").removeprefix("right_")
            return float(table.get(part, table.get(base, cfg.default_joint_kp_n_m_per_rad_per_kg)))

        kp_part = np.array([per_kg(p) * mass for p in self.part_names])
        kp = np.concatenate([np.full(len(g[0]), kp_part[g[1]]) for g in self.groups]) if self.groups else np.zeros(0)
        return kp, cfg.joint_kd_s * kp

    def clip(self, tau: np.ndarray, sat: np.ndarray) -> np.ndarray:
        """``tau`` (n_dof) clipped to the limits (ball joints by norm); marks clipped parts in ``sat``."""
        if len(self.ball_cols):
            t3 = tau[self.ball_cols]
            n = np.linalg.norm(t3, axis=1)
            lim = self.part_limit[self.ball_part]
            over = n > lim
            if over.any():
                tau[self.ball_cols[over]] = t3[over] * (lim[over] / n[over])[:, None]
                sat[self.ball_part[over]] = 1.0
        if len(self.hinge_cols):
            lim = self.part_limit[self.hinge_part]
            t1 = tau[self.hinge_cols]
            over = np.abs(t1) > lim
            if over.any():
                tau[self.hinge_cols[over]] = np.sign(t1[over]) * lim[over]
                sat[self.hinge_part[over]] = 1.0
        return tau


def _has_body(model: mujoco.MjModel, name: str) -> bool:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0


def full_mass_matrix(m: mujoco.MjModel, d: mujoco.MjData, out: np.ndarray) -> None:
    """The dense mass matrix (MuJoCo 3.x ``mj_fullM(m, dst, qM)``, 4.x ``mj_fullM(m, d, dst)``)."""
    try:
        mujoco.mj_fullM(m, d, out)
    except TypeError:
        mujoco.mj_fullM(m, out, d.qM)


def deadband_root_wrench(M_root: np.ndarray, e: np.ndarray, de: np.ndarray, kp_per_s2: float, kd_per_s: float, tol_m: float,
                         tol_rad: float) -> np.ndarray:  # fmt: skip
    """The root residual wrench ``M_root (kp dead(e) + kd g de)`` (6,) for the root error ``e``
    (6,: position m, world; orientation rad, root frame) and its rate ``de`` (m/s, rad/s).

    ``dead`` shrinks each 3-vector block by its tolerance (zero inside it); ``g`` per block ramps
    from 0 at the tolerance to 1 at twice it, so inside the tolerance the wrench is exactly zero
    and it grows continuously beyond it."""
    a = np.zeros(6)
    for sl, tol in ((slice(0, 3), tol_m), (slice(3, 6), tol_rad)):
        n = float(np.linalg.norm(e[sl]))
        if n <= tol:
            continue
        g = min(1.0, (n - tol) / tol) if tol > 0 else 1.0
        a[sl] = kp_per_s2 * e[sl] * (1.0 - tol / n) + kd_per_s * g * de[sl]
    return M_root @ a if a.any() else a


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def _env_contacts(m: mujoco.MjModel, d: mujoco.MjData, info, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Body-environment contacts of ``d`` closer than ``margin``: points, normals (into the
    body), body ids, environment geom ids, distances."""
    pts, nrm, part, envg, dist = [], [], [], [], []
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom[0]), int(c.geom[1])
        if info.env_geom[g1] and info.robot_geom[g2]:
            rg, eg, sign = g2, g1, 1.0  # the frame normal points from geom1 to geom2
        elif info.robot_geom[g1] and info.env_geom[g2]:
            rg, eg, sign = g1, g2, -1.0
        else:
            continue
        if c.dist >= margin:
            continue
        pts.append(np.array(c.pos))
        nrm.append(sign * np.array(c.frame[:3]))
        part.append(int(m.geom_bodyid[rg]))
        envg.append(eg)
        dist.append(float(c.dist))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    return np.array(pts), np.array(nrm), np.array(part, int), np.array(envg, int), np.array(dist)


def _cone_supply(m: mujoco.MjModel, d: mujoco.MjData, info, cfg: TrackingControlConfig, w: np.ndarray, weight: float, jacp: np.ndarray) -> np.ndarray:
    """The part of the root wrench ``w`` (6,) that friction-cone forces at the current contacts
    of ``d`` (MuJoCo's collision data, within the margin) can supply (NNLS, body-weight units)."""
    pts, nrm, part, envg, dist = _env_contacts(m, d, info, cfg.contact_margin_m)
    if not len(pts):
        return np.zeros(6)
    keep = np.array(prune_contacts(pts, part, envg, dist, cfg.max_contacts_per_pair), dtype=int)
    if len(keep) > cfg.max_contacts:
        keep = np.sort(keep[np.argsort(dist[keep], kind="stable")[: cfg.max_contacts]])
    C = len(keep)
    J = np.empty((C, 3, 6))
    for j, ci in enumerate(keep):
        mujoco.mj_jac(m, d, jacp, None, pts[ci], int(part[ci]))
        J[j] = jacp[:, :6]
    D = friction_pyramid(nrm[keep], cfg.mu, cfg.cone_facets)
    A = np.einsum("cij,cki->jck", J, D).reshape(6, C * cfg.cone_facets)
    n = A.shape[1]
    lam, _ = nnls(np.vstack([A, math.sqrt(cfg.qp_reg) * np.eye(n)]), np.concatenate([w / weight, np.zeros(n)]), maxiter=50 * n)
    return weight * (A @ lam)


def reference_feedforward(
    model: mujoco.MjModel, ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray, fps: float, cfg: TrackingControlConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inverse dynamics of the reference with friction-cone contact forces.

    Per frame: ``tau = mj_inverse(q_ref, v_ref, a_ref)`` (constraints off), the reference's
    body-environment contacts within ``contact_margin_m`` (those of the frames within half the
    smoothing window too, as the ghost-force check pools them: the accelerations are smoothed over
    it), forces ``f`` in the friction pyramids that best supply the root rows ``tau[:6]`` (the
    problem of :mod:`lemo_phys.physics.contact_qp`, solved by NNLS), and the feed-forward
    ``tau - J^T f``: joint rows are the joint torques the motion needs, root rows the residual no
    contact can supply.

    Returns:
        ``tau_ff (T, nv)`` (N, N m), ``tau_id (T, nv)`` the inverse dynamics before the contact
        forces, ``contact_force (T, 3)`` world sum of ``f`` (N) and
        ``n_contacts (T,)``.
    """
    from lemo_phys.physics.checks.replay import odd_window

    info = analyse_model(model)
    m_col = copy.deepcopy(model)
    m_col.geom_margin[info.robot_geom] = cfg.contact_margin_m
    m_col.geom_margin[info.env_geom] = 0.0
    m_col.geom_gap[:] = 0.0
    # The mid-phase's bounding volumes were built at compile time without this margin: with it on,
    # pairs near but not touching are dropped (a robot's foot spheres 3-5 mm above the floor).
    m_col.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    m_inv = copy.deepcopy(model)
    m_inv.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d_col, d_inv = mujoco.MjData(m_col), mujoco.MjData(m_inv)
    T, nv = ref.shape[0], model.nv
    weight = info.mass_kg * info.gravity_m_per_s2
    raw = []
    for t in range(T):
        d_col.qpos[:] = ref[t]
        mujoco.mj_fwdPosition(m_col, d_col)
        raw.append(_env_contacts(m_col, d_col, info, cfg.contact_margin_m))
    k = odd_window(cfg.smooth_window_s, fps, T) // 2
    tau_ff = np.zeros((T, nv))
    tau_id = np.zeros((T, nv))
    f_tot = np.zeros((T, 3))
    n_c = np.zeros(T, int)
    jacp = np.zeros((3, nv))
    sqrt_reg = math.sqrt(cfg.qp_reg)
    for t in range(T):
        d_inv.qpos[:], d_inv.qvel[:], d_inv.qacc[:] = ref[t], v_ref[t], a_ref[t]
        mujoco.mj_inverse(m_inv, d_inv)
        tau = d_inv.qfrc_inverse.copy()
        tau_id[t] = tau
        near = [raw[s] for s in range(max(0, t - k), min(T, t + k + 1)) if len(raw[s][0])]
        if near:
            pts, nrm, part, envg, dist = (np.concatenate([c[i] for c in near]) for i in range(5))
            keep = np.array(prune_contacts(pts, part, envg, dist, cfg.max_contacts_per_pair), dtype=int)
            if len(keep) > cfg.max_contacts:
                keep = np.sort(keep[np.argsort(dist[keep], kind="stable")[: cfg.max_contacts]])
            C = len(keep)
            mujoco.mj_kinematics(m_inv, d_inv)
            mujoco.mj_comPos(m_inv, d_inv)
            J = np.empty((C, 3, nv))
            for j, ci in enumerate(keep):
                mujoco.mj_jac(m_inv, d_inv, jacp, None, pts[ci], int(part[ci]))
                J[j] = jacp
            D = friction_pyramid(nrm[keep], cfg.mu, cfg.cone_facets)  # (C, K, 3)
            G = np.einsum("cin,cki->nck", J, D).reshape(nv, C * cfg.cone_facets)  # generalized force per edge
            A = G[:6]
            lam, _ = nnls(np.vstack([A, sqrt_reg * np.eye(A.shape[1])]), np.concatenate([tau[:6] / weight, np.zeros(A.shape[1])]),
                          maxiter=50 * A.shape[1])  # fmt: skip
            lam *= weight
            tau -= G @ lam
            f_tot[t] = np.einsum("ck,cki->i", lam.reshape(C, cfg.cone_facets), D)
            n_c[t] = C
        tau_ff[t] = tau
    return tau_ff, tau_id, f_tot, n_c


def check_tracking_inputs(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """``qpos`` as float64, checked: ``(T >= 3, 7 <= nq_h <= model.nq)``, finite; ``fps`` > 0.

    Raises:
        InputError: bad shape, non-finite values, bad fps.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[0] < 3 or qpos.shape[1] > model.nq or qpos.shape[1] < 7:
        raise InputError(f"qpos must be (T >= 3, 7 <= nq <= {model.nq}), got {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise InputError("qpos has non-finite values")
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive and finite, got {fps}")
    return qpos


def body_tilt_deg(d: mujoco.MjData, body: int) -> float:
    """Tilt of ``body``'s up (z) axis from the world's, degrees."""
    return math.degrees(math.acos(max(-1.0, min(1.0, d.xmat[body][8]))))


@dataclass
class TrackingSetup:
    """What both controllers (:func:`track_motion`, :func:`lemo_phys.physics.tracking_mpc.track_motion_mpc`)
    build before they simulate (:func:`prepare_tracking`).

    Attributes:
        m: the simulated model: the stepped copy plus joint damping ``kd_j`` on the actuated dofs
            (a controller may change it further, e.g. joint springs).
        nqh: the humanoid's qpos columns (the first).
        substeps: physics steps per frame (``m.opt.timestep = 1 / (fps substeps)``).
        act: the actuated joints and their torque limits; ``info``: the model analysis.
        weight: body weight ``m g``, N.
        ref, v_ref: ``(T, nq)`` reference qpos of the whole model, ``(T, nv)`` its velocity.
        tau_ff, tau_id, f_ref: of :func:`reference_feedforward` (N, N m; ``f_ref (T, 3)`` N).
        v_mid: ``(T - 1, nv)`` velocity along the geodesic from frame t to t + 1.
        kp_j, kd_j: per actuated dof, N m/rad and N m s/rad.
        body_ids, torso, root: the body-model joints' bodies, the tilt body, the root body.
        ref_pos, ref_h, ref_tilt: ``(T, B, 3)`` reference body origins (m), ``(T,)`` root height
            above ``floor_z_m`` (m), ``(T,)`` torso tilt (deg).
    """

    m: mujoco.MjModel
    nqh: int
    substeps: int
    act: _Actuated
    info: object
    weight: float
    ref: np.ndarray
    v_ref: np.ndarray
    tau_ff: np.ndarray
    tau_id: np.ndarray
    f_ref: np.ndarray
    v_mid: np.ndarray
    kp_j: np.ndarray
    kd_j: np.ndarray
    body_ids: np.ndarray
    torso: int
    root: int
    ref_pos: np.ndarray
    ref_h: np.ndarray
    ref_tilt: np.ndarray
    #: ``(T, 3)`` the reference's root body position (world, m)
    ref_root_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sole_sites: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    ref_sole_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))

    def start_data(self) -> mujoco.MjData:
        """Simulation data at the reference's first frame (qpos, qvel), forwarded."""
        data = mujoco.MjData(self.m)
        data.qpos[:] = self.ref[0]
        data.qvel[:] = self.v_ref[0]
        mujoco.mj_forward(self.m, data)
        return data


def prepare_tracking(model: mujoco.MjModel, qpos: np.ndarray, fps: float, cfg: TrackingControlConfig, timestep_s: float) -> TrackingSetup:
    """The simulated model, the reference and its feed-forward (:class:`TrackingSetup`).

    Args:
        model: compiled world (humanoid first); not modified (copies are used).
        qpos: ``(T, nq_h)`` checked reference qpos (:func:`check_tracking_inputs`).
        fps: frames per second.
        cfg: gains, limits, contact-QP and body options.
        timestep_s: physics step, s (rounded to whole steps per frame; 0: the model's).
    """
    base = copy.deepcopy(model)
    if timestep_s > 0:
        base.opt.timestep = timestep_s
    substeps = max(1, int(round(1.0 / (fps * base.opt.timestep))))
    base.opt.timestep = 1.0 / (fps * substeps)
    act = _Actuated(base, cfg)
    info = analyse_model(base)
    T, nqh = qpos.shape
    ref = np.tile(base.qpos0, (T, 1))
    ref[:, :nqh] = qpos
    v_ref, a_ref = finite_difference_qvel_qacc(base, ref, fps, cfg.smooth_window_s)
    tau_ff, tau_id, f_ref, _ = reference_feedforward(base, ref, v_ref, a_ref, fps, cfg)
    v_mid = np.zeros((T - 1, base.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(base, v_mid[t], 1.0 / fps, ref[t], ref[t + 1])
    # the simulated model: joint damping kd (implicit, stable) on top of the model's own
    # (no contact margin in the simulated model: a margin makes MuJoCo push at a distance)
    m = copy.deepcopy(base)
    kp_j, kd_j = act.gains(base, cfg)
    m.dof_damping[act.dofs] += kd_j
    body_ids = np.array([m.body(n).id for n in CANONICAL_JOINTS if _has_body(m, n)], dtype=int)
    torso = m.body(cfg.torso_body).id if _has_body(m, cfg.torso_body) else act.root_id
    root = act.root_id
    d_ref = mujoco.MjData(m)
    ref_pos = np.empty((T, len(body_ids), 3))
    ref_h, ref_tilt, ref_root = np.empty(T), np.empty(T), np.empty((T, 3))
    soles = np.array([i for i in range(m.nsite) if m.site(i).name.startswith(SOLE_SITE_PREFIX)], dtype=int)
    ref_sole = np.empty((T, len(soles), 3))
    for t in range(T):
        d_ref.qpos[:] = ref[t]
        mujoco.mj_kinematics(m, d_ref)
        ref_pos[t] = d_ref.xpos[body_ids]
        ref_sole[t] = d_ref.site_xpos[soles]
        ref_h[t] = d_ref.xpos[root, 2] - cfg.floor_z_m
        ref_root[t] = d_ref.xpos[root]
        ref_tilt[t] = body_tilt_deg(d_ref, torso)
    return TrackingSetup(m=m, nqh=nqh, substeps=substeps, act=act, info=info, weight=info.mass_kg * info.gravity_m_per_s2, ref=ref, v_ref=v_ref,
                         tau_ff=tau_ff, tau_id=tau_id, f_ref=f_ref, v_mid=v_mid, kp_j=kp_j, kd_j=kd_j, body_ids=body_ids, torso=torso,
                         root=root, ref_pos=ref_pos, ref_h=ref_h, ref_tilt=ref_tilt, ref_root_pos=ref_root, sole_sites=soles,
                         ref_sole_pos=ref_sole)  # fmt: skip


def contact_force_on_body(m: mujoco.MjModel, data: mujoco.MjData, info, acc: np.ndarray | None = None) -> np.ndarray:
    """Sum of MuJoCo's body-environment contact forces on the body (world frame, N), ``(3,)``:
    added contact by contact to ``acc`` (in place, returned) or to zeros."""
    acc = np.zeros(3) if acc is None else acc
    cforce = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if c.efc_address < 0:
            continue
        g1, g2 = int(c.geom[0]), int(c.geom[1])
        sign = 1.0 if info.env_geom[g1] and info.robot_geom[g2] else -1.0 if info.robot_geom[g1] and info.env_geom[g2] else 0.0
        if sign:
            mujoco.mj_contactForce(m, data, i, cforce)
            acc += sign * (np.asarray(c.frame).reshape(3, 3).T @ cforce[:3])
    return acc


def contact_slip_on_body(m: mujoco.MjModel, data: mujoco.MjData, info) -> np.ndarray:
    """``(5,)``: ``sum fn v_t`` (3, world frame), ``sum fn |v_t|`` and ``sum fn`` over the
    body-environment contacts of ``data`` (its contacts, ``cvel`` and ``subtree_com`` as computed at
    the start of the last :func:`mujoco.mj_step`): ``fn`` the contact's normal force, N, ``v_t``
    the velocity of the body's contact point along the contact plane (the environment is static),
    m/s. Divided by ``sum fn``: the normal-force-weighted mean slip velocity and speed at the
    contacts: ~0 for planted feet, the sliding velocity of feet the body drags.

    The point velocity is the touching body's ``cvel`` (rotation, translation at the subtree
    centre of mass of its tree's root, world orientation) moved to the contact point, the same
    as :func:`mujoco.mj_objectVelocity`, vectorised over the contacts."""
    out = np.zeros(5)
    n = int(data.ncon)
    if n == 0:
        return out
    con = data.contact
    geom = np.asarray(con.geom[:n], dtype=int).reshape(n, 2)
    g = np.where(info.env_geom[geom[:, 0]] & info.robot_geom[geom[:, 1]], geom[:, 1],
                 np.where(info.robot_geom[geom[:, 0]] & info.env_geom[geom[:, 1]], geom[:, 0], -1))  # fmt: skip
    idx = np.flatnonzero((np.asarray(con.efc_address[:n]) >= 0) & (g >= 0))
    if not len(idx):
        return out
    fn = np.empty(len(idx))
    cforce = np.zeros(6)
    for k, i in enumerate(idx):
        mujoco.mj_contactForce(m, data, int(i), cforce)
        fn[k] = cforce[0]
    keep = fn > 0.0
    if not keep.any():
        return out
    idx, fn = idx[keep], fn[keep]
    body = m.geom_bodyid[g[idx]]
    cv = data.cvel[body]
    v = cv[:, 3:] + np.cross(cv[:, :3], np.asarray(con.pos[:n]).reshape(n, 3)[idx] - data.subtree_com[m.body_rootid[body]])
    nrm = np.asarray(con.frame[:n]).reshape(n, 9)[idx, :3]
    vt = v - np.sum(v * nrm, axis=1, keepdims=True) * nrm
    out[:3] = fn @ vt
    out[3] = float(fn @ np.linalg.norm(vt, axis=1))
    out[4] = float(fn.sum())
    return out


def fall_reason(finite: bool, height_m: float, ref_height_m: float, tilt_deg: float, ref_tilt_deg: float, error_m: float,
                cfg: TrackingControlConfig) -> str | None:  # fmt: skip
    """Why a frame counts as fallen ("unstable": non-finite state, "height", "tilt", "lost"), or None."""
    if not finite:
        return "unstable"
    if height_m < cfg.fall_height_fraction * ref_height_m:
        return "height"
    if tilt_deg - ref_tilt_deg > cfg.fall_tilt_deg:
        return "tilt"
    if error_m > cfg.lost_error_m:
        return "lost"
    return None


class TrackingRecorder:
    """Steps the simulation with a controller's torques and residual and records the per-frame
    outputs of :class:`TrackingResult` (NaN where not simulated) and the fall.

    Per frame ``t``: :meth:`step` for each physics step, then :meth:`end_frame`.
    """

    def __init__(self, s: TrackingSetup, cfg: TrackingControlConfig) -> None:
        self.s, self.cfg = s, cfg
        T, nd, P = s.ref.shape[0], len(s.act.dofs), len(s.act.part_names)
        self.qpos = np.full((T, s.m.nq), np.nan)
        self.err = np.full(T, np.nan)
        self.tq = np.full((T, nd), np.nan)
        self.sat = np.full((T, P), np.nan)
        self.fc = np.full((T, 3), np.nan)
        self.rf, self.rt = np.full((T, 3), np.nan), np.full((T, 3), np.nan)
        self.req = np.full(T, np.nan)
        self.height, self.tilt = np.full(T, np.nan), np.full(T, np.nan)
        self.root_err, self.support_err = np.full((T, 3), np.nan), np.full(T, np.nan)
        self.support_xy, self.support_side = np.full((T, 2), np.nan), np.full(T, -1, dtype=int)
        names = [s.m.body(int(b)).name for b in s.body_ids]
        side = [[k for k, n in enumerate(names) if n in (f"{lr}_ankle", f"{lr}_foot")] for lr in ("left", "right")]
        self._feet = np.array(side, dtype=int) if all(len(x) == 2 for x in side) else None  # (2 sides, 2 bodies) into body_ids
        self.support_contact = np.zeros(T, dtype=bool)
        self.slip = np.full(T, np.nan)
        self.slip_v = np.full((T, 3), np.nan)
        self.sole = np.full((T, len(s.sole_sites), 3), np.nan)
        self._foot_of_geom = None
        if self._feet is not None:
            from lemo_phys.physics.tracking_balance import StanceLegs

            self._foot_of_geom = StanceLegs(s.m, s.info.env_geom, tuple(f"{lr}_ankle" for lr in ("left", "right"))).foot_of_geom
        self.fall_frame: int | None = None
        self.fall_reason: str | None = None
        self.max_f = cfg.max_residual_force_m_g * s.weight
        self.max_t = cfg.max_residual_torque_m_g_m * s.weight
        self._sums(nd, P)

    def _sums(self, nd: int, P: int) -> None:
        self.acc, self.acc_sat = np.zeros(nd), np.zeros(P)
        self.acc_fc, self.acc_rf, self.acc_rt = np.zeros(3), np.zeros(3), np.zeros(3)
        self.acc_req = 0.0
        self.acc_slip = np.zeros(5)  # sum fn v_t (3), sum fn |v_t|, sum fn over the frame's steps

    def record(self, t: int, data: mujoco.MjData) -> None:
        """Frame ``t``'s qpos, joint error, root height and torso tilt (kinematics of ``data`` current)."""
        s = self.s
        self.qpos[t] = data.qpos
        self.err[t] = float(np.linalg.norm(data.xpos[s.body_ids] - s.ref_pos[t], axis=1).mean())
        self.height[t] = data.xpos[s.root, 2] - self.cfg.floor_z_m
        self.tilt[t] = body_tilt_deg(data, s.torso)
        self.root_err[t] = data.xpos[s.root] - s.ref_root_pos[t]
        self.sole[t] = data.site_xpos[s.sole_sites]
        if self._feet is not None:
            ref_z = s.ref_pos[t][self._feet, 2]  # (2, 2)
            lo = int(np.argmin(ref_z.min(axis=1)))
            err = data.xpos[s.body_ids[self._feet[lo]]] - s.ref_pos[t][self._feet[lo]]  # (2 bodies, 3)
            self.support_err[t] = float(np.mean(err[:, 2]))
            self.support_xy[t] = err[:, :2].mean(axis=0)
            self.support_side[t] = lo
            env = self.s.info.env_geom
            for i in range(data.ncon):
                g1, g2 = int(data.contact[i].geom[0]), int(data.contact[i].geom[1])
                if (env[g2] and self._foot_of_geom[g1] == lo) or (env[g1] and self._foot_of_geom[g2] == lo):
                    self.support_contact[t] = True
                    break

    def step(self, data: mujoco.MjData, w: np.ndarray, tj: np.ndarray, tj_applied: np.ndarray, step_sat: np.ndarray) -> None:
        """One physics step: the root wrench ``w`` (6,) clipped to the residual budget, the
        actuated dofs' ``qfrc_applied`` set to ``tj_applied``; sums ``tj`` (the joint torque
        reported), ``step_sat``, the residual and MuJoCo's contact force on the body."""
        s = self.s
        self.acc_req += float(np.linalg.norm(w[:3])) / s.weight
        res_f = _clip_norm(w[:3], self.max_f)
        res_t = _clip_norm(w[3:6], self.max_t)
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[:3] = res_f
        data.qfrc_applied[3:6] = res_t
        data.qfrc_applied[s.act.dofs] = tj_applied
        mujoco.mj_step(s.m, data)
        contact_force_on_body(s.m, data, s.info, self.acc_fc)
        self.acc_slip += contact_slip_on_body(s.m, data, s.info)
        self.acc += tj
        self.acc_sat += step_sat
        self.acc_rf += res_f
        self.acc_rt += res_t

    def end_frame(self, t: int, data: mujoco.MjData) -> bool:
        """Frame ``t``'s means over its steps, frame ``t + 1`` recorded and judged; True: stop (fallen, ``stop_on_fall``)."""
        n = self.s.substeps
        self.tq[t], self.sat[t], self.fc[t] = self.acc / n, self.acc_sat / n, self.acc_fc / n
        self.rf[t], self.rt[t], self.req[t] = self.acc_rf / n, self.acc_rt / n, self.acc_req / n
        if self.acc_slip[4] > 0:
            self.slip_v[t], self.slip[t] = self.acc_slip[:3] / self.acc_slip[4], self.acc_slip[3] / self.acc_slip[4]
        else:
            self.slip_v[t], self.slip[t] = np.nan, np.nan
        self._sums(len(self.acc), len(self.acc_sat))
        mujoco.mj_kinematics(self.s.m, data)
        k = t + 1
        self.record(k, data)
        why = fall_reason(bool(np.all(np.isfinite(data.qpos))), self.height[k], self.s.ref_h[k], self.tilt[k], self.s.ref_tilt[k],
                          self.err[k], self.cfg)  # fmt: skip
        if why is not None and self.fall_frame is None:  # the first fall counts
            self.fall_frame, self.fall_reason = k, why
        return self.fall_frame is not None and self.cfg.stop_on_fall

    def result_fields(self, fps: float, seconds: float) -> dict[str, object]:
        """The keyword arguments of :class:`TrackingResult` (the last frame holds the last control
        unless the run stopped at a fall)."""
        s, T = self.s, self.s.ref.shape[0]
        if self.fall_frame is None or not self.cfg.stop_on_fall:
            for arr in (self.tq, self.sat, self.fc, self.rf, self.rt, self.req, self.slip, self.slip_v):
                arr[T - 1] = arr[T - 2]
        w = s.weight
        return dict(
            qpos=self.qpos[:, : s.nqh], joint_error_m=self.err, joint_torques_n_m=self.tq, dof_names=s.act.dof_names,
            part_names=s.act.part_names, torque_limit_n_m=s.act.part_limit.copy(), saturation=self.sat, contact_force_n=self.fc,
            contact_force_qp_n=s.f_ref, residual_force_n=self.rf, residual_torque_n_m=self.rt,
            residual_force_m_g=np.linalg.norm(self.rf, axis=1) / w, residual_torque_m_g_m=np.linalg.norm(self.rt, axis=1) / w,
            required_residual_force_m_g=self.req, feedforward_residual_force_m_g=np.linalg.norm(s.tau_ff[:, :3], axis=1) / w,
            root_height_m=self.height, torso_tilt_deg=self.tilt, root_error_m=self.root_err, support_height_error_m=self.support_err,
            support_error_xy_m=self.support_xy, support_side=self.support_side, support_contact=self.support_contact,
            contact_slip_m_per_s=self.slip, contact_slip_velocity_m_per_s=self.slip_v, sole_pos_m=self.sole,
            ref_sole_pos_m=s.ref_sole_pos, fall_frame=self.fall_frame,
            time_to_fall_s=None if self.fall_frame is None else self.fall_frame / float(fps), fall_reason=self.fall_reason,
            mass_kg=s.info.mass_kg, fps=float(fps), seconds=seconds, n_substeps=s.substeps, config=self.cfg,
        )  # fmt: skip


def track_motion(model: mujoco.MjModel, qpos: np.ndarray, fps: float, config: TrackingControlConfig | None = None) -> TrackingResult:
    """Track ``qpos`` in simulation: inverse-dynamics feed-forward, PD feedback on the joints,
    a budgeted residual wrench on the root (module doc).

    Args:
        model: compiled world (humanoid first, then the scene; see
            :func:`lemo_phys.physics.world.build_world`); not modified (a copy is used).
        qpos: ``(T >= 3, nq_h)`` reference qpos of the humanoid (``nq_h <= model.nq``; the
            humanoid's columns come first), root quaternion wxyz.
        fps: frames per second of the reference.
        config: gains, limits, budget, fall rules; None = :func:`default_config`.

    Returns:
        :class:`TrackingResult`.

    Raises:
        InputError: bad shapes, non-finite values, bad fps, a model without the root body.
    """
    cfg = config if config is not None else default_config()
    qpos = check_tracking_inputs(model, qpos, fps)
    t_start = time.perf_counter()
    setup = prepare_tracking(model, qpos, fps, cfg, cfg.timestep_s)
    m, act, info, weight, substeps = setup.m, setup.act, setup.info, setup.weight, setup.substeps
    ref, v_ref, tau_ff, tau_id, v_mid = setup.ref, setup.v_ref, setup.tau_ff, setup.tau_id, setup.v_mid
    kp_j, kd_j = setup.kp_j, setup.kd_j
    T = qpos.shape[0]
    P, nv = len(act.part_names), m.nv
    rec = TrackingRecorder(setup, cfg)
    data = setup.start_data()
    jacp = np.zeros((3, nv))
    q_tgt = np.empty(m.nq)
    e = np.empty(nv)
    M = np.zeros((nv, nv))
    kp_r = np.array([cfg.kp_root_per_s2] * 6)
    kd_r = np.array([cfg.kd_root_per_s] * 6)

    rec.record(0, data)
    for t in range(T - 1):
        full_mass_matrix(m, data, M)
        M_root = M[:6, :6].copy()  # the root block: the residual's feedback acts through it
        for s in range(substeps):
            alpha = (s + 1) / substeps  # control towards the reference at the end of this step
            q_tgt[:] = ref[t]
            mujoco.mj_integratePos(m, q_tgt, v_mid[t], alpha / fps)
            vr = (1.0 - alpha) * v_ref[t] + alpha * v_ref[t + 1]
            ff = (1.0 - alpha) * tau_ff[t] + alpha * tau_ff[t + 1]
            mujoco.mj_differentiatePos(m, e, 1.0, data.qpos, q_tgt)
            # joints: feed-forward + stiffness + the kd * v_ref half of the damping (the
            # -kd * v half acts through the model's joint damping, implicitly)
            tj = ff[act.dofs] + kp_j * e[act.dofs] + kd_j * vr[act.dofs]
            step_sat = np.zeros(P)
            tj = act.clip(tj, step_sat)
            # root: the wrench the reference needs plus PD feedback through the root inertia;
            # the friction cones of the current contacts supply what they can, the rest is residual
            if cfg.root_tolerance_m > 0 or cfg.root_tolerance_rad > 0:
                fb = deadband_root_wrench(M_root, e[:6], vr[:6] - data.qvel[:6], cfg.kp_root_per_s2, cfg.kd_root_per_s,
                                          cfg.root_tolerance_m, cfg.root_tolerance_rad)  # fmt: skip
            else:
                fb = M_root @ (kp_r * e[:6] + kd_r * (vr[:6] - data.qvel[:6]))
            if cfg.residual_from_sim_contacts:
                w = (1.0 - alpha) * tau_id[t, :6] + alpha * tau_id[t + 1, :6] + fb
                w = w - _cone_supply(m, data, info, cfg, w, weight, jacp)
            else:
                w = ff[:6] + fb
            rec.step(data, w, tj, tj, step_sat)
        if rec.end_frame(t, data):
            break
    seconds = time.perf_counter() - t_start
    res = TrackingResult(**rec.result_fields(fps, seconds))
    log.info("tracking of %d frames (%d steps/frame) in %.2f s: %s, median residual %.3f m g", T, substeps, seconds,
             f"fell at {res.time_to_fall_s:.2f} s ({res.fall_reason})" if res.fell else "no fall", float(np.nanmedian(res.residual_force_m_g)))  # fmt: skip
    return res


def write_simulated_npz(path: str | Path, humanoid, result: TrackingResult, body=None, floor_z: float = 0.0) -> Path:
    """Write the trajectory the simulated body performed as a motion npz (``simulated.npz``).

    The project's motion format (:func:`lemo_phys.io.amass.write_motion_npz`: AMASS-style
    body-model parameters, axis-angle poses in radians, ``trans`` in metres, world z-up; with
    ``body`` also joints, markers and foot contacts) from the simulated qpos
    (:func:`lemo_phys.physics.qpos.qpos_to_motion`; the qpos root quaternion is wxyz). Frames
    after a fall (NaN) are left out.

    Args:
        path: output file (``.npz``).
        humanoid: the :class:`lemo_phys.physics.humanoid.Humanoid` the world was built from.
        result: from :func:`track_motion`.
        body: the body model (for joints/markers/contacts), or None (parameters only).
        floor_z: floor height, m.
    """
    from lemo_phys.io.amass import write_motion_npz
    from lemo_phys.physics.qpos import qpos_to_motion

    q = result.qpos[:, : humanoid.nq]
    n = result.valid_frames()
    if n < 1:  # frame 0 is the reference's own (finite): not a result of track_motion
        raise ValueError("the tracking result has no simulated frame to write")
    motion = qpos_to_motion(humanoid, q[:n], result.fps, body, floor_z=floor_z)
    return write_motion_npz(path, motion)
