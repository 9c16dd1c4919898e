"""Robot-specific plausibility checks of a retargeted trajectory.

All on the robot-in-scene model, per frame with ``mj_kinematics`` + ``mj_collision``:

* joint-limit violations: frames x joints outside the MJCF range (tolerance 1e-6 rad);
* velocity-limit violations: ``|qvel| > velocity_limit`` (rad/s, from the robot YAML);
* self-collision: robot-robot contacts deeper than ``self_depth`` (pairs already touching
  in the rest pose ignored);
* foot sliding during labelled contact: horizontal speed (m/s) of the point each contact
  label locks (heel -> ankle point, toe -> toe point) over consecutive labelled frames;
* robot-scene penetration: deepest robot-scene contact per frame (m);
* floating / sinking: sole gap (m) above the surface under a labelled-contact point
  (floating if > ``float_height``);
* jitter: mean |jerk| of the retarget points (m/s^3);
* end-effector error: mean distance (m) of every retarget point to its scaled human
  target (before contact correction).
Metres, seconds; root quaternion WXYZ in ``qpos``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from lemo_phys.retarget.contacts import foot_geometry


@dataclass(frozen=True)
class RobotCheckConfig:
    """Thresholds. self_depth: m of robot-robot penetration counted (0.01); float_height: m
    of sole gap that counts as floating during a labelled contact (0.02); max_slide: mean
    slide speed m/s that passes (0.01); max_penetration: m (0.01)."""

    self_depth: float = 0.01
    float_height: float = 0.02
    max_slide: float = 0.01
    max_penetration: float = 0.01


def _jerk(x: np.ndarray, fps: float) -> np.ndarray:
    if len(x) < 4:
        return np.zeros((0,) + x.shape[1:])
    return np.diff(x, n=3, axis=0) * fps**3


def robot_checks(result, cfg: RobotCheckConfig = RobotCheckConfig()) -> dict:
    """Checks of a :class:`lemo_phys.retarget.pipeline.RetargetResult` -> JSON-ready dict with
    ``summary`` (scalars), ``passed`` (per check) and ``per_point_error_m``."""
    robot, world = result.robot, result.world
    model = world.model
    data = mujoco.MjData(model)
    qpos, fps = result.qpos, result.fps
    T = len(qpos)
    keys = result.targets.keys
    site_ids = np.array([model.site(f.site).id for f in robot.config.frames])
    robot_set, scene_set = set(world.robot_geoms.tolist()), set(world.scene_geoms.tolist())

    # Pairs touching at rest are ignored in the self-collision check.
    data.qpos[:] = model.qpos0
    mujoco.mj_forward(model, data)
    rest_pairs = {tuple(sorted((int(c.geom1), int(c.geom2)))) for c in data.contact[: data.ncon]}

    sites = np.empty((T, len(keys), 3))
    pen = np.zeros(T)
    self_pen = np.zeros(T)
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        sites[t] = data.site_xpos[site_ids]
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in robot_set) != (g2 in robot_set) and (g1 in scene_set or g2 in scene_set):
                pen[t] = max(pen[t], -c.dist)
            elif g1 in robot_set and g2 in robot_set and tuple(sorted((g1, g2))) not in rest_pairs:
                self_pen[t] = max(self_pen[t], -c.dist)

    # Joint and velocity limits (hinge/slide joints after the free root).
    lim_viol = 0
    lim_max = 0.0
    for j in range(1, model.njnt):
        if not model.jnt_limited[j]:
            continue
        a = model.jnt_qposadr[j]
        lo, hi = model.jnt_range[j]
        excess = np.maximum(lo - qpos[:, a], qpos[:, a] - hi)
        lim_viol += int((excess > 1e-6).sum())
        lim_max = max(lim_max, float(excess.max()))
    dof = result.qvel[:, 6:]
    vel_excess = np.abs(dof) - robot.config.velocity_limit
    vel_viol = int((vel_excess > 1e-6).sum())

    # Foot sliding and floating during labelled contact.
    geo = {g.ankle_key: g.ankle_height for g in foot_geometry(robot)}
    geo.update({g.toe_key: g.toe_height for g in foot_geometry(robot)})
    slides, gaps = [], []
    for c, key in result.contact_points.items():
        if c not in result.contact_names:
            continue
        on = result.contacts[:, result.contact_names.index(c)]
        k = keys.index(key)
        both = on[1:] & on[:-1]
        v = np.linalg.norm(np.diff(sites[:, k, :2], axis=0), axis=1) * fps
        slides.append(v[both])
        idx = np.flatnonzero(on)
        if len(idx):
            surf = world.surface(sites[idx, k, :2], sites[idx, k, 2])
            gaps.append(sites[idx, k, 2] - surf - geo.get(key, 0.0))
    slide = np.concatenate(slides) if slides else np.zeros(0)
    gap = np.concatenate(gaps) if gaps else np.zeros(0)

    jerk = np.linalg.norm(_jerk(sites, fps), axis=-1)
    err = np.linalg.norm(sites - result.free_points, axis=-1).mean(axis=0)
    summary = {
        "frames": T,
        "fps": fps,
        "joint_limit_violations": lim_viol,
        "joint_limit_max_excess_rad": lim_max,
        "velocity_limit_violations": vel_viol,
        "velocity_max_rad_s": float(np.abs(dof).max()) if dof.size else 0.0,
        "self_collision_frames": int((self_pen > cfg.self_depth).sum()),
        "self_collision_max_depth_m": float(self_pen.max()),
        "foot_slide_mean_m_s": float(slide.mean()) if slide.size else 0.0,
        "foot_slide_p95_m_s": float(np.percentile(slide, 95)) if slide.size else 0.0,
        "scene_penetration_max_m": float(pen.max()),
        "scene_penetration_mean_m": float(pen.mean()),
        "floating_ratio": float((gap > cfg.float_height).mean()) if gap.size else 0.0,
        "contact_gap_mean_m": float(np.abs(gap).mean()) if gap.size else 0.0,
        "sinking_max_m": float(max(0.0, -gap.min())) if gap.size else 0.0,
        "jitter_mean_jerk_m_s3": float(jerk.mean()) if jerk.size else 0.0,
        "ee_error_mean_m": float(err.mean()),
        "ik_frames_per_s": result.ik_fps,
        "scene_resolved_frames": int(result.resolved_frames),
    }
    passed = {
        "joint_limits": lim_viol == 0,
        "velocity_limits": vel_viol == 0,
        "self_collision": summary["self_collision_frames"] == 0,
        "foot_sliding": summary["foot_slide_mean_m_s"] <= cfg.max_slide,
        "scene_penetration": summary["scene_penetration_max_m"] <= cfg.max_penetration,
        "floating": summary["floating_ratio"] <= 0.1,
    }
    return {
        "robot": robot.config.name,
        "summary": summary,
        "passed": passed,
        "thresholds": asdict(cfg),
        "per_point_error_m": {k: float(e) for k, e in zip(keys, err)},
        "scaling": result.scaling.as_dict(),
        "series": {"scene_penetration_m": pen, "self_penetration_m": self_pen},
        "conventions": {"units": "metres, seconds, radians", "up": "z", "quaternion_order": "wxyz"},
    }
