"""What the retargeted reference itself demands of the robot: joint torques and a root wrench.

The tracker's feed-forward (:func:`lemo_phys.physics.tracking.reference_feedforward`, computed
once per tracking run in :func:`lemo_phys.retarget.tracking_result.tracking_setup`) is the
inverse dynamics of the reference (``mj_inverse`` on its qpos and smoothed qvel / qacc) less the
contact forces that best supply its root rows from friction cones at the reference's robot-floor
and robot-scene contacts. Its rows say what the motion needs, independent of any controller:

* the **joint rows** are the torque each motor must give to perform the reference exactly;
  compared with the motor's limit (``actuatorfrcrange``, :func:`lemo_phys.retarget.tracking_result.motor_limits`)
  they say whether the motion is within the robot's actuators;
* the **root rows** are the wrench no contact can supply (the "ghost" force and torque on the
  floating root): ~0 for a motion the robot's contacts can carry, about the body weight for a
  reference that floats above the floor, a spike where the root teleports.

:class:`ReferenceDemand` holds these per frame and summarises them; :func:`demand_from_feedforward`
builds one from a feed-forward (:func:`lemo_phys.retarget.tracking_result.reference_demand` from a
model and a reference, as the trackers compute it). The controller's own torque saturation (how hard the
tracker works to balance) is a different number (:class:`~lemo_phys.retarget.tracking_result.RobotTrackingResult`).

World z up, metres, seconds, radians, newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class ReferenceDemand:
    """Torques and root wrench the reference needs (``T`` frames, ``J`` scalar joints).

    Attributes:
        joint_names: the robot's 1-DoF joints in qpos order.
        motor_joints: ``(J,)`` bool, joints driven by a motor.
        joint_torque_n_m: ``(T, J)`` torque each joint needs to perform the reference, N m.
        torque_limit_n_m: ``(J,)`` the motor's limit, N m (``inf``: unlimited; 0 for passive joints).
        root_force_m_g: ``(T,)`` norm of the root force no contact supplies, in body weights.
        root_torque_m: ``(T,)`` norm of the root torque no contact supplies (about the root
            body's origin), normalised by m·g, m.
        mass_kg: robot mass, kg.
    """

    joint_names: tuple[str, ...]
    motor_joints: np.ndarray
    joint_torque_n_m: np.ndarray
    torque_limit_n_m: np.ndarray
    root_force_m_g: np.ndarray
    root_torque_m: np.ndarray
    mass_kg: float

    @property
    def n_frames(self) -> int:
        return int(self.joint_torque_n_m.shape[0])

    def torque_ratio(self) -> np.ndarray:
        """``(T, J)`` ``|torque| / limit`` of the motor-driven joints with a finite limit (0 elsewhere)."""
        lim = self.torque_limit_n_m
        judged = self.motor_joints & np.isfinite(lim) & (lim > 0)
        out = np.zeros_like(self.joint_torque_n_m)
        out[:, judged] = np.abs(self.joint_torque_n_m[:, judged]) / lim[judged]
        return out

    def over_limit(self) -> np.ndarray:
        """``(T, J)`` bool: the joint needs more than its motor's torque limit in that frame."""
        return self.torque_ratio() > 1.0

    def over_limit_frames_ratio(self) -> float:
        """Share of frames in which some motor-driven joint needs more than its limit."""
        return float(self.over_limit().any(axis=1).mean()) if self.n_frames else 0.0

    def root_force_frames_ratio(self, threshold_m_g: float) -> float:
        """Share of frames whose unsupplied root force exceeds ``threshold_m_g`` body weights."""
        return float((self.root_force_m_g > threshold_m_g).mean()) if self.n_frames else 0.0

    def per_joint(self) -> dict[str, dict[str, float | None]]:
        """Per motor-driven joint: limit (N m, None = unlimited), peak and median |torque| needed
        (N m), peak ``|torque| / limit`` and share of frames over the limit."""
        ratio, over = self.torque_ratio(), self.over_limit()
        out: dict[str, dict[str, float | None]] = {}
        for j, name in enumerate(self.joint_names):
            if not self.motor_joints[j]:
                continue
            lim = float(self.torque_limit_n_m[j])
            tq = np.abs(self.joint_torque_n_m[:, j])
            out[name] = {
                "limit_n_m": lim if math.isfinite(lim) else None,
                "peak_n_m": float(tq.max()) if len(tq) else 0.0,
                "median_n_m": float(np.median(tq)) if len(tq) else 0.0,
                "peak_limit_ratio": float(ratio[:, j].max()) if math.isfinite(lim) and len(tq) else None,
                "over_limit_frames_ratio": float(over[:, j].mean()) if len(tq) else 0.0,
            }
        return out

    def summary(self, root_force_threshold_m_g: float = 0.1) -> dict[str, float | str | None]:
        """JSON-ready scalars (units in the keys); ``root_force_frames_ratio`` counts frames over
        ``root_force_threshold_m_g``."""
        pj = self.per_joint()
        worst = max(pj.items(), key=lambda kv: kv[1]["peak_limit_ratio"] or 0.0) if pj else ("", {"peak_limit_ratio": None})
        return {
            "over_limit_frames_ratio": self.over_limit_frames_ratio(),
            "peak_limit_ratio": worst[1]["peak_limit_ratio"],
            "most_demanding_joint": worst[0] or None,
            "median_root_force_m_g": float(np.median(self.root_force_m_g)) if self.n_frames else None,
            "p90_root_force_m_g": float(np.percentile(self.root_force_m_g, 90)) if self.n_frames else None,
            "max_root_force_m_g": float(self.root_force_m_g.max()) if self.n_frames else None,
            "median_root_torque_m": float(np.median(self.root_torque_m)) if self.n_frames else None,
            "root_force_threshold_m_g": float(root_force_threshold_m_g),
            "root_force_frames_ratio": self.root_force_frames_ratio(root_force_threshold_m_g),
        }


def demand_from_feedforward(tau_ff: np.ndarray, joint_names: tuple[str, ...], dofs: np.ndarray, motor: np.ndarray, limit_n_m: np.ndarray,
                            mass_kg: float, gravity_m_per_s2: float) -> ReferenceDemand:  # fmt: skip
    """:class:`ReferenceDemand` of a feed-forward ``tau_ff (T, nv)`` (root rows 0:6: force then
    torque; ``dofs (J,)`` the scalar joints' dof indices, ``motor``/``limit_n_m`` as
    :func:`~lemo_phys.retarget.tracking_result.motor_limits` gives them)."""
    tau_ff = np.asarray(tau_ff, dtype=np.float64)
    if tau_ff.ndim != 2 or tau_ff.shape[1] < 6:
        raise ValueError(f"tau_ff must be (T, nv >= 6), got {tau_ff.shape}")
    weight = float(mass_kg) * float(gravity_m_per_s2)
    if not weight > 0:
        raise ValueError(f"the robot's weight must be positive, got {weight}")
    return ReferenceDemand(
        joint_names=tuple(joint_names), motor_joints=np.asarray(motor, dtype=bool), joint_torque_n_m=tau_ff[:, np.asarray(dofs, dtype=int)],
        torque_limit_n_m=np.asarray(limit_n_m, dtype=np.float64), root_force_m_g=np.linalg.norm(tau_ff[:, :3], axis=1) / weight,
        root_torque_m=np.linalg.norm(tau_ff[:, 3:6], axis=1) / weight, mass_kg=float(mass_kg),
    )  # fmt: skip


__all__ = ["ReferenceDemand", "demand_from_feedforward"]
