"""CLI commands of this stage; ``lemo_phys.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from lemo_phys.clitools import robot_option, user_errors
from lemo_phys.errors import InputError

log = logging.getLogger(__name__)


def _parse_frames(frames: str | None):
    from lemo_phys.errors import InputError

    if not frames:
        return None
    try:
        a, b = frames.split(":")
        sl = slice(int(a) if a else None, int(b) if b else None)
    except ValueError:
        raise InputError(f"--frames must look like START:STOP (e.g. 0:120), got {frames!r}") from None
    if (sl.start is not None and sl.start < 0) or (sl.stop is not None and sl.stop < 0):
        raise InputError(f"--frames START:STOP takes frame numbers >= 0, got {frames!r}")
    if sl.start is not None and sl.stop is not None and sl.stop <= sl.start:
        raise InputError(f"--frames START:STOP needs STOP > START, got {frames!r}")
    return sl


def _check_robot_path(rob, robot_path: Path | None) -> None:
    """An explicit ``--robot-path`` that does not hold the robot is an error, not a silent fallback."""
    from lemo_phys.retarget.robots import robot_search_dirs

    if robot_path is None:
        return
    given = Path(robot_path).expanduser().resolve()
    mjcf = Path(rob.config.mjcf_path).resolve()
    others = [d.resolve() for d in robot_search_dirs(None)]
    if (mjcf == given or given in mjcf.parents) or not any(mjcf == d or d in mjcf.parents for d in others):
        return
    raise InputError(f"--robot-path {robot_path}: holds no {rob.config.name} robot files (the MJCF found is {mjcf}, "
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
) -> dict:
    """Retarget ``motion_path`` and write every output into ``out``; returns the checks dict.

    ``fps``: frame rate of the robot outputs (npz, pkl, csv), resampled from the motion's
    (:func:`lemo_phys.retarget.export.resample_result`); None keeps the motion's rate.
    The checks, the physics report and the video use the motion's own rate.
    """
    from lemo_phys.io.amass import read_amass
    from lemo_phys.retarget.checks import robot_checks
    from lemo_phys.retarget.export import resample_result, resample_times, write_csv, write_gmr_pickle, write_robot_npz, write_scene_xml
    from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion
    from lemo_phys.retarget.robots import load_robot
    from lemo_phys.utils.atomic import write_json

    from lemo_phys.io.amass import check_metres

    if fps is not None:
        resample_times(2, 30.0, float(fps))  # a bad --fps fails before any heavy work
    from lemo_phys.utils.validate import check_motion_dtypes, check_motion_values

    _parse_frames(frames)  # a bad --frames fails before any heavy work
    motion = check_metres(read_amass(motion_path), str(motion_path))
    check_motion_dtypes(motion_path)  # floats, Anny betas in [0, 1], sane rotations
    check_motion_values(motion, str(motion_path))
    if robot_path is not None and not Path(robot_path).expanduser().exists():
        raise InputError(f"--robot-path {robot_path}: not found (give the folder holding the robot's files)")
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
        from lemo_phys.retarget.pipeline import human_joints
        from lemo_phys.retarget.render import render_side_by_side

        joints = human_joints(motion)
        sl = _parse_frames(frames)
        if sl is not None:
            joints = joints[sl]
        # H.264 retarget.mp4 (imageio-ffmpeg), else retarget.webm (VP9/VP8): both play in browsers
        video_path = render_side_by_side(out / "retarget.mp4", result.world.model, result.qpos, joints, result.fps, stride=video_stride, titles=("human", rob.config.name))
        checks["video"] = video_path.name
    if physics_report:
        _physics_report(result, out, checks)
    write_json(out / "robot_checks.json", checks)
    return checks


def _physics_report(result, out: Path, checks: dict) -> None:
    """The shared physics checks + HTML report (``lemo_phys.physics.checks``) of the robot motion."""
    from lemo_phys.physics.checks import CheckConfig, check_motion
    from lemo_phys.report.physics_report import write_report

    order = {c: result.contact_points.get(c) for c in result.contact_names}
    sites = [result.robot.config.frame(k).site for k in order.values() if k]
    claimed = result.contacts[:, [i for i, c in enumerate(result.contact_names) if order.get(c)]]
    from lemo_phys.retarget.checks import robot_verdicts

    res = check_motion(result.world.model, result.qpos, result.fps, CheckConfig(), contact_sites=sites, claimed_contacts=claimed, name=result.robot.config.name)
    for v in robot_verdicts(result.world.model, result.qpos, result.fps, checks, res.contacts):
        res.verdicts[v.check] = v
        if v.passed is not None:
            res.passed[v.check] = bool(v.passed)
    extra = {"video": checks["video"]} if checks.get("video") else None  # the side-by-side video beside the report
    write_report({result.robot.config.name: res}, out, title=f"Robot plausibility report: {result.robot.config.name}", extra=extra)
    checks["physics_summary"] = res.summary
    checks["verdicts"] = {k: v.to_json() for k, v in res.verdicts.items()}
    checks["plausible"] = res.ok
    checks["headline"] = res.headline()


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("retarget")
    @user_errors
    def retarget(
        motion: Path = typer.Argument(..., help="AMASS-style motion .npz (ours, genuine AMASS, a fit stage's output)."),
        robot: str = robot_option("cmu_humanoid", "A shipped robot or a robot mapping YAML file (see docs/retarget.md)."),
        out: Path = typer.Option(Path("retarget-output"), "--out", help="Output folder."),
        robot_path: Path = typer.Option(None, "--robot-path", help="Folder holding third-party robot MJCFs (default $LEMO_PHYS_ROBOTS, then ../shared/robots)."),
        scene: Path = typer.Option(None, "--scene", help="Scene .ply (with its .json) the motion was captured in; default a floor at z=0."),
        frames: str = typer.Option(None, "--frames", help="START:STOP frame range."),
        no_video: bool = typer.Option(False, "--no-video", help="Skip the side-by-side video (H.264 retarget.mp4, else VP9 retarget.webm)."),
        baseline: bool = typer.Option(False, "--baseline", help="Plain per-frame IK without contact/scene handling (for comparison)."),
        video_stride: int = typer.Option(3, "--video-stride", min=1, help="Render every N-th frame."),
        physics_report: bool = typer.Option(True, "--physics-report/--no-physics-report", help="Also run the shared physics checks (lemo_phys.physics.checks) on the robot motion and write report.html."),
        fps: float = typer.Option(None, "--fps", min=1.0, max=1000.0, help="Frame rate of robot_motion.npz/.pkl/.csv (e.g. 30, 50, 60; quaternions slerped, joints interpolated). Default: the motion's rate."),
    ) -> None:
        """Retarget a body-model motion to a humanoid robot (contact- and scene-aware IK with mink).

        Writes robot_motion.npz (qpos, root quaternion WXYZ), robot_motion.pkl (GMR layout,
        root_rot XYZW), robot_motion.csv (Unitree/BeyondMimic layout, no header, quaternion XYZW; columns and fps
        in robot_motion.csv.json), robot_scene.xml,
        robot_checks.json, report.html (shared physics checks) and retarget.mp4.
        """
        checks = run_retarget(motion, robot, out, robot_path, scene, frames, not no_video, baseline, video_stride, physics_report, fps=fps)
        s = checks["summary"]
        typer.echo(
            f"{checks['robot']}: {s['frames']} frames, IK {s['ik_frames_per_s']:.0f} frames/s, joint-limit violations {s['joint_limit_violations']}, "
            f"self-collision in {s['self_collision_frames']} frames (max {100 * s['self_collision_max_depth_m']:.1f} cm), "
            f"foot slide {100 * s['foot_slide_mean_m_s']:.2f} cm/s, scene penetration max {100 * s['scene_penetration_max_m']:.2f} cm -> {out}"
        )
        if "headline" in checks:
            typer.echo(checks["headline"])
