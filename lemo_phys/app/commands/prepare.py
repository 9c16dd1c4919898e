"""CLI command ``prepare`` (raw RGB-D capture + scan -> PROX-layout recording);
``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import user_errors
from lemo_phys.errors import OptionError

log = logging.getLogger("lemo_phys")


def prepare(
    raw: Path = typer.Argument(..., help="Plain capture folder (color/, depth/, intrinsics.json) or PROX-layout root; docs/prepare.md."),
    scene: Path = typer.Option(..., "--scene", exists=True, dir_okay=False, help="Room scan (PLY/OBJ/glTF, metres)."),
    out: Path = typer.Option(..., "--out", help="PROX dataset root to write (may be RAW for a PROX capture)."),
    name: Optional[str] = typer.Option(None, "--name", help="Recording name <Scene>_<subject>_<seq>; PROX: which recording."),
    cam2world: Optional[Path] = typer.Option(None, "--cam2world", exists=True, dir_okay=False, help="4x4 JSON colour camera -> scan; without it (and without the PROX file) the camera is registered to the scan."),
    scene_scale: float = typer.Option(1.0, "--scene-scale", help="Scale for a scan not in metres (0.001 for millimetres)."),
    steps: str = typer.Option("keypoints,masks", "--steps", help="Comma-separated detection steps: keypoints, masks."),
    max_side_px: int = typer.Option(960, "--max-side-px", min=64, help="Downscale frames to this longer side before BlazePose."),
    landmark_offsets: bool = typer.Option(True, "--landmark-offsets/--raw-landmarks",
                                          help="Move BlazePose's points by the landmark-definition offsets to the body model's BODY_25 joints (default), or write the raw mapping."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing keypoints/masks/recording."),
) -> None:
    """Register the camera to the scan when cam2world is missing, detect 2D keypoints (BlazePose -> BODY_25) and person masks (depth vs scan) so `lemo-phys fit` can read a raw capture."""
    from lemo_phys.prepare.keypoints import DetectorConfig
    from lemo_phys.prepare.pipeline import STEPS, PrepareConfig, prepare_recording

    chosen = tuple(s.strip() for s in steps.split(",") if s.strip())
    if not chosen or any(s not in STEPS for s in chosen):
        raise OptionError(f"--steps must be a comma-separated subset of {', '.join(STEPS)}, got {steps!r}")
    if not scene_scale > 0:
        raise OptionError(f"--scene-scale must be > 0, got {scene_scale!r}")
    config = PrepareConfig(detector=DetectorConfig(max_side_px=max_side_px, landmark_offsets=landmark_offsets), steps=chosen,
                           overwrite=overwrite)
    result = prepare_recording(raw, scene, out, name, cam2world=cam2world, scene_scale=scene_scale, config=config)
    fps = result.frames_per_s()
    typer.echo(f"wrote {result.rec_dir} ({result.n_frames} frames, {fps['total']:.1f} frames/s)")
    if result.registration is not None:
        reg = result.registration
        typer.echo(f"  camera registered to the scan: median distance {1000 * reg.residual_m:.1f} mm, "
                   f"{100 * reg.inlier_fraction:.0f} % of the background off the floor within 5 cm (registration.json)")
    if result.n_detected is not None:
        typer.echo(f"  person detected in {result.n_detected}/{result.n_frames} frames")
        if result.n_inconsistent:
            typer.echo(f"  {result.n_inconsistent} detection(s) not on the depth person: {result.n_recovered} found again "
                       f"in a crop around it, {result.n_inconsistent - result.n_recovered} written as no detection")
    if result.n_masked is not None:
        typer.echo(f"  person mask in {result.n_masked}/{result.n_frames} frames")
    typer.echo(f"next: lemo-phys fit {result.rec_dir} --out <fit folder>")


def register(app: typer.Typer) -> None:
    """Add ``prepare`` to ``app``."""
    app.command("prepare")(user_errors(out_dirs=("out",))(prepare))
