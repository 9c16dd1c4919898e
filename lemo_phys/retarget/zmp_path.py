"""A centre-of-mass path whose zero-moment point stays on the robot's planted soles.

A retarget keeps the human's foot placement and lateral sway; on a robot with narrow soles (G1:
17 x 5-6 cm) the reference's zero-moment point (ZMP) then lies outside the stance sole in most
single-support frames of a walk (``docs/retarget.md``, round 3), and a torque-only tracker has to
leave the reference to stay up. This pass moves the centre of mass (CoM) horizontally so that the
ZMP of the **cart-table model** (Kajita et al. 2003),

    p_xy(t) = c_xy(t) - h(t) / (g + c_z''(t)) * c_xy''(t),      h = c_z - floor_z,

stays inside the support polygon of the soles in contact (double support: the hull of both), at
least ``margin_m`` inside. The new path is one least-squares problem per horizontal axis over all
frames, in the shift ``d = c_new - c`` (``c_z`` kept):

* ``w_zmp |Z d - (p* - p)|^2`` on the frames with a support polygon, ``Z = I - diag(k) D2`` the
  linear ZMP map (``D2`` the second difference, ``k = h fps^2 / (g + c_z'')``), ``p`` the ZMP of the
  input path and ``p*`` its projection into the polygon shrunk by the margin (``p* = p`` where
  ``p`` is already inside, so those rows ask for no change);
* ``w_track |d|^2``: stay near the input path;
* ``w_smooth |D3 d|^2`` (metres per frame^3): no jerk added.

Frames whose new ZMP is still outside get their ZMP weight raised and the problem is solved again
(``rounds``). The retarget pipeline (:func:`lemo_phys.retarget.pipeline.retarget_motion`) applies
the shift to the pelvis and upper-body targets and re-solves the IK, so the planted feet stay where
the contact handling put them and the legs absorb the shift.

World z up, metres, seconds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from lemo_phys.errors import ConfigError
from lemo_phys.physics.checks.balance import hull_2d, support_distance
from lemo_phys.retarget.tracking_support import FootSupport

log = logging.getLogger(__name__)

GRAVITY_M_PER_S2 = 9.81


@dataclass(frozen=True)
class ZmpPathConfig:
    """Settings of the ZMP-feasible CoM path (defaults chosen on the tuning suite, docs/retarget.md).

    enabled: run the pass in the retarget pipeline (default True).
    margin_m: the target ZMP lies at least this far inside the support polygon (default 0.01).
    contact_tol_m: a sole point supports when its lowest extent is within this of the floor
        (default 0.01; the retarget's stance soles hover 3-5 mm above it).
    w_zmp: weight of the ZMP rows, per m^2 of ZMP error (default 1.0).
    w_track: weight of the shift itself, per m^2 (default 0.05).
    w_smooth: weight of the shift's third difference, per (m per frame^3)^2 (default 1000.0).
    rounds: least-squares solves; after each, frames whose ZMP is still outside get their ZMP
        weight multiplied by 10 (default 3).
    passes: shift-and-re-solve passes of the retarget's IK (the legs absorb part of a pelvis
        shift, so the CoM moves less than asked; each pass asks for the remaining shift) (default 2).
    max_shift_m: the horizontal shift is clipped to this length per frame (default 0.12).
    target_gain: the pipeline shifts the targets by this times the CoM shift (the legs stay on the
        planted feet, so a pelvis/upper-body shift moves the whole-body CoM by about 0.76 of it on
        G1; 1.3 left as many demo-walk frames outside as 1.0) (default 1.0).
    """

    enabled: bool = True
    margin_m: float = 0.01
    contact_tol_m: float = 0.01
    w_zmp: float = 1.0
    w_track: float = 0.05
    w_smooth: float = 1000.0
    rounds: int = 3
    passes: int = 2
    max_shift_m: float = 0.12
    target_gain: float = 1.0

    def __post_init__(self) -> None:
        for name in ("margin_m", "contact_tol_m", "w_zmp", "w_track", "w_smooth", "max_shift_m", "target_gain"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"ZmpPathConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.w_track <= 0 and self.w_smooth <= 0:
            raise ConfigError("ZmpPathConfig: w_track or w_smooth must be > 0 (the problem is otherwise singular)")
        if self.rounds < 1 or self.passes < 1:
            raise ConfigError("ZmpPathConfig.rounds and passes must be >= 1")


def default_config() -> ZmpPathConfig:
    """The default :class:`ZmpPathConfig`."""
    return ZmpPathConfig()


@dataclass
class ZmpPath:
    """Result of :func:`zmp_feasible_com`.

    com_m ``(T, 3)`` the new CoM path (``z`` unchanged), shift_m ``(T, 2)`` its horizontal shift,
    zmp_before_m / zmp_after_m ``(T, 2)`` the cart-table ZMP of the input and new path,
    outside_before / outside_after ``(T,)`` bool: a frame with support whose ZMP is outside the
    support polygon (not counting the margin); supported ``(T,)`` bool: frames with a polygon.
    """

    com_m: np.ndarray
    shift_m: np.ndarray
    zmp_before_m: np.ndarray
    zmp_after_m: np.ndarray
    outside_before: np.ndarray
    outside_after: np.ndarray
    supported: np.ndarray

    def summary(self) -> dict[str, float]:
        """Outside fractions (of supported frames) before/after and the largest shift (m)."""
        n = max(int(self.supported.sum()), 1)
        return {
            "supported_frames": int(self.supported.sum()),
            "zmp_outside_before_ratio": float(self.outside_before.sum() / n),
            "zmp_outside_after_ratio": float(self.outside_after.sum() / n),
            "max_shift_m": float(np.linalg.norm(self.shift_m, axis=1).max()) if len(self.shift_m) else 0.0,
        }


def _second_difference(T: int) -> sp.csr_matrix:
    """``(T, T)`` second difference per frame; the end rows repeat their neighbour's stencil."""
    if T < 3:
        return sp.csr_matrix((T, T))
    rows, cols, vals = [], [], []
    for t in range(T):
        c = min(max(t, 1), T - 2)
        rows += [t, t, t]
        cols += [c - 1, c, c + 1]
        vals += [1.0, -2.0, 1.0]
    return sp.csr_matrix((vals, (rows, cols)), shape=(T, T))


def _third_difference(T: int) -> sp.csr_matrix:
    """``(T-3, T)`` third difference per frame (empty for ``T < 4``)."""
    n = max(T - 3, 0)
    if n == 0:
        return sp.csr_matrix((0, T))
    return sp.diags([-1.0, 3.0, -3.0, 1.0], [0, 1, 2, 3], shape=(n, T), format="csr")


def zmp_gain(com_m: np.ndarray, fps: float, floor_z_m: float, gravity_m_per_s2: float = GRAVITY_M_PER_S2) -> np.ndarray:
    """``(T,)`` the cart-table factor ``k = h fps^2 / (g + c_z'')`` (``p = c - k D2 c``), ``h`` the CoM
    height above the floor (at least 1 cm), ``c_z''`` by central differences."""
    com = np.asarray(com_m, np.float64)
    T = len(com)
    zdd = (_second_difference(T) @ com[:, 2]) * fps**2 if T >= 3 else np.zeros(T)
    h = np.maximum(com[:, 2] - floor_z_m, 0.01)
    return h * fps**2 / np.maximum(gravity_m_per_s2 + zdd, 0.1 * gravity_m_per_s2)


def cart_table_zmp(com_m: np.ndarray, fps: float, floor_z_m: float, gravity_m_per_s2: float = GRAVITY_M_PER_S2) -> np.ndarray:
    """``(T, 2)`` the cart-table zero-moment point of the CoM path ``com_m (T, 3)`` sampled at ``fps``."""
    com = np.asarray(com_m, np.float64)
    k = zmp_gain(com, fps, floor_z_m, gravity_m_per_s2)
    return com[:, :2] - k[:, None] * (_second_difference(len(com)) @ com[:, :2])


def project_into_support(point_m: np.ndarray, support_m: np.ndarray, margin_m: float) -> np.ndarray:
    """``(2,)`` the point itself when it is at least ``margin_m`` inside the convex hull of
    ``support_m (N, 2)``, else its nearest point on the hull moved ``margin_m`` toward the hull's
    centroid (at most half-way to it: a sole narrower than twice the margin gets its middle)."""
    p = np.asarray(point_m, np.float64).reshape(2)
    pts = np.asarray(support_m, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return p
    if -support_distance(p, pts) >= margin_m:
        return p
    hull = hull_2d(pts)
    centroid = hull.mean(axis=0)
    if len(hull) == 1:
        return hull[0].copy()
    if -support_distance(p, pts) >= 0.0 and len(hull) >= 3:
        q = p
    else:
        a, b = hull, np.roll(hull, -1, axis=0)
        ab = b - a
        tt = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
        cand = a + tt[:, None] * ab
        q = cand[np.argmin(np.linalg.norm(cand - p, axis=1))]
    # move inward until margin_m inside (or half-way to the centroid)
    to_c = centroid - q
    dist_c = float(np.linalg.norm(to_c))
    if dist_c < 1e-12 or len(hull) < 3:
        return q
    best = q + 0.5 * to_c
    for s in np.linspace(0.0, 0.5, 26)[1:]:
        r = q + s * to_c
        if -support_distance(r, pts) >= margin_m:
            best = r
            break
    return best


def zmp_feasible_com(com_m: np.ndarray, support_m: list[np.ndarray], fps: float, floor_z_m: float, cfg: ZmpPathConfig = ZmpPathConfig()) -> ZmpPath:
    """The CoM path nearest ``com_m (T, 3)`` whose cart-table ZMP lies inside each frame's support
    polygon (``support_m[t] (N_t, 2)`` horizontal support points; empty: no support, no ZMP row);
    see the module doc for the problem solved."""
    com = np.asarray(com_m, np.float64)
    T = len(com)
    if len(support_m) != T:
        raise ValueError(f"support_m has {len(support_m)} frames, com_m {T}")
    supported = np.array([len(s) > 0 for s in support_m], bool)
    p0 = cart_table_zmp(com, fps, floor_z_m)

    def outside(p: np.ndarray) -> np.ndarray:
        return np.array([supported[t] and support_distance(p[t], support_m[t]) > 0.0 for t in range(T)], bool)

    out0 = outside(p0)
    if T < 4 or not out0.any():
        return ZmpPath(com.copy(), np.zeros((T, 2)), p0, p0.copy(), out0, out0.copy(), supported)
    k = zmp_gain(com, fps, floor_z_m)
    Z = (sp.identity(T, format="csr") - sp.diags(k) @ _second_difference(T)).tocsr()
    D3 = _third_difference(T)
    reg = cfg.w_track * sp.identity(T, format="csr") + cfg.w_smooth * (D3.T @ D3)
    target = np.array([project_into_support(p0[t], support_m[t], cfg.margin_m) if supported[t] else p0[t] for t in range(T)])
    w = np.where(supported, cfg.w_zmp, 0.0)
    d = np.zeros((T, 2))
    p = p0
    for _ in range(cfg.rounds):
        Wz = sp.diags(w)
        A = (Z.T @ Wz @ Z + reg).tocsc()
        for ax in range(2):
            d[:, ax] = spsolve(A, Z.T @ (w * (target[:, ax] - p0[:, ax])))
        p = p0 + np.column_stack([Z @ d[:, 0], Z @ d[:, 1]])
        still = outside(p)
        if not still.any():
            break
        w = np.where(still, w * 10.0, w)
    n = np.linalg.norm(d, axis=1)
    big = n > cfg.max_shift_m
    if big.any():
        d[big] *= (cfg.max_shift_m / n[big])[:, None]
        p = p0 + np.column_stack([Z @ d[:, 0], Z @ d[:, 1]])
    new = com.copy()
    new[:, :2] += d
    return ZmpPath(new, d, p0, p, out0, outside(p), supported)


def robot_com_m(model: mujoco.MjModel, qpos: np.ndarray, root_body: int) -> np.ndarray:
    """``(T, 3)`` the centre of mass of the subtree rooted at ``root_body`` (the robot) per frame."""
    data = mujoco.MjData(model)
    out = np.empty((len(qpos), 3))
    for t, q in enumerate(np.asarray(qpos, np.float64)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        out[t] = data.subtree_com[root_body]
    return out


def sole_support_m(model: mujoco.MjModel, qpos: np.ndarray, foot_bodies: np.ndarray, floor_z_m: float, tol_m: float) -> list[np.ndarray]:
    """Per frame, the ``(N_t, 2)`` horizontal support points of the soles within ``tol_m`` of the
    floor (:class:`lemo_phys.retarget.tracking_support.FootSupport`)."""
    fs = FootSupport(model, np.asarray(foot_bodies, int), tol_m)
    data = mujoco.MjData(model)
    out = []
    for q in np.asarray(qpos, np.float64):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out.append(fs.points(data, floor_z_m))
    return out


def zmp_path_of_qpos(model: mujoco.MjModel, qpos: np.ndarray, fps: float, root_body: int, foot_bodies: np.ndarray, floor_z_m: float,
                     cfg: ZmpPathConfig = ZmpPathConfig()) -> ZmpPath:  # fmt: skip
    """:func:`zmp_feasible_com` for a robot trajectory ``qpos (T, nq)``: its CoM and sole support."""
    com = robot_com_m(model, qpos, root_body)
    support = sole_support_m(model, qpos, foot_bodies, floor_z_m, cfg.contact_tol_m)
    return zmp_feasible_com(com, support, fps, floor_z_m, cfg)


__all__ = ["ZmpPath", "ZmpPathConfig", "cart_table_zmp", "default_config", "project_into_support", "robot_com_m", "sole_support_m",
           "zmp_feasible_com", "zmp_path_of_qpos", "zmp_gain"]  # fmt: skip
