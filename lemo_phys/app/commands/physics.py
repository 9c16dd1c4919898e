"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

from pathlib import Path

import typer

from lemo_phys.app.clitools import GEOMETRIES, JOINT_TYPES, choice_option, user_errors
from lemo_phys.physics import CONCAVITY_THRESHOLD  # an import-free module: --help stays light

#: export-mjcf --keyframes (lemo_phys.physics.world.KEYFRAME_MODES; not imported here: --help stays light)
KEYFRAME_MODES: tuple[str, ...] = ("first", "all")
#: physics --refine-method (lemo_phys.app.runs.REFINE_METHODS; not imported here: --help stays light)
REFINE_METHODS: tuple[str, ...] = ("sim", "proxy")


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("export-mjcf")
    @user_errors
    def export_mjcf_cmd(
        motion: Path = typer.Argument(..., help="Motion .npz (AMASS-style, lemo-phys or genuine AMASS); its body_model and betas build the humanoid."),
        scene: Path = typer.Option(None, "--scene", help="Scene mesh (.ply with its .json sidecar, or any mesh); omitted: a floor plane at z = 0."),
        out: Path = typer.Option(..., "--out", help="Output folder: humanoid.xml, scene.xml, assets/*.stl, motion_qpos.npz."),
        geometry: str = choice_option("primitives", "--geometry", GEOMETRIES, "Humanoid collision geometry: primitives (capsules/boxes) | hulls (per-part convex hulls)."),
        joints: str = choice_option("ball", "--joints", JOINT_TYPES, "Humanoid joints: ball (qpos quaternion wxyz per joint) | hinge3 (3 hinge angles, radians)."),
        model_path: Path = typer.Option(None, "--model-path", help="Folder with SMPL-X model files (only for SMPL-X motions)."),
        threshold: float = typer.Option(CONCAVITY_THRESHOLD, "--threshold", help="CoACD concavity threshold of the scene's convex decomposition (lemo_phys.physics.CONCAVITY_THRESHOLD)."),
        free_joint: bool = typer.Option(False, "--free-joint/--no-free-joint", help="Write the free root joint into humanoid.xml too (default: none, so dm_control's arena.add_free_entity can add it; scene.xml always has it)."),
        keyframes: str = choice_option("first", "--keyframes", KEYFRAME_MODES, "scene.xml keyframes: first (frame0 only; the motion is in motion_qpos.npz) | all (frame0 ... frame<T-1>)."),
        exact_keyframes: bool = typer.Option(False, "--exact-keyframes", help="Write the keyframes exactly as the motion's frames (default: raised out of the floor by its deepest penetration, e.g. box toes dipping below z = 0)."),
    ) -> None:
        """MJCF humanoid + convex-decomposed scene + the motion as MuJoCo qpos (root quaternion wxyz), for MuJoCo's viewer and dm_control."""
        from lemo_phys.app.validate import check_number, read_motion_checked

        check_number(threshold, "--threshold", above=0.0, maximum=1.0)
        read_motion_checked(motion)  # metres, float storage, Anny betas in [0, 1], sane rotations
        from lemo_phys.physics.world import export_mjcf

        res = export_mjcf(motion, out, scene, geometry=geometry, joints=joints, model_path=model_path, threshold=threshold,
                          free_joint=free_joint, keyframes=keyframes, exact_keyframes=exact_keyframes)
        typer.echo(
            f"wrote {res['humanoid_xml']}, {res['scene_xml']} and {res['qpos_npz']} "
            f"({res['frames']} frames, humanoid {res['mass_kg']:.1f} kg, {res['hulls']} scene hulls, "
            f"{res['keyframes']} keyframe{'s' if res['keyframes'] != 1 else ''})"
        )

    @app.command("physics")
    @user_errors
    def physics_cmd(
        motions: list[Path] = typer.Argument(..., help="Motion .npz file(s) (AMASS-style); several are compared side by side."),
        scene: Path = typer.Option(None, "--scene", help="Scene mesh (.ply with its .json sidecar, or any mesh); omitted: floor only (or the recording's scene)."),
        out: Path = typer.Option(..., "--out", help="Output folder: report.json, report.html (+ refined.npz)."),
        refine: bool = typer.Option(False, "--refine", help="Refine the last motion and re-check it (writes refined.npz; with --refine-method sim also refined_simulated.npz)."),
        refine_method: str = choice_option("sim", "--refine-method", REFINE_METHODS, "Refinement: sim (fitted to what the MuJoCo-simulated body performs, rounds judged by MuJoCo) | proxy (torch terms: COM proxy, flight, SDF)."),
        recording: Path = typer.Option(None, "--recording", help="PROX-layout recording: adds its gt.npz as 'ground_truth' (synthetic recordings) and its scene; with --refine, its 2D keypoints are a data term of the refinement (the motion must be fitted to it)."),
        mu: float = typer.Option(0.8, "--mu", help="Friction coefficient of the contact cones."),
        simulate: bool = typer.Option(True, "--simulate/--no-simulate", help="Run the PD-tracking simulation check."),
        frames: int = typer.Option(6, "--frames", help="Rendered frames per motion in the report (0: none)."),
        iterations: int = typer.Option(None, "--iterations", help="Refinement fit iterations per round (default: RefineConfig / SimRefineConfig.fit)."),
    ) -> None:
        """Physics checks (penetration, ghost force, skating, floating, balance, tracking) -> report.json + report.html."""
        import json

        from lemo_phys.app.validate import check_count, check_number, read_motion_checked

        check_number(mu, "--mu", minimum=0.0)  # NaN would silently change the ghost-force verdict
        check_count(frames, "--frames", 0)
        if iterations is not None:
            check_count(iterations, "--iterations", 1)
        for path in motions:
            read_motion_checked(path)  # metres, float storage, Anny betas in [0, 1], sane rotations
        from lemo_phys.app.runs import run_physics
        from lemo_phys.utils.atomic import json_default

        res = run_physics(motions, scene, out, refine=refine, recording=recording, mu=mu, simulate=simulate,
                          frames_to_render=frames, refine_iterations=iterations, refine_method=refine_method)
        typer.echo(f"wrote {res['report_json']} and {res['report_html']}")
        if res["refined"] is not None:
            typer.echo(f"wrote {res['refined']}")
        if res.get("refined_simulated") is not None:
            typer.echo(f"wrote {res['refined_simulated']}")
        typer.echo(json.dumps(res["passed"], default=json_default))
