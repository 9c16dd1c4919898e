"""One item of work end to end: what a CLI command and a batch worker both run.

* :func:`run_physics` -- physics checks of motion files (side by side), optionally refined,
  written as ``report.json`` + ``report.html`` (+ ``refined.npz``);
* :func:`run_retarget` -- retarget a motion file to a robot and write the robot's motion
  (npz, GMR pickle, CSV, scene MJCF), its checks, video and report.

World z-up, metres, seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from lemo_phys.app.validate import check_motion_dtypes, check_motion_values
from lemo_phys.body import load_body_model
from lemo_phys.body.model import BodyModel
from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.io.amass import AmassMotion, check_metres, read_amass, write_motion_npz
from lemo_phys.io.gt import load_gt, motion_from_gt
from lemo_phys.io.prox import scene_from_recording
from lemo_phys.physics.checks import CheckConfig, CheckResult, check_motion
from lemo_phys.physics.human import (
    HumanWorld,
    PipelineConfig,
    build_human_world,
    check_human_motion,
    validate_motion,
)
from lemo_phys.physics.refine import RefineConfig, refine_motion
from lemo_phys.physics.refine_observations import recording_terms
from lemo_phys.physics.refine_sim import SimRefineConfig, refine_against_simulation, write_refined
from lemo_phys.physics.tracking import write_simulated_npz
from lemo_phys.physics.tracking_mpc import MpcTrackingConfig
from lemo_phys.report.physics_report import write_report
from lemo_phys.retarget.checks import robot_checks, robot_verdicts
from lemo_phys.retarget.export import (
    resample_result,
    resample_times,
    write_csv,
    write_gmr_pickle,
    write_robot_npz,
    write_scene_xml,
)
from lemo_phys.retarget.pipeline import RetargetConfig, human_joints, retarget_motion
from lemo_phys.retarget.render import render_side_by_side
from lemo_phys.retarget.robots import load_robot, robot_search_dirs
from lemo_phys.retarget.tracking import track_retarget, write_tracked_npz
from lemo_phys.scene import open_scene
from lemo_phys.utils.atomic import write_json

log = logging.getLogger(__name__)


def _labels(paths: Sequence[Path]) -> list[str]:
    labels: list[str] = []
    for p in paths:
        base, k = p.stem, 2
        label = base
        while label in labels:
            label, k = f"{base}_{k}", k + 1
        labels.append(label)
    return labels


#: ``run_physics(refine_method=...)``: against the simulation, or today's proxy terms
REFINE_METHODS: tuple[str, ...] = ("sim", "proxy")


def _joint_displacement(a: AmassMotion, b: AmassMotion) -> tuple[float | None, float | None]:
    """Mean and max distance between the joints of two motions of the same frames, m (None without joints)."""
    if a.joints is None or b.joints is None:
        return None, None
    d = np.linalg.norm(np.asarray(a.joints, np.float64) - np.asarray(b.joints, np.float64), axis=-1)
    return float(d.mean()), float(d.max())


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
    refine_method: str = "sim",
    tracking_controllers: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """Check motions (side by side), optionally refine the last one, write the report.

    Args:
        motion_paths: motion ``.npz`` files (AMASS-style), compared in this order.
        scene_path: scene mesh (``.ply`` with its ``.json`` sidecar, or any mesh file).
        out_dir: output folder: ``report.json``, ``report.html`` (+ ``refined.npz``, ``simulated_<label>.npz``).
        refine: refine the LAST motion and add it as ``refined``.
        recording: a PROX-layout recording folder; its ``gt.npz`` motion (synthetic recordings)
            is added as ``ground_truth`` and, without ``scene_path``, its scene
            (``<root>/scenes/<scene_name>.ply``) is used. With ``refine``, the recording's 2-D
            keypoints are a data term of the refinement
            (:func:`lemo_phys.physics.refine_observations.recording_terms`; the motion must be
            fitted to it: its frames are matched by name), and ``gt.npz`` is optional.
        mu: friction coefficient.
        simulate: run the PD-tracking simulation check.
        frames_to_render: frames per motion in the report's strip.
        refine_iterations: override the refinement's fit iterations (:class:`RefineConfig.iterations`).
        refine_method: "sim" (:func:`lemo_phys.physics.refine_sim.refine_against_simulation`:
            fitted to what the MuJoCo-simulated body performs; also writes
            ``refined_simulated.npz``) or "proxy" (:func:`lemo_phys.physics.refine.refine_motion`).
        tracking_controllers: ``{label: "feedforward" | "mpc"}``: the tracking controller of
            those motions (labels as in the report: file stems, ``ground_truth``, ``refined``;
            the refined motion by default takes its input's); the others use
            :attr:`CheckConfig.tracking_controller`. Each simulated motion's trajectory is
            written as ``simulated_<label>.npz``
            (:func:`lemo_phys.physics.tracking.write_simulated_npz`).

    Returns:
        dict with the report paths, per-motion pass/fail and the refinement info.
    """
    if not motion_paths:
        raise OptionError("give at least one motion .npz file")
    if refine and refine_method not in REFINE_METHODS:
        raise OptionError(f"refine method {refine_method!r}: choose one of {', '.join(REFINE_METHODS)}")
    paths = [Path(p) for p in motion_paths]

    motions = [check_metres(read_amass(p), str(p)) for p in paths]
    for m in motions:
        validate_motion(m)
    labels = _labels(paths)
    scene_mesh, floor_z = None, 0.0
    rec_terms = None
    if recording is not None:
        rec = Path(recording)
        has_gt = (rec / "gt.npz").is_file()
        if not has_gt and not refine:
            raise InputFileError(f"{rec}: not a synthetic recording folder (no gt.npz)")
        if refine:  # the recording's keypoints (and depth) are data terms of the refinement; fails fast on a mismatch
            target = motions[-1]
            rec_terms = recording_terms(rec, target, load_body_model(target.body_model))
        if has_gt:
            motions.append(motion_from_gt(rec))
            labels.append("ground_truth")
        if scene_path is None:
            name = str(load_gt(rec)["scene_name"]) if has_gt else scene_from_recording(rec.name)
            scene_path = rec.parent.parent / "scenes" / f"{name}.ply"
    if scene_path is not None:
        scene_path = Path(scene_path)
        if not scene_path.is_file():
            raise InputFileError(f"{scene_path}: scene mesh not found")
        scene = open_scene(scene_path)
        scene_mesh, floor_z = scene.mesh, scene.floor_z
    cfg = PipelineConfig(checks=replace(CheckConfig(), mu=mu), simulate=simulate)
    bodies: dict[str, BodyModel] = {}
    worlds: dict[tuple, HumanWorld] = {}
    results: dict[str, CheckResult] = {}

    def world_for(m: AmassMotion) -> tuple[BodyModel, HumanWorld]:
        body = bodies.get(m.body_model) or bodies.setdefault(m.body_model, load_body_model(m.body_model))
        key = (m.body_model, tuple(np.round(np.asarray(m.betas, float), 9)))
        if key not in worlds:
            worlds[key] = build_human_world(body, m.betas, scene_mesh, floor_z=floor_z, cfg=cfg)
        return body, worlds[key]

    controllers = dict(tracking_controllers or {})
    unknown = sorted(set(controllers) - set(labels) - ({"refined"} if refine else set()))
    if unknown:
        raise OptionError(f"tracking controllers given for {unknown}, which are not among the motions {labels}")
    for label, m in zip(labels, motions):
        body, world = world_for(m)
        mcfg = replace(cfg, checks=replace(cfg.checks, tracking_controller=controllers[label])) if label in controllers else cfg
        results[label] = check_human_motion(m, scene_mesh, body=body, world=world, floor_z=floor_z, cfg=mcfg, name=label)
    out = Path(out_dir)
    extra: dict[str, Any] = {"inputs": [str(p) for p in paths], "scene": None if scene_path is None else str(scene_path)}
    simulated: dict[str, str] = {}
    for label, m in zip(labels, motions):  # the trajectories the simulated bodies performed
        sim = results[label].simulation
        if sim is not None and sim.valid_frames() > 0:
            body, world = world_for(m)
            simulated[label] = write_simulated_npz(out / f"simulated_{label}.npz", world.humanoid, sim, body, floor_z=world.floor_z).name
    if simulated:
        extra["simulated"] = simulated
    refine_info = None
    if refine:
        target_label = _labels(paths)[-1]
        target = motions[len(paths) - 1]
        body, world = world_for(target)
        sim_summary, sres = None, None
        if refine_method == "sim":
            scfg = replace(SimRefineConfig(), floor_z_m=floor_z)
            if refine_iterations is not None:
                scfg = replace(scfg, fit=replace(scfg.fit, iterations=refine_iterations))
            sres = refine_against_simulation(target, body, world, scene_mesh, config=scfg, checks=cfg, observations=rec_terms)
            write_refined(out, sres, world, body)
            refined, sim_summary = sres.motion, sres.summary()
            last_fit = next((r["fit"] for r in reversed(sres.rounds[: sres.chosen + 1]) if "fit" in r), None)
            disp = _joint_displacement(target, refined)
            refine_info = {"seconds": sres.seconds, "mean_joint_displacement_m": disp[0], "max_joint_displacement_m": disp[1],
                           "terms_before": last_fit and last_fit["terms_before"], "terms_after": last_fit and last_fit["terms_after"]}  # fmt: skip
        else:
            rcfg = RefineConfig(floor_z=floor_z) if refine_iterations is None else RefineConfig(floor_z=floor_z, iterations=refine_iterations)
            refined, refine_info = refine_motion(target, body, scene_mesh, cfg=rcfg, extra_terms=rec_terms,
                                                 extra_vertex_ids=None if rec_terms is None else rec_terms.vertex_ids)
            write_motion_npz(out / "refined.npz", refined)
        ctrl = controllers.get("refined", controllers.get(target_label))  # by default as its input was simulated
        rcheck = replace(cfg, checks=replace(cfg.checks, tracking_controller=ctrl)) if ctrl is not None else cfg
        # the sim refinement tracked its result already; where the check would run the same
        # tracker (MPC, same settings), that tracking is judged instead of being run again
        done = None
        if sres is not None and sres.config.controller == "mpc" == rcheck.checks.tracking_controller:
            if sres.config.mpc.with_floor_z(sres.config.floor_z_m) == MpcTrackingConfig().with_floor_z(world.floor_z):
                done = sres.simulated
        results["refined"] = check_human_motion(refined, scene_mesh, body=body, world=world, floor_z=floor_z, cfg=rcheck, name="refined",
                                                tracking_result=done)  # fmt: skip
        before, after = results[target_label].summary, results["refined"].summary
        extra["refinement"] = {
            "input": target_label,
            "method": refine_method,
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
        if rec_terms is not None:
            extra["refinement"]["recording_terms"] = rec_terms.info
        if sim_summary is not None:
            extra["refinement"]["simulation"] = sim_summary
            extra["refinement"]["simulated_file"] = "refined_simulated.npz"
    json_path, html_path = write_report(results, out, frames_to_render=frames_to_render, extra=extra)
    return {
        "report_json": json_path,
        "report_html": html_path,
        "refined": (out / "refined.npz") if refine else None,
        "refined_simulated": (out / "refined_simulated.npz") if refine and refine_method == "sim" else None,
        "passed": {k: r.passed for k, r in results.items()},
        "refinement": refine_info and extra.get("refinement"),
        "simulated": {k: out / v for k, v in simulated.items()},
        "tracking": {k: {"controller": r.details["tracking"]["controller"], "status": r.verdicts["tracking"].status,
                         **{key: r.summary.get(key) for key in ("mean_tracking_error_m", "median_residual_force_m_g", "time_to_fall_s", "seconds_tracking")}}
                     for k, r in results.items() if r.simulation is not None},  # fmt: skip
    }


def _parse_frames(frames: str | None):

    if not frames:
        return None
    try:
        a, b = frames.split(":")
        sl = slice(int(a) if a else None, int(b) if b else None)
    except ValueError:
        raise OptionError(f"--frames must look like START:STOP (e.g. 0:120), got {frames!r}") from None
    if (sl.start is not None and sl.start < 0) or (sl.stop is not None and sl.stop < 0):
        raise OptionError(f"--frames START:STOP takes frame numbers >= 0, got {frames!r}")
    if sl.start is not None and sl.stop is not None and sl.stop <= sl.start:
        raise OptionError(f"--frames START:STOP needs STOP > START, got {frames!r}")
    return sl


def _check_robot_path(rob, robot_path: Path | None) -> None:
    """An explicit ``--robot-path`` that does not hold the robot is an error, not a silent fallback."""
    if robot_path is None:
        return
    given = Path(robot_path).expanduser().resolve()
    mjcf = Path(rob.config.mjcf_path).resolve()
    others = [d.resolve() for d in robot_search_dirs(None)]
    if (mjcf == given or given in mjcf.parents) or not any(mjcf == d or d in mjcf.parents for d in others):
        return
    raise InputFileError(f"--robot-path {robot_path}: holds no {rob.config.name} robot files (the MJCF found is {mjcf}, "
                     "from $LEMO_PHYS_ROBOTS or ../shared/robots); point --robot-path at the folder holding them or leave it out")


def run_retarget(
    motion_path: Path,
    robot: str,
    out: Path,
    robot_path: Path | None = None,
    scene: Path | None = None,
    frames: str | None = None,
    video: bool = True,
    baseline: bool = False,
    video_stride: int = 3,
    physics_report: bool = True,
    fps: float | None = None,
    track: bool = True,
) -> dict:
    """Retarget ``motion_path`` and write every output into ``out``; returns the checks dict.

    ``track``: also track the robot motion in MuJoCo with the robot's own motors
    (:func:`lemo_phys.retarget.tracking.track_retarget`): ``robot_tracked.npz`` (the simulated
    qpos), ``checks["tracking"]`` and the ``robot_tracking`` verdict of the report.

    ``fps``: frame rate of the robot outputs (npz, pkl, csv), resampled from the motion's
    (:func:`lemo_phys.retarget.export.resample_result`); None keeps the motion's rate.
    The checks, the physics report and the video use the motion's own rate.
    """
    if fps is not None:
        resample_times(2, 30.0, float(fps))  # a bad --fps fails before any heavy work

    _parse_frames(frames)  # a bad --frames fails before any heavy work
    motion = check_metres(read_amass(motion_path), str(motion_path))
    check_motion_dtypes(motion_path)  # floats, Anny betas in [0, 1], sane rotations
    check_motion_values(motion, str(motion_path))
    if robot_path is not None and not Path(robot_path).expanduser().exists():
        raise InputFileError(f"--robot-path {robot_path}: not found (give the folder holding the robot's files)")
    rob = load_robot(robot, robot_path)
    _check_robot_path(rob, robot_path)
    cfg = RetargetConfig.baseline() if baseline else RetargetConfig()
    result = retarget_motion(motion, rob, scene, cfg, frames=_parse_frames(frames))
    out.mkdir(parents=True, exist_ok=True)
    exported = resample_result(result, fps) if fps is not None else result
    write_robot_npz(out / "robot_motion.npz", exported)
    write_gmr_pickle(out / "robot_motion.pkl", exported)
    write_csv(out / "robot_motion.csv", exported)
    write_scene_xml(out / "robot_scene.xml", exported)
    checks = robot_checks(result)
    checks["inputs"] = {"motion": str(motion_path), "robot": rob.config.name, "mjcf": str(rob.config.mjcf_path), "scene": str(scene) if scene else None, "method": "baseline" if baseline else "contact+scene-aware", "decomposition": result.world.decomposition}
    checks["timings_s"] = result.timings
    checks["outputs_fps"] = {"motion_fps": float(result.fps), "robot_outputs_fps": float(exported.fps), "robot_output_frames": int(len(exported.qpos))}
    if video:
        joints = human_joints(motion)
        sl = _parse_frames(frames)
        if sl is not None:
            joints = joints[sl]
        # H.264 retarget.mp4 (imageio-ffmpeg), else retarget.webm (VP9/VP8): both play in browsers
        video_path = render_side_by_side(out / "retarget.mp4", result.world.model, result.qpos, joints, result.fps, stride=video_stride, titles=("human", rob.config.name))
        checks["video"] = video_path.name
    tracking = None
    if track:
        tracking = track_retarget(result)
        write_tracked_npz(out / "robot_tracked.npz", tracking, rob.config.name)
        checks["tracking"] = tracking.to_json()
    if physics_report:
        _physics_report(result, out, checks, tracking)
    write_json(out / "robot_checks.json", checks)
    return checks


def _physics_report(result, out: Path, checks: dict, tracking=None) -> None:
    """The shared physics checks + HTML report (``lemo_phys.physics.checks``) of the robot motion."""
    order = {c: result.contact_points.get(c) for c in result.contact_names}
    sites = [result.robot.config.frame(k).site for k in order.values() if k]
    claimed = result.contacts[:, [i for i, c in enumerate(result.contact_names) if order.get(c)]]

    res = check_motion(result.world.model, result.qpos, result.fps, CheckConfig(), contact_sites=sites, claimed_contacts=claimed, name=result.robot.config.name)
    for v in robot_verdicts(result.world.model, result.qpos, result.fps, checks, res.contacts, tracking):
        res.verdicts[v.check] = v
        if v.passed is not None:
            res.passed[v.check] = bool(v.passed)
    extra = {"video": checks["video"]} if checks.get("video") else {}  # the side-by-side video beside the report
    if tracking is not None:  # report.json "extra": the robot's tracking in simulation (summary, per joint)
        extra["robot_tracking"] = checks["tracking"]
    extra = extra or None
    write_report({result.robot.config.name: res}, out, title=f"Robot plausibility report: {result.robot.config.name}", extra=extra)
    checks["physics_summary"] = res.summary
    checks["verdicts"] = {k: v.to_json() for k, v in res.verdicts.items()}
    checks["plausible"] = res.ok
    checks["headline"] = res.headline()
