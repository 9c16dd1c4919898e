"""Contact-force estimation: which part of the required root wrench can contacts explain?

Given, for every frame ``t``, the generalized force ``b_t`` (6,) that the environment
must supply at the free root joint (from inverse dynamics) and the active contacts
``c`` with world points ``p_c``, unit normals ``n_c`` (pointing from the environment
into the robot/body) and root-column contact Jacobians ``J_c`` (3, 6) (so a world force
``f_c`` at ``p_c`` contributes ``J_c^T f_c`` to the root's generalized force), we solve

    min_f  || sum_c J_c^T f_c - b_t ||^2 + reg * sum_c ||f_c||^2
    s.t.   f_c inside the linearised friction cone of contact c
           (f_c = sum_k lambda_ck d_ck, lambda >= 0, d_ck = n_c + mu * t_k: a pyramid of
           ``facets`` edge directions, which also makes the normal force non-negative).

The residual ``sum_c J_c^T f_c - b_t`` is the "ghost force": what no admissible contact
force can supply. Each frame's QP (``C * facets`` variables, dense) is solved with CasADi's
``conic`` interface (plugin ``daqp`` by default; one solver object per problem size, reused
across frames), in units of body weight (forces divided by ``m g``) for conditioning.

The unconstrained least-squares solution (free 3-D force per contact, minimum norm,
truncated SVD with relative cut-off :data:`LS_RCOND`) is also returned, with its friction-cone and negative-normal violations: large violations
mean the motion needs pulling on the ground or sideways forces friction cannot give.

Root generalized force layout (MuJoCo free joint): rows 0-2 are a world-frame force
(N), rows 3-5 a torque (N m) in the root body's local frame. Units: metres, newtons.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: relative singular-value cut-off of the unconstrained least-squares contact forces
LS_RCOND = 1e-2


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents orthogonal to each unit normal.

    Args:
        normals: (C, 3) unit vectors.

    Returns:
        t1, t2: (C, 3) each, with (t1, t2, n) right-handed.
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    helper = np.where(np.abs(n[:, [2]]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(helper, n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return t1, t2


def friction_pyramid(normals: np.ndarray, mu: float, facets: int = 4) -> np.ndarray:
    """Edge directions of the linearised friction cone of each contact.

    Args:
        normals: (C, 3) unit contact normals (into the body that receives the force).
        mu: Coulomb friction coefficient (dimensionless, >= 0).
        facets: number of pyramid edges (4 or 8 typical; >= 3).

    Returns:
        (C, facets, 3) directions ``n + mu * (cos a t1 + sin a t2)`` (not normalised, so
        the coefficient of each edge equals its normal-force share).
    """
    if facets < 3:
        raise ValueError(f"friction pyramid needs >= 3 facets, got {facets}")
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    t1, t2 = tangent_basis(n)
    ang = 2.0 * np.pi * np.arange(facets) / facets
    tang = np.cos(ang)[None, :, None] * t1[:, None, :] + np.sin(ang)[None, :, None] * t2[:, None, :]
    return n[:, None, :] + mu * tang


@dataclass
class ContactFrame:
    """Active contacts of one frame (C contacts; C may be 0).

    Attributes:
        points: (C, 3) world contact points, metres.
        normals: (C, 3) unit normals pointing from the environment into the body.
        jac_root: (C, 3, 6) translational Jacobian columns of the root dofs at each point.
        part: (C,) int id of the robot body (MuJoCo body id) touching.
        env_geom: (C,) int id of the environment geom touched.
        dist: (C,) signed distance, metres (negative = penetration).
    """

    points: np.ndarray
    normals: np.ndarray
    jac_root: np.ndarray
    part: np.ndarray
    env_geom: np.ndarray
    dist: np.ndarray

    @property
    def n(self) -> int:
        return int(self.points.shape[0])

    @staticmethod
    def empty() -> "ContactFrame":
        return ContactFrame(
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 6)), np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        )


@dataclass
class ContactSolution:
    """Per-frame results of :func:`solve_contact_forces` (T frames, forces in newtons).

    Attributes:
        forces: list of (C_t, 3) world contact forces of the friction-cone QP.
        residual: (T, 6) QP root residual ``sum J^T f - b`` (N rows 0-2, N m rows 3-5).
        ls_forces: list of (C_t, 3) unconstrained least-squares forces.
        ls_residual: (T, 6) residual of the least-squares solution.
        ls_negative_normal: (T,) sum over contacts of max(-f.n, 0) of the LS forces, N.
        ls_cone_violation: (T,) sum over contacts of max(|f_t| - mu f_n, 0) of the LS forces, N.
        solver: name of the QP plugin used.
        qp_status: solver return status string.
    """

    forces: list[np.ndarray]
    residual: np.ndarray
    ls_forces: list[np.ndarray]
    ls_residual: np.ndarray
    ls_negative_normal: np.ndarray
    ls_cone_violation: np.ndarray
    solver: str
    qp_status: str


def _least_squares(frames: list[ContactFrame], b: np.ndarray, mu: float) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    T = len(frames)
    forces, resid = [], np.zeros((T, 6))
    neg, cone = np.zeros(T), np.zeros(T)
    for t, fr in enumerate(frames):
        if fr.n == 0:
            forces.append(np.zeros((0, 3)))
            resid[t] = -b[t]
            continue
        A = fr.jac_root.transpose(2, 0, 1).reshape(6, 3 * fr.n)  # (6, 3C): sum_c J_c^T f_c
        # truncated SVD: near-coincident contacts would otherwise "explain" torques with huge
        # opposing forces (singular values below LS_RCOND x the largest are dropped)
        x, *_ = np.linalg.lstsq(A, b[t], rcond=LS_RCOND)
        f = x.reshape(fr.n, 3)
        forces.append(f)
        resid[t] = A @ x - b[t]
        fn = np.einsum("ci,ci->c", f, fr.normals)
        ft = np.linalg.norm(f - fn[:, None] * fr.normals, axis=1)
        neg[t] = np.maximum(-fn, 0.0).sum()
        cone[t] = np.maximum(ft - mu * np.maximum(fn, 0.0), 0.0).sum()
    return forces, resid, neg, cone


def _solver_options(solver: str) -> dict[str, Any]:
    opts: dict[str, Any] = {"error_on_fail": False}
    if solver == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000, "polish": False}
    elif solver == "qrqp":
        opts.update(print_iter=False, print_header=False)
    return opts


def solve_contact_forces(
    frames: list[ContactFrame],
    b_root: np.ndarray,
    *,
    mu: float = 0.8,
    facets: int = 4,
    weight: float = 1.0,
    reg: float = 1e-4,
    solver: str = "daqp",
) -> ContactSolution:
    """Contact forces in friction cones that best explain the root wrench (see module doc).

    Args:
        frames: T :class:`ContactFrame` (active contacts per frame).
        b_root: (T, 6) root generalized force the environment must supply (N, N m).
        mu: friction coefficient.
        facets: friction-pyramid edges.
        weight: body weight ``m g`` in newtons (the QP is solved in body-weight units).
        reg: Tikhonov weight on the pyramid coefficients (body-weight units), picks the
            smallest forces among equally good ones and keeps the Hessian positive definite.
        solver: CasADi conic plugin: "daqp" (dual active set, exact, fastest here), "osqp",
            "proxqp" or "qrqp" (all tested).

    Returns:
        :class:`ContactSolution`.
    """
    import casadi as ca

    b = np.asarray(b_root, dtype=np.float64)
    T = len(frames)
    if b.shape != (T, 6):
        raise ValueError(f"b_root must have shape ({T}, 6), got {b.shape}")
    ls_f, ls_res, ls_neg, ls_cone = _least_squares(frames, b, mu)

    forces = [np.zeros((0, 3)) for _ in range(T)]
    residual = -b.copy()
    bs = b / weight
    solvers: dict[int, Any] = {}
    statuses: dict[str, int] = {}
    for t, fr in enumerate(frames):
        if fr.n == 0:
            continue
        D = friction_pyramid(fr.normals, mu, facets)  # (C, K, 3)
        A = np.einsum("cij,cki->jck", fr.jac_root, D).reshape(6, fr.n * facets)  # (6, C K)
        n = A.shape[1]
        if n not in solvers:
            solvers[n] = ca.conic(f"contact_qp_{n}", solver, {"h": ca.Sparsity.dense(n, n)}, _solver_options(solver))
        qp = solvers[n]
        sol = qp(h=2.0 * (A.T @ A) + 2.0 * reg * np.eye(n), g=-2.0 * A.T @ bs[t], lbx=0.0, ubx=np.inf)
        st = str(qp.stats().get("return_status", qp.stats().get("success", "")))
        statuses[st] = statuses.get(st, 0) + 1
        lam = np.maximum(np.asarray(sol["x"]).reshape(-1), 0.0)  # clip tiny negative solver noise
        forces[t] = weight * np.einsum("ck,cki->ci", lam.reshape(fr.n, facets), D)
        residual[t] = weight * (A @ lam) - b[t]
    status = ", ".join(f"{k}: {v}" for k, v in sorted(statuses.items())) or "no contacts"
    return ContactSolution(forces, residual, ls_f, ls_res, ls_neg, ls_cone, solver, status)
