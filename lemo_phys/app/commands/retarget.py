"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from lemo_phys.app.clitools import robot_option, user_errors

log = logging.getLogger(__name__)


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
        track: bool = typer.Option(True, "--track/--no-track", help="Track the robot motion in MuJoCo with the robot's own motors (no root force): time-to-fall, tracking error, torque saturation per joint, robot_tracked.npz (docs/retarget.md)."),
        fps: float = typer.Option(None, "--fps", min=1.0, max=1000.0, help="Frame rate of robot_motion.npz/.pkl/.csv (e.g. 30, 50, 60; quaternions slerped, joints interpolated). Default: the motion's rate."),
    ) -> None:
        """Retarget a body-model motion to a humanoid robot (contact- and scene-aware IK with mink).

        Writes robot_motion.npz (qpos, root quaternion WXYZ), robot_motion.pkl (GMR layout,
        root_rot XYZW), robot_motion.csv (Unitree/BeyondMimic layout, no header, quaternion XYZW; columns and fps
        in robot_motion.csv.json), robot_scene.xml,
        robot_checks.json, report.html (shared physics checks), retarget.mp4 and
        robot_tracked.npz (the robot motion as the robot performs it in MuJoCo, root quaternion WXYZ).
        """
        from lemo_phys.app.runs import run_retarget

        checks = run_retarget(motion, robot, out, robot_path, scene, frames, not no_video, baseline, video_stride, physics_report, fps=fps, track=track)
        s = checks["summary"]
        typer.echo(
            f"{checks['robot']}: {s['frames']} frames, IK {s['ik_frames_per_s']:.0f} frames/s, joint-limit violations {s['joint_limit_violations']}, "
            f"self-collision in {s['self_collision_frames']} frames (max {100 * s['self_collision_max_depth_m']:.1f} cm), "
            f"foot slide {100 * s['foot_slide_mean_m_per_s']:.2f} cm/s, scene penetration max {100 * s['scene_penetration_max_m']:.2f} cm -> {out}"
        )
        if "tracking" in checks:
            typer.echo(f"tracking in simulation: {checks['tracking']['verdict']['reason']}")
        if "headline" in checks:
            typer.echo(checks["headline"])
