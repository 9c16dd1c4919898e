"""Stance-leg balance feedback for the simulated humanoid: a root wrench made by the legs.

The root of the simulated body has no actuator; a controller that wants to push it back towards
the reference must do so through the ground. For each foot in contact (MuJoCo's contacts with the
environment, shared by their normal force), the leg's joint torques

    tau_leg = share x (-B^T A^-T) W

make the ground push the root with the wrench ``W`` (``A``: the foot body's 6-D Jacobian columns
of the free root, ``B``: those of the leg's joints between the root and the foot; quasi-static,
the foot held by the contact). ``W = M_root (kp e + kd de)`` is the root PD wrench on the root's
error to the reference (``M_root`` the 6x6 root block of the mass matrix), the same law as the
residual root feedback of :mod:`lemo_phys.physics.tracking`, so the legs realise what the residual
would otherwise supply. The same law as the robot tracker's stance-leg term
(:mod:`lemo_phys.retarget.tracking`), for the humanoid's ball joints.

Conventions: world z-up, metres, seconds, newtons; the wrench rows are the free joint's (force
world frame, torque root-body frame), as ``qfrc`` of the root dofs.
"""

from __future__ import annotations

import mujoco
import numpy as np

from lemo_phys.errors import InputError

#: the humanoid's foot bodies (each with its toes' subtree) and so its legs
DEFAULT_FEET: tuple[str, ...] = ("left_ankle", "right_ankle")


class StanceLegs:
    """The feet of the simulated body and the leg dofs between its root and each foot.

    Args:
        m: the simulated model (humanoid or robot first, its free root joint at dof 0).
        env_geom: ``(ngeom,)`` bool, the environment's geoms (contacts with them support a foot).
        feet: foot body names (each foot's contacts are those of its subtree's geoms).
        actuated_dofs: only these dofs make up the legs (a robot's motor dofs); None: every
            non-free joint dof between the root and the foot.

    Attributes:
        feet: foot body ids; dofs: per foot, its leg's dofs (sorted); cols: per foot, the
            positions of those dofs in ``actuated_dofs`` (None without it).
    """

    def __init__(self, m: mujoco.MjModel, env_geom: np.ndarray, feet: tuple[str, ...] = DEFAULT_FEET,
                 actuated_dofs: np.ndarray | None = None) -> None:  # fmt: skip
        self.feet: list[int] = []
        self.dofs: list[np.ndarray] = []
        where = None if actuated_dofs is None else {int(d): i for i, d in enumerate(actuated_dofs)}
        for name in feet:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                raise InputError(f"foot body {name!r} is not in the simulated model")
            chain, k = [], b
            while k > 0:
                for j in range(int(m.body_jntadr[k]), int(m.body_jntadr[k]) + int(m.body_jntnum[k])):
                    if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE):
                        n = 3 if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL) else 1
                        chain += [d for d in range(int(m.jnt_dofadr[j]), int(m.jnt_dofadr[j]) + n) if where is None or d in where]
                k = int(m.body_parentid[k])
            self.feet.append(int(b))
            self.dofs.append(np.array(sorted(chain), dtype=int))
        self.foot_of_geom = np.full(m.ngeom, -1, dtype=int)
        for i, b in enumerate(self.feet):
            sub = {b}
            for c in range(b + 1, m.nbody):
                if int(m.body_parentid[c]) in sub:
                    sub.add(c)
            self.foot_of_geom[np.isin(m.geom_bodyid, list(sub))] = i
        self.cols = None if where is None else [np.array([where[int(d)] for d in dofs], dtype=int) for dofs in self.dofs]
        self.env_geom = np.asarray(env_geom, dtype=bool)
        self._jacp, self._jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self._f = np.zeros(6)

    def gains(self, m: mujoco.MjModel, d: mujoco.MjData, columns: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per foot in contact now: ``(leg dofs, share x (-B^T A^-T))`` with the ``(n_leg, 6)``
        matrix mapping a root wrench to the leg's joint torques; [] when no foot touches.
        ``columns``: the leg as positions in ``actuated_dofs`` (:attr:`cols`) instead of dofs."""
        if columns and self.cols is None:
            raise ValueError("StanceLegs.gains(columns=True) needs actuated_dofs")
        force = np.zeros(len(self.feet))
        for i in range(d.ncon):
            c = d.contact[i]
            if c.efc_address < 0:
                continue
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            foot = self.foot_of_geom[g1] if self.env_geom[g2] else self.foot_of_geom[g2] if self.env_geom[g1] else -1
            if foot >= 0:
                mujoco.mj_contactForce(m, d, i, self._f)
                force[foot] += abs(self._f[0])
        total = float(force.sum())
        out: list[tuple[np.ndarray, np.ndarray]] = []
        if total <= 0:
            return out
        for i, b in enumerate(self.feet):
            if force[i] <= 0 or not len(self.dofs[i]):
                continue
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, b)
            J6 = np.vstack([self._jacp, self._jacr])
            A, B = J6[:, :6], J6[:, self.dofs[i]]
            out.append((self.cols[i] if columns else self.dofs[i], (force[i] / total) * (-B.T @ np.linalg.pinv(A.T))))
        return out

    @staticmethod
    def torques(stance: list[tuple[np.ndarray, np.ndarray]], wrench: np.ndarray, nv: int) -> np.ndarray:
        """``(nv,)`` generalized leg torques that make the stance feet push the root with ``wrench`` (6,)."""
        tau = np.zeros(nv)
        for dofs, G in stance:
            tau[dofs] += G @ wrench
        return tau
