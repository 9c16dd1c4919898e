"""Physics checks of one or several body motions in a scene, end to end.

:func:`check_human_motion` builds the MuJoCo world for a fitted body motion
(humanoid from the body shape, :func:`lemo_phys.physics.humanoid.build_humanoid`;
convex-decomposed scene, :func:`lemo_phys.physics.scene.decompose_scene`, cached;
floor plane; :func:`lemo_phys.physics.world.build_world`), converts the motion to qpos
(:func:`lemo_phys.physics.qpos.motion_to_qpos`, root quaternion **wxyz**) and runs
:func:`lemo_phys.physics.checks.check_motion` with the motion's LEMO foot-contact labels
(``contacts (T, 4)``: left heel, right heel, left toe, right toe) as the claimed contacts
of the sites ``contact/l_heel, contact/r_heel, contact/l_toe, contact/r_toe`` (and of the
ball-of-foot sites ``contact/l_ball, contact/r_ball``: heel or toe claimed).

:func:`run_physics` is what ``lemo-phys physics`` runs: several motion files ->
one side-by-side report (``report.json`` + ``report.html``), optionally refined
(:func:`lemo_phys.physics.refine.refine_motion`, written as ``refined.npz``) and re-checked.
World z-up, metres, seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion
from lemo_phys.physics.checks import CheckConfig, CheckResult, check_motion

log = logging.getLogger(__name__)

#: humanoid contact sites in LEMO contact-label order
HUMAN_CONTACT_SITES: tuple[str, ...] = ("contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe", "contact/l_ball", "contact/r_ball")
#: the ball-of-foot sites have no LEMO label: a foot's ball is claimed when its heel or toe is
_BALL_OF = {"contact/l_ball": ("contact/l_heel", "contact/l_toe"), "contact/r_ball": ("contact/r_heel", "contact/r_toe")}
_LEMO_LABEL_SITE = {"LHEE": "contact/l_heel", "RHEE": "contact/r_heel", "LTOE": "contact/l_toe", "RTOE": "contact/r_toe"}


@dataclass(frozen=True)
class PipelineConfig:
    """Options of :func:`check_human_motion` / :func:`run_physics`.

    Attributes:
        checks: thresholds of the checks.
        decompose_threshold: CoACD concavity threshold of the scene decomposition.
        simulate: also run the PD-tracking simulation check.
        far_from_scene_m: warn when the motion's root leaves the scene's bounding box
            (grown by this margin, metres) in any frame.
    """

    checks: CheckConfig = field(default_factory=CheckConfig)
    decompose_threshold: float = 0.05
    simulate: bool = True
    far_from_scene_m: float = 1.0


@dataclass
class HumanWorld:
    """A compiled humanoid + scene world and how to map a motion onto it."""

    humanoid: Any
    model: mujoco.MjModel
    floor_z: float


def validate_motion(motion: AmassMotion) -> None:
    """Raise :class:`InputError` naming the first frame with a non-finite pose/translation."""
    for key in ("trans", "root_orient", "poses"):
        arr = np.asarray(getattr(motion, key), dtype=np.float64).reshape(motion.n_frames, -1)
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise InputError(f"{motion.source or 'motion'}: key '{key}' is not finite at frame {int(bad[0])}; fix or cut that frame")


def warn_if_far(motion: AmassMotion, scene_mesh: Any, margin: float) -> bool:
    """Log a warning (and return True) when the root leaves the scene's box grown by ``margin`` m."""
    if scene_mesh is None:
        return False
    lo = scene_mesh.vertices.min(axis=0) - margin
    hi = scene_mesh.vertices.max(axis=0) + margin
    root = np.asarray(motion.trans, dtype=np.float64)
    if motion.joints is not None:
        root = np.asarray(motion.joints[:, 0], dtype=np.float64)
    out = np.flatnonzero(((root < lo) | (root > hi)).any(axis=1))
    if out.size:
        log.warning(
            "%s: the body is far from the scene in %d of %d frames (first: frame %d at %s m; scene box %s .. %s m); "
            "is the motion in the scene's world frame?",
            motion.source or "motion", out.size, motion.n_frames, int(out[0]), np.round(root[out[0]], 2).tolist(),
            np.round(lo + margin, 2).tolist(), np.round(hi - margin, 2).tolist(),
        )
        return True
    return False


def build_human_world(body: Any, betas: np.ndarray, scene_mesh: Any = None, *, floor_z: float | None = 0.0, cfg: PipelineConfig = PipelineConfig()) -> HumanWorld:
    """Humanoid for ``betas`` + convex scene (cached decomposition) + floor, compiled."""
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.world import build_world

    humanoid = build_humanoid(body, betas)
    convex = None
    if scene_mesh is not None:
        from lemo_phys.physics.scene import decompose_scene

        convex = decompose_scene(scene_mesh, threshold=cfg.decompose_threshold)
    spec = build_world(humanoid, convex, visual_mesh=scene_mesh, floor_z=floor_z)
    return HumanWorld(humanoid, spec.compile(), 0.0 if floor_z is None else float(floor_z))


def claimed_contacts(motion: AmassMotion) -> np.ndarray | None:
    """(T, 6) claimed contacts in :data:`HUMAN_CONTACT_SITES` order from the motion's LEMO labels
    (the ball of a foot: its heel or toe label), or None."""
    if motion.contacts is None or motion.contact_names is None:
        return None
    names = tuple(motion.contact_names)
    if not set(_LEMO_LABEL_SITE) <= set(names):
        log.warning("motion contact labels %s are not LEMO's foot labels; checking without claimed contacts", names)
        return None
    order = {site: names.index(lab) for lab, site in _LEMO_LABEL_SITE.items()}
    cols = {s: np.asarray(motion.contacts[:, order[s]], dtype=bool) for s in _LEMO_LABEL_SITE.values()}
    cols.update({ball: cols[h] | cols[t] for ball, (h, t) in _BALL_OF.items()})
    return np.stack([cols[s] for s in HUMAN_CONTACT_SITES], axis=1)


def check_human_motion(
    motion: AmassMotion,
    scene_mesh: Any = None,
    *,
    body: Any = None,
    world: HumanWorld | None = None,
    floor_z: float | None = 0.0,
    cfg: PipelineConfig = PipelineConfig(),
    name: str = "motion",
) -> CheckResult:
    """Physics checks of a body motion in a scene (see the module docstring).

    Args:
        motion: fitted body motion (AMASS-style).
        scene_mesh: the scene's :class:`~lemo_phys.scene.mesh.SceneMesh` (or None: floor only).
        body: the body model (loaded from ``motion.body_model`` when None).
        world: a prebuilt :class:`HumanWorld` for this body shape (reused across motions).
        floor_z: floor plane height, metres (None: no plane).
        cfg: options.
        name: label of the result.
    """
    from lemo_phys.physics.qpos import motion_to_qpos

    validate_motion(motion)
    if body is None:
        from lemo_phys.body import load_body_model

        body = load_body_model(motion.body_model)
    warn_if_far(motion, scene_mesh, cfg.far_from_scene_m)
    if world is None:
        world = build_human_world(body, motion.betas, scene_mesh, floor_z=floor_z, cfg=cfg)
    qpos = motion_to_qpos(world.humanoid, motion, body)
    return check_motion(
        world.model,
        qpos,
        motion.fps,
        cfg.checks,
        contact_sites=HUMAN_CONTACT_SITES,
        claimed_contacts=claimed_contacts(motion),
        name=name,
        simulate=cfg.simulate,
        tracking_config=_tracking_config(world.floor_z) if cfg.simulate else None,
    )


def _tracking_config(floor_z: float) -> Any:
    from lemo_phys.physics.simulate import TrackingConfig

    return TrackingConfig(floor_z=floor_z, progress=False)


def _labels(paths: Sequence[Path]) -> list[str]:
    labels: list[str] = []
    for p in paths:
        base, k = p.stem, 2
        label = base
        while label in labels:
            label, k = f"{base}_{k}", k + 1
        labels.append(label)
    return labels


def motion_from_gt(rec_dir: str | Path) -> AmassMotion:
    """The ground-truth motion of a synthetic PROX-layout recording (``gt.npz``)."""
    from lemo_phys.synth.recording import load_gt

    gt = load_gt(rec_dir)
    return AmassMotion(
        trans=gt["trans"], root_orient=gt["root_orient"], poses=gt["poses"], betas=gt["betas"],
        fps=float(gt["mocap_frame_rate"]), gender=str(gt["gender"]), body_model=str(gt["body_model"]),
        joint_names=tuple(gt["joint_names"]), markers=gt["markers"], marker_names=tuple(gt["marker_names"]),
        joints=gt["joints"], joint_positions_names=tuple(gt["joint_positions_names"]),
        contacts=gt["contacts"], contact_names=tuple(gt["contact_names"]), source=f"{rec_dir}/gt.npz",
    )


def run_physics(
    motion_paths: Sequence[str | Path],
    scene_path: str | Path | None,
    out_dir: str | Path,
    *,
    refine: bool = False,
    recording: str | Path | None = None,
    mu: float = 0.8,
    simulate: bool = True,
    frames_to_render: int = 6,
    refine_iterations: int | None = None,
) -> dict[str, Any]:
    """Check motions (side by side), optionally refine the last one, write the report.

    Args:
        motion_paths: motion ``.npz`` files (AMASS-style), compared in this order.
        scene_path: scene mesh (``.ply`` with its ``.json`` sidecar, or any mesh file).
        out_dir: output folder: ``report.json``, ``report.html`` (+ ``refined.npz``).
        refine: refine the LAST motion and add it as ``refined``.
        recording: a synthetic PROX-layout recording folder; its ``gt.npz`` motion is added
            as ``ground_truth`` and, without ``scene_path``, its scene
            (``<root>/scenes/<scene_name>.ply``) is used.
        mu: friction coefficient.
        simulate: run the PD-tracking simulation check.
        frames_to_render: frames per motion in the report's strip.
        refine_iterations: override :class:`RefineConfig.iterations`.

    Returns:
        dict with the report paths, per-motion pass/fail and the refinement info.
    """
    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass, write_motion_npz
    from lemo_phys.report.physics_report import write_report

    if not motion_paths:
        raise InputError("give at least one motion .npz file")
    paths = [Path(p) for p in motion_paths]
    from lemo_phys.io.amass import check_metres

    motions = [check_metres(read_amass(p), str(p)) for p in paths]
    for m in motions:
        validate_motion(m)
    labels = _labels(paths)
    scene_mesh, floor_z = None, 0.0
    if recording is not None:
        rec = Path(recording)
        if not (rec / "gt.npz").is_file():
            raise InputError(f"{rec}: not a synthetic recording folder (no gt.npz)")
        motions.append(motion_from_gt(rec))
        labels.append("ground_truth")
        if scene_path is None:
            from lemo_phys.synth.recording import load_gt

            name = str(load_gt(rec)["scene_name"])
            scene_path = rec.parent.parent / "scenes" / f"{name}.ply"
    if scene_path is not None:
        scene_path = Path(scene_path)
        if not scene_path.is_file():
            raise InputError(f"{scene_path}: scene mesh not found")
        if scene_path.with_suffix(".json").is_file():
            from lemo_phys.scene import load_scene

            scene = load_scene(scene_path)
            scene_mesh, floor_z = scene.mesh, scene.floor_z
        else:
            from lemo_phys.scene import load_scene_mesh

            scene_mesh = load_scene_mesh(scene_path)
    cfg = PipelineConfig(checks=replace(CheckConfig(), mu=mu), simulate=simulate)
    bodies: dict[str, Any] = {}
    worlds: dict[tuple, HumanWorld] = {}
    results: dict[str, CheckResult] = {}

    def world_for(m: AmassMotion) -> tuple[Any, HumanWorld]:
        body = bodies.get(m.body_model) or bodies.setdefault(m.body_model, load_body_model(m.body_model))
        key = (m.body_model, tuple(np.round(np.asarray(m.betas, float), 9)))
        if key not in worlds:
            worlds[key] = build_human_world(body, m.betas, scene_mesh, floor_z=floor_z, cfg=cfg)
        return body, worlds[key]

    for label, m in zip(labels, motions):
        body, world = world_for(m)
        results[label] = check_human_motion(m, scene_mesh, body=body, world=world, floor_z=floor_z, cfg=cfg, name=label)
    out = Path(out_dir)
    extra: dict[str, Any] = {"inputs": [str(p) for p in paths], "scene": None if scene_path is None else str(scene_path)}
    refine_info = None
    if refine:
        from lemo_phys.physics.refine import RefineConfig, refine_motion

        target_label = _labels(paths)[-1]
        target = motions[len(paths) - 1]
        body, world = world_for(target)
        rcfg = RefineConfig(floor_z=floor_z) if refine_iterations is None else RefineConfig(floor_z=floor_z, iterations=refine_iterations)
        refined, refine_info = refine_motion(target, body, scene_mesh, cfg=rcfg)
        write_motion_npz(out / "refined.npz", refined)
        results["refined"] = check_human_motion(refined, scene_mesh, body=body, world=world, floor_z=floor_z, cfg=cfg, name="refined")
        before, after = results[target_label].summary, results["refined"].summary
        extra["refinement"] = {
            "input": target_label,
            "mean_joint_displacement_m": refine_info["mean_joint_displacement_m"],
            "max_joint_displacement_m": refine_info["max_joint_displacement_m"],
            "seconds": refine_info["seconds"],
            "terms_before": refine_info["terms_before"],
            "terms_after": refine_info["terms_after"],
            "before_after": {k: {"before": before.get(k), "after": after.get(k)} for k in (
                "mean_penetration_m", "max_penetration_m", "median_ghost_force", "peak_ghost_force", "median_ghost_torque_m",
                "skating_ratio", "median_slide_speed_m_per_s", "floating_ratio", "unsupported_ratio", "unbalanced_ratio",
            )},
        }
    json_path, html_path = write_report(results, out, frames_to_render=frames_to_render, extra=extra)
    return {
        "report_json": json_path,
        "report_html": html_path,
        "refined": (out / "refined.npz") if refine else None,
        "passed": {k: r.passed for k, r in results.items()},
        "refinement": refine_info and extra.get("refinement"),
    }

