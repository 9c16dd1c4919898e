"""What a robot-tracking run measures, and the options every robot controller shares.

:class:`RobotTrackingConfig` holds the servo gains, the feed-forward's contact-QP options, the
physics step, the fall rules and the verdict limits (the PD tracker of
:mod:`lemo_phys.retarget.tracking` uses all of them; the MPC of :mod:`lemo_phys.retarget.tracking_mpc`
all but the balance feedback). :class:`RobotTrackingResult` is the outcome of either controller:
time-to-fall, joint and retarget-site errors, torques and their saturation per joint, contact
force, the simulated qpos; :func:`write_tracked_npz` writes it (``robot_tracked.npz``).
:func:`motor_limits` says which joints a motor drives and its torque limit.

World z up, metres, seconds, radians, newtons.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.physics.checks import Criterion, Verdict, finite_difference_qvel_qacc
from lemo_phys.physics.checks.replay import ModelInfo, analyse_model
from lemo_phys.physics.tracking import TrackingControlConfig, reference_feedforward
from lemo_phys.retarget.checks import joint_torque_limits
from lemo_phys.retarget.tracking_demand import ReferenceDemand, demand_from_feedforward
from lemo_phys.utils.atomic import write_npz

#: MuJoCo joint types with one scalar dof (the robot's actuated joints)
SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))

@dataclass(frozen=True)
class RobotTrackingConfig:
    """Options of :func:`track_robot` (units in the names; defaults chosen on the tuning set of
    ``scripts/bench_robot_tracking.py``, see ``docs/retarget.md``).

    Attributes:
        kp_per_limit_per_rad: joint stiffness per N m of the joint's torque limit, 1/rad
            (``kp = kp_per_limit_per_rad x limit`` N m/rad; default 5: a joint saturates at
            0.2 rad of error).
        default_kp_n_m_per_rad: stiffness of a motor-driven joint without a torque limit, N m/rad.
        kd_s: joint damping ``kd = kd_s x kp`` (N m s/rad), s (default 0.05).
        feedforward: add the reference's inverse-dynamics joint torques (default True).
        balance: stance-leg balance feedback (default True): the root wrench
            ``W = M_root (kp_root e + kd_root de)`` (``M_root`` the 6x6 root block of the mass
            matrix, ``e`` the root's pose error) is produced through the legs of the feet in
            contact, ``tau_leg = -B^T A^-T W_foot`` (``A``, ``B``: the foot's 6-D Jacobian
            columns of the root and of the leg joints; the foot held by the ground), ``W`` shared
            by the feet in proportion to their contact force. No force acts on the root itself.
        kp_root_per_s2: balance stiffness, 1/s^2 (default 100).
        kd_root_per_s: balance damping, 1/s (default 20).
        mu: friction coefficient of the feed-forward's contact cones (default 0.8).
        cone_facets: friction-pyramid edges (default 4).
        qp_reg: Tikhonov weight on the pyramid coefficients, body-weight units (default 1e-4).
        contact_margin_m: reference robot-environment pairs closer than this supply the
            feed-forward's contact forces, m (default 0.02).
        max_contacts_per_pair, max_contacts: contact pruning of the feed-forward (4, 24).
        smooth_window_s: Savitzky-Golay window of the reference velocity/acceleration, s (0.2).
        timestep_s: physics step, s (rounded to whole steps per frame; 0: the robot MJCF's
            ``opt.timestep``, 2 ms for G1 and T1). Default 0.
        fall_height_fraction: fallen when the pelvis height above the floor drops below this
            fraction of the reference's (default 0.5).
        fall_tilt_deg: ... or the torso's up axis tilts this much more than the reference's (60).
        lost_error_m: ... or the mean retarget-site error exceeds this, m (default 0.3).
        stop_on_fall: stop at a fall (later frames NaN; default True).
        torso_body: body whose tilt is watched ("" = the robot's root body; default "torso_link",
            the root when the robot has no such body).
        max_site_error_m: verdict: the mean retarget-site position error a performed motion
            stays within, m (default 0.10; tuning ground-truth walks that stay up: 7.0-9.5 cm).
        max_reference_over_limit_frames_ratio: verdict: at most this share of frames in which
            the reference itself needs more than a motor's torque limit (its inverse dynamics with
            friction-cone contacts, :mod:`lemo_phys.retarget.tracking_demand`; default 0.02;
            tuning ground truth: 0 %, peak 0.75 of a limit; docs/retarget.md round 5).
        max_reference_root_force_m_g: verdict: the largest per-frame root force the reference
            needs that no friction-cone contact supplies, body weights (default 0.1; tuning
            ground truth: at most 0.02; a reference floated 3 cm: about 1; a 10 cm teleport: 0.21-0.26).
        judge: turn the measurement into a pass/fail verdict (default True; False: "not
            judged", the measurement only). The verdict is no fall, mean site error, and the
            reference's torque and root-force demand; the controller's own torque saturation is
            reported, not judged (it measures the MPC's balance effort on G1's small soles: clean
            walks 12-29 % of frames). On the test suite (G1, run once after the choice on
            tuning) it passes 8/8 clean ground truths and fails 8/8 of each floated (3, 10 cm)
            and teleported (10, 30 cm) reference (docs/retarget.md round 5).
    """

    kp_per_limit_per_rad: float = 5.0
    default_kp_n_m_per_rad: float = 100.0
    kd_s: float = 0.05
    feedforward: bool = True
    balance: bool = True
    kp_root_per_s2: float = 100.0
    kd_root_per_s: float = 20.0
    mu: float = 0.8
    cone_facets: int = 4
    qp_reg: float = 1e-4
    contact_margin_m: float = 0.02
    max_contacts_per_pair: int = 4
    max_contacts: int = 24
    smooth_window_s: float = 0.2
    timestep_s: float = 0.0
    fall_height_fraction: float = 0.5
    fall_tilt_deg: float = 60.0
    lost_error_m: float = 0.3
    stop_on_fall: bool = True
    torso_body: str = "torso_link"
    max_site_error_m: float = 0.10
    max_reference_over_limit_frames_ratio: float = 0.02
    max_reference_root_force_m_g: float = 0.1
    judge: bool = True

    def __post_init__(self) -> None:
        for name in ("kp_per_limit_per_rad", "default_kp_n_m_per_rad", "kd_s", "kp_root_per_s2", "kd_root_per_s", "mu", "qp_reg", "contact_margin_m", "smooth_window_s",
                     "timestep_s", "fall_height_fraction", "fall_tilt_deg", "lost_error_m", "max_site_error_m",
                     "max_reference_over_limit_frames_ratio", "max_reference_root_force_m_g"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"RobotTrackingConfig.{name} must be a finite number >= 0, got {v!r}")
        if self.cone_facets < 3:
            raise ConfigError(f"RobotTrackingConfig.cone_facets must be >= 3, got {self.cone_facets}")

    def control_config(self) -> TrackingControlConfig:
        """The human tracker's config carrying this one's contact-QP and fall options (for the
        shared :func:`~lemo_phys.physics.tracking.reference_feedforward` and :func:`~lemo_phys.physics.tracking.fall_reason`)."""
        return TrackingControlConfig(mu=self.mu, cone_facets=self.cone_facets, qp_reg=self.qp_reg, contact_margin_m=self.contact_margin_m,
                                     max_contacts_per_pair=self.max_contacts_per_pair, max_contacts=self.max_contacts,
                                     smooth_window_s=self.smooth_window_s, fall_height_fraction=self.fall_height_fraction,
                                     fall_tilt_deg=self.fall_tilt_deg, lost_error_m=self.lost_error_m)  # fmt: skip

    def to_json(self) -> dict[str, object]:
        return asdict(self)


def default_config() -> RobotTrackingConfig:
    """The defaults (see :class:`RobotTrackingConfig`)."""
    return RobotTrackingConfig()


@dataclass
class RobotTrackingResult:
    """Outcome of :func:`track_robot` (``T`` frames at ``fps``; NaN after a stop at a fall).

    Attributes:
        qpos: ``(T, nq)`` simulated qpos at the frame times (root xyz m, root quaternion WXYZ,
            joint angles rad in ``joint_names`` order).
        reference_qpos: ``(T, nq)`` the tracked (retargeted) qpos.
        joint_names: the robot's 1-DoF joints in qpos order.
        motor_joints: ``(J,)`` bool, joints driven by a motor (the others are passive).
        joint_error_rad: ``(T,)`` mean ``|q - q_ref|`` over the motor-driven joints, rad.
        site_names: the retarget sites; ``site_error_m`` ``(T,)`` their mean position error, m.
        torques_n_m: ``(T, J)`` motor torque per joint, mean over the frame's physics steps, N m.
        torque_limit_n_m: ``(J,)`` N m (``inf``: unlimited; 0 for passive joints).
        saturation: ``(T, J)`` share of each frame's physics steps the joint's torque was at its limit.
        contact_force_n: ``(T, 3)`` MuJoCo's robot-environment contact force on the robot (world sum), N.
        unsupplied_root_force_m_g: ``(T,)`` the reference's root force that no friction-cone
            contact supplies (feed-forward root rows; not applied), in body weights.
        root_height_m, torso_tilt_deg: ``(T,)`` of the simulated robot.
        fall_frame, time_to_fall_s, fall_reason: first fallen frame, its time (s), why
            ("unstable", "height", "tilt", "lost"), or None.
        mass_kg, fps, seconds, n_substeps: robot mass, frame rate, wall time, physics steps per frame.
        config: the configuration used.
        demand: what the reference itself needs (joint torques against the limits, unsupplied
            root wrench; :class:`~lemo_phys.retarget.tracking_demand.ReferenceDemand`), None
            when not computed (the verdict then judges only the fall and the site error).
    """

    qpos: np.ndarray
    reference_qpos: np.ndarray
    joint_names: tuple[str, ...]
    motor_joints: np.ndarray
    joint_error_rad: np.ndarray
    site_names: tuple[str, ...]
    site_error_m: np.ndarray
    torques_n_m: np.ndarray
    torque_limit_n_m: np.ndarray
    saturation: np.ndarray
    contact_force_n: np.ndarray
    unsupplied_root_force_m_g: np.ndarray
    root_height_m: np.ndarray
    torso_tilt_deg: np.ndarray
    fall_frame: int | None
    time_to_fall_s: float | None
    fall_reason: str | None
    mass_kg: float
    fps: float
    seconds: float
    n_substeps: int
    config: RobotTrackingConfig = field(default_factory=RobotTrackingConfig, repr=False)
    demand: ReferenceDemand | None = field(default=None, repr=False)

    @property
    def controller(self) -> str:
        """The controller that produced the result ("pd": :func:`lemo_phys.retarget.tracking.track_robot`)."""
        return "pd"

    def config_json(self) -> dict[str, object]:
        """The controller's configuration as JSON."""
        return self.config.to_json()

    @property
    def fell(self) -> bool:
        return self.fall_frame is not None

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    def valid_frames(self) -> int:
        """Frames simulated (all, or those before the stop at a fall)."""
        return int(np.isfinite(self.qpos).all(axis=1).sum())

    def saturated_frames_ratio(self) -> float:
        """Share of simulated frames in which some motor was at its limit (in any physics step)."""
        ok = np.isfinite(self.saturation).all(axis=1)
        return float((self.saturation[ok] > 0).any(axis=1).mean()) if ok.any() else 0.0

    def per_joint(self) -> dict[str, dict[str, float | None]]:
        """Per motor-driven joint: limit (N m, None = unlimited), peak |torque| (N m), share of
        simulated frames with the joint at its limit, mean |angle error| (rad)."""
        ok = np.isfinite(self.qpos).all(axis=1)
        out: dict[str, dict[str, float | None]] = {}
        err = np.abs(self.qpos[ok, 7:] - self.reference_qpos[ok, 7:])
        for j, name in enumerate(self.joint_names):
            if not self.motor_joints[j]:
                continue
            lim = float(self.torque_limit_n_m[j])
            tq = self.torques_n_m[ok, j]
            out[name] = {
                "limit_n_m": lim if math.isfinite(lim) else None,
                "peak_n_m": float(np.nanmax(np.abs(tq))) if np.isfinite(tq).any() else 0.0,
                "saturated_frames_ratio": float((self.saturation[ok, j] > 0).mean()) if ok.any() else 0.0,
                "mean_error_rad": float(err[:, j].mean()) if len(err) else 0.0,
            }
        return out

    def summary(self) -> dict[str, float | int | bool | str | None]:
        """JSON-ready scalars (units in the keys)."""

        def stat(x: np.ndarray, f) -> float | None:
            x = x[np.isfinite(x)]
            return float(f(x)) if len(x) else None

        pj = self.per_joint()
        worst = max(pj.items(), key=lambda kv: kv[1]["saturated_frames_ratio"] or 0.0) if pj else ("", {"saturated_frames_ratio": 0.0})
        if not worst[1]["saturated_frames_ratio"]:
            worst = ("", {"saturated_frames_ratio": 0.0})
        return {
            "frames": self.n_frames,
            "frames_simulated": self.valid_frames(),
            "fps": self.fps,
            "fell": self.fell,
            "fall_frame": self.fall_frame,
            "time_to_fall_s": self.time_to_fall_s,
            "fall_reason": self.fall_reason,
            "mean_joint_error_rad": stat(self.joint_error_rad, np.mean),
            "max_joint_error_rad": stat(self.joint_error_rad, np.max),
            "mean_site_error_m": stat(self.site_error_m, np.mean),
            "max_site_error_m": stat(self.site_error_m, np.max),
            "saturated_frames_ratio": self.saturated_frames_ratio(),
            "max_joint_saturation_ratio": float(worst[1]["saturated_frames_ratio"] or 0.0),
            "most_saturated_joint": worst[0] or None,
            "median_unsupplied_root_force_m_g": stat(self.unsupplied_root_force_m_g, np.median),
            **self._demand_summary(),
            "mass_kg": self.mass_kg,
            "n_substeps": self.n_substeps,
            "seconds": self.seconds,
            "seconds_per_100_frames": 100.0 * self.seconds / max(1, self.valid_frames()),  # per frame actually simulated
        }

    def _demand_summary(self) -> dict[str, float | str | None]:
        """The reference demand's scalars, keys prefixed ``reference_`` (empty without a demand)."""
        if self.demand is None:
            return {}
        d = self.demand.summary(self.config.max_reference_root_force_m_g)
        return {
            "reference_over_limit_frames_ratio": d["over_limit_frames_ratio"],
            "reference_peak_limit_ratio": d["peak_limit_ratio"],
            "reference_most_demanding_joint": d["most_demanding_joint"],
            "reference_median_root_force_m_g": d["median_root_force_m_g"],
            "reference_max_root_force_m_g": d["max_root_force_m_g"],
            "reference_root_force_frames_ratio": d["root_force_frames_ratio"],
            "reference_median_root_torque_m": d["median_root_torque_m"],
        }

    def criteria(self) -> tuple[Criterion, ...]:
        """The verdict's criteria: frames lost to a fall, mean site error, and (with a demand)
        the reference's frames over a torque limit and its largest unsupplied root force."""
        s, cfg = self.summary(), self.config
        T = self.n_frames
        crit = [
            Criterion("frames simulated before a fall", 100.0 * (T - (self.fall_frame if self.fell else T)) / max(T, 1), 0.0, "% of frames lost"),
            Criterion("mean retarget-site error in simulation", 100.0 * float(s["mean_site_error_m"] or 0.0), 100.0 * cfg.max_site_error_m, "cm"),
        ]
        if self.demand is not None:
            crit.append(Criterion("frames in which the reference needs more than a motor's torque limit", 100.0 * float(s["reference_over_limit_frames_ratio"]),
                                  100.0 * cfg.max_reference_over_limit_frames_ratio, "%"))  # fmt: skip
            crit.append(Criterion("largest root force of the reference that no contact supplies", float(s["reference_max_root_force_m_g"]),
                                  cfg.max_reference_root_force_m_g, "m g"))  # fmt: skip
        return tuple(crit)

    def verdict(self) -> Verdict:
        """"robot_tracking": pass when the robot performs the motion in simulation with its own
        motors (no fall, mean site error within the limit) and the reference itself is within the
        robot's means (:meth:`criteria`). The controller's torque saturation is in the reason as
        a measurement; it is not judged."""
        s, cfg = self.summary(), self.config
        crit = self.criteria()
        worst = sorted(((v["saturated_frames_ratio"] or 0.0, k) for k, v in self.per_joint().items()), reverse=True)[:3]
        worst_txt = ", ".join(f"{k} {100 * r:.0f} %" for r, k in worst if r > 0)
        how = (f"mean site error {100 * float(s['mean_site_error_m'] or 0):.1f} cm, joint error {float(s['mean_joint_error_rad'] or 0):.3f} rad; "
               f"the controller has a motor at its limit in {100 * float(s['saturated_frames_ratio']):.0f} % of frames"
               + (f" (most: {worst_txt})" if worst_txt else ""))  # fmt: skip
        if self.demand is not None:
            how += (f"; the reference needs more than a motor's limit in {100 * float(s['reference_over_limit_frames_ratio']):.0f} % of frames "
                    f"(peak {float(s['reference_peak_limit_ratio'] or 0):.2f} of the limit, {s['reference_most_demanding_joint'] or '-'}) "
                    f"and a root force up to {float(s['reference_max_root_force_m_g']):.2f} m g that no contact supplies")  # fmt: skip
        if self.fell:
            fail = f"the robot falls after {self.time_to_fall_s:.2f} s ({self.fall_reason}) with its own motors; {how}"
        elif not all(c.passed for c in crit[2:]):
            fail = f"the reference is beyond the robot (torque or unsupplied root force); {how}"
        else:
            fail = f"the robot stays up but does not perform the motion: {how}"
        verdict = Verdict.judge("robot_tracking", crit, fail, f"the robot performs the motion in simulation with its own motors ({how})")
        if cfg.judge:
            return verdict
        return Verdict("robot_tracking", "not judged", crit, f"not judged (RobotTrackingConfig.judge is off, docs/retarget.md); measured: {verdict.reason}")

    def to_json(self) -> dict[str, object]:
        """Summary, per-joint numbers and the config (``robot_checks.json`` ``tracking``)."""
        out = {"controller": self.controller, "summary": self.summary(), "per_joint": self.per_joint(), "config": self.config_json(),
               "verdict": self.verdict().to_json()}  # fmt: skip
        if self.demand is not None:
            out["reference_demand"] = {"summary": self.demand.summary(self.config.max_reference_root_force_m_g), "per_joint": self.demand.per_joint()}
        return out


def torso_body_id(model: mujoco.MjModel, name: str, root: int) -> int:
    """The body ``name`` (its id), or ``root`` when the model has no such body or ``name`` is empty."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) if name else -1
    return int(bid) if bid >= 0 else root


def motor_limits(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot's 1-DoF joints after the free root: their dof indices ``(J,)``, whether a motor
    drives each (an actuator on the joint, or an ``actuatorfrcrange``), and each motor's torque
    limit ``(J,)`` N m (:func:`lemo_phys.retarget.checks.joint_torque_limits`; ``inf`` when the
    MJCF gives none, 0 for a passive joint)."""
    joints = [j for j in range(model.njnt) if int(model.jnt_type[j]) in SCALAR_JOINTS]
    dofs = np.array([int(model.jnt_dofadr[j]) for j in joints], dtype=int)
    driven = {int(model.actuator_trnid[a, 0]) for a in range(model.nu) if int(model.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)}
    motor = np.array([j in driven or bool(model.jnt_actfrclimited[j]) for j in joints], dtype=bool)
    lim_by_dof = joint_torque_limits(model)
    limit = np.array([lim_by_dof.get(int(d), math.inf) if m else 0.0 for d, m in zip(dofs, motor)])
    return dofs, motor, limit



@dataclass
class TrackingSetup:
    """What both robot trackers derive from the model and the reference before stepping.

    Attributes:
        model: a copy of the robot-in-scene model whose timestep divides a frame into
            ``substeps`` physics steps.
        substeps: physics steps per frame.
        info: :func:`lemo_phys.physics.checks.replay.analyse_model` of ``model``.
        v_ref: ``(T, nv)`` reference velocities (the checks' smoothed finite differences).
        tau_ff: ``(T, nv)`` the reference's inverse dynamics less the friction-cone contact
            forces (:func:`lemo_phys.physics.tracking.reference_feedforward`; zeros without the
            feed-forward), N / N m.
        demand: the reference's torque and root-force demand (that feed-forward's rows, computed
            with or without the feed-forward switch).
    """

    model: mujoco.MjModel
    substeps: int
    info: ModelInfo
    v_ref: np.ndarray
    tau_ff: np.ndarray
    demand: ReferenceDemand


def tracking_setup(model: mujoco.MjModel, qpos: np.ndarray, fps: float, cfg: RobotTrackingConfig) -> TrackingSetup:
    """:class:`TrackingSetup` of the checked ``qpos (T, nq)`` at ``fps`` under ``cfg`` (its
    timestep, smoothing window and feed-forward switch; the reference's inverse dynamics is
    computed either way, for the demand); ``model`` is not modified."""
    m = copy.deepcopy(model)
    if cfg.timestep_s > 0:
        m.opt.timestep = cfg.timestep_s
    substeps = max(1, int(round(1.0 / (fps * m.opt.timestep))))
    m.opt.timestep = 1.0 / (fps * substeps)
    info = analyse_model(m)
    v_ref, a_ref = finite_difference_qvel_qacc(m, qpos, fps, cfg.smooth_window_s)
    ff = reference_feedforward(m, qpos, v_ref, a_ref, fps, cfg.control_config())[0]
    dofs, motor, limit = motor_limits(m)
    names = tuple(m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in SCALAR_JOINTS)
    demand = demand_from_feedforward(ff, names, dofs, motor, limit, info.mass_kg, info.gravity_m_per_s2)
    tau_ff = ff if cfg.feedforward else np.zeros((qpos.shape[0], m.nv))
    return TrackingSetup(m, substeps, info, v_ref, tau_ff, demand)


def reference_demand(model: mujoco.MjModel, qpos: np.ndarray, fps: float, config: RobotTrackingConfig | None = None) -> ReferenceDemand:
    """What the reference ``qpos (T, nq)`` at ``fps`` needs of the robot in the robot-in-scene
    ``model`` (joint torques against the limits, unsupplied root wrench;
    :class:`~lemo_phys.retarget.tracking_demand.ReferenceDemand`), with the contact-QP, smoothing
    and timestep options of ``config`` (None: the defaults), as the trackers compute it.

    Raises:
        InputError: bad shapes, non-finite values or fps (as the trackers).
    """
    cfg = config if config is not None else RobotTrackingConfig()
    return tracking_setup(model, check_robot_inputs(model, qpos, fps), fps, cfg).demand


def named_ids(model: mujoco.MjModel, names: tuple[str, ...], kind: str) -> np.ndarray:
    """``(len(names),)`` ids of the ``kind`` (``"site"`` or ``"body"``) objects ``names``.

    Raises:
        InputError: a name the model lacks (the message names it).
    """
    obj = {"site": mujoco.mjtObj.mjOBJ_SITE, "body": mujoco.mjtObj.mjOBJ_BODY}[kind]
    ids = np.array([mujoco.mj_name2id(model, obj, n) for n in names], dtype=int)
    missing = [n for n, i in zip(names, ids) if i < 0]
    if missing:
        what = "site" if kind == "site" else "foot body"
        raise InputError(f"{what} {missing[0]!r} is not in the robot model")
    return ids


def check_robot_inputs(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """``qpos`` as float64 after checking it against the robot model (shape ``(T >= 3, nq)``,
    finite), ``fps`` (positive, finite) and the model (free root joint first).

    Raises:
        InputError: when one of them is not so.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[0] < 3 or qpos.shape[1] != model.nq:
        raise InputError(f"robot qpos must be (T >= 3, {model.nq}), got {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise InputError("robot qpos has non-finite values")
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive and finite, got {fps}")
    if model.njnt == 0 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise InputError("the robot model's first joint must be its free root joint")
    return qpos


def write_tracked_npz(path: str | Path, result: RobotTrackingResult, robot_name: str = "") -> Path:
    """Write the simulated robot trajectory (``robot_tracked.npz``), atomically.

    Keys: ``fps``; ``qpos (T', nq)`` the frames simulated (up to and including a fall), root
    xyz (m), root quaternion **WXYZ**, joint angles (rad) in ``joint_names`` order (the layout of
    ``robot_motion.npz``); ``reference_qpos (T, nq)``; ``joint_names``; ``joint_error_rad (T',)``;
    ``site_names``, ``site_error_m (T',)``; ``torques_n_m (T', J)``, ``torque_limit_n_m (J,)``
    (``inf`` unlimited, 0 passive), ``saturation (T', J)``; ``contact_force_n (T', 3)``;
    ``time_to_fall_s`` (NaN: no fall); ``fall_reason`` ("" none); ``robot``; ``conventions`` (JSON).
    """
    n = result.valid_frames()
    if n < 1:
        raise ValueError("the tracking result has no simulated frame to write")
    conv = {"units": "metres, seconds, radians, newtons", "up": "z", "quaternion_order": "wxyz", "fps": result.fps,
            "qpos": "root xyz, root quaternion wxyz, joint angles in joint_names order"}  # fmt: skip
    return write_npz(path, {
        "fps": np.float64(result.fps),
        "qpos": result.qpos[:n],
        "reference_qpos": result.reference_qpos,
        "joint_names": np.array(result.joint_names),
        "joint_error_rad": result.joint_error_rad[:n],
        "site_names": np.array(result.site_names),
        "site_error_m": result.site_error_m[:n],
        "torques_n_m": result.torques_n_m[:n],
        "torque_limit_n_m": result.torque_limit_n_m,
        "saturation": result.saturation[:n],
        "contact_force_n": result.contact_force_n[:n],
        "time_to_fall_s": np.float64(np.nan if result.time_to_fall_s is None else result.time_to_fall_s),
        "fall_reason": np.array(result.fall_reason or ""),
        "robot": np.array(robot_name),
        "conventions": np.array(json.dumps(conv)),
    })  # fmt: skip



__all__ = ["SCALAR_JOINTS", "RobotTrackingConfig", "RobotTrackingResult", "check_robot_inputs", "default_config", "motor_limits",
           "reference_demand", "torso_body_id", "write_tracked_npz"]  # fmt: skip
