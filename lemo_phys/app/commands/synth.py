"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import OCCLUSIONS, PLACEMENT_MODES, choice_option, user_errors
from lemo_phys.errors import OptionError

log = logging.getLogger("lemo_phys")


def _scene_from_arg(spec: str):
    """``demo`` (embedded room), ``room:SEED`` (seeded primitive room) or a scene file
    (:func:`lemo_phys.scene.open_scene`)."""
    from lemo_phys.scene import load_demo_scene, open_scene
    from lemo_phys.scene.primitives import make_room

    if spec == "demo":
        return load_demo_scene()
    if spec.startswith("room:"):
        try:
            seed = int(spec.split(":", 1)[1])
        except ValueError:
            raise typer.BadParameter(f"--scene room:SEED needs an integer seed, got {spec!r}") from None
        return make_room(seed)
    return open_scene(Path(spec))


def synth(
    clip: Path = typer.Option(..., "--clip", exists=True, dir_okay=False, help="Body-model motion clip (npz from `lemo-phys ingest`)."),
    out: Path = typer.Option(..., "--out", help="PROX-layout dataset root to write into."),
    rec: str = typer.Option(..., "--rec", help="Recording name <Scene>_<subject>_<seq>, e.g. SynDemo01_00001_01."),
    scene: str = typer.Option("demo", "--scene", help="demo, room:SEED (primitive room) or a scene mesh path."),
    mode: str = choice_option("auto", "--mode", PLACEMENT_MODES, "Placement."),
    target: Optional[str] = typer.Option(None, "--target", help="Scene object label to sit on / stand by."),
    occlusion: str = choice_option("none", "--occlusion", OCCLUSIONS, "Lower-body occlusion."),
    occluder: Optional[str] = typer.Option(None, "--occluder", help="Scene object label to put between camera and person."),
    frames: Optional[str] = typer.Option(None, "--frames", help="START:STOP frame range of the clip."),
    seed: int = typer.Option(0, "--seed"),
    no_noise: bool = typer.Option(False, "--no-noise", help="No sensor noise (exact quantised depth, exact keypoints)."),
    color_scale: int = typer.Option(1, "--color-scale", min=1, max=2, help="Render colour at 1/N resolution (1 or 2) and upscale."),
    sheet: Optional[Path] = typer.Option(None, "--sheet", help="Also write a contact-sheet PNG here."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing recording of this name."),
) -> None:
    """Render a synthetic PROX-layout RGB-D recording (+ gt.npz ground truth) of a motion clip in a scene."""
    from lemo_phys.io.amass import read_amass
    from lemo_phys.synth.camera_rig import CameraConfig
    from lemo_phys.synth.contact_sheet import contact_sheet_png
    from lemo_phys.io.motion import slice_motion
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.placement import PlacementConfig
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.render import RenderConfig

    from lemo_phys.app.validate import check_motion_dtypes, check_motion_values

    rec_dir, kp_dir = out / "recordings" / rec, out / "keypoints" / rec
    if not overwrite and any(d.is_dir() and any(d.iterdir()) for d in (rec_dir, kp_dir)):
        raise OptionError(f"{rec_dir}: recording exists already; add --overwrite to replace it")
    motion = read_amass(clip)
    check_motion_dtypes(clip)  # floats, Anny betas in [0, 1], sane rotations
    check_motion_values(motion, str(clip))
    if frames:
        try:
            start, stop = (int(x) for x in frames.split(":"))
        except ValueError:
            raise OptionError(f"--frames must be START:STOP (integers), got {frames!r}") from None
        if not 0 <= start < stop <= motion.n_frames:
            raise OptionError(f"--frames {frames}: needs 0 <= START < STOP <= {motion.n_frames} (the frames of {clip})")
        motion = slice_motion(motion, start, stop)
    rec_dir = synthesize_recording(
        motion,
        _scene_from_arg(scene),
        out,
        rec,
        placement=PlacementConfig(mode=mode, target=target),
        camera=CameraConfig(occlusion=occlusion, occluder=occluder),
        noise=NoiseConfig.none() if no_noise else NoiseConfig(),
        render=RenderConfig(color_scale=color_scale),
        seed=seed,
        overwrite=overwrite,
        source={"clip": str(clip), "frames": frames},
    )
    log.info("wrote %s (ground truth: %s)", rec_dir, rec_dir / "gt.npz")
    if sheet is not None:
        log.info("wrote %s", contact_sheet_png(out, rec, sheet))


def synth_suite(
    clips: Path = typer.Option(..., "--clips", help="Ingested clip folder (manifest.json) from `lemo-phys ingest`."),
    out: Path = typer.Option(..., "--out", help="PROX-layout dataset root for the suite (suite.json inside)."),
    seed: int = typer.Option(0, "--seed"),
    suite: str = choice_option("default", "--suite", ("default", "tuning", "test"),
                               "default: the v3 suite (test split, fallback to val/train); tuning: val split only; "
                               "test: test split only (what scripts/bench_fit.py reports)."),  # fmt: skip
) -> None:
    """Write a synthetic benchmark suite (walk, turn, sit, idle; occlusion none..heavy; two rooms)."""
    from lemo_phys.synth.suite import synthesize_suite

    log.info("wrote %s", synthesize_suite(clips, out, seed=seed, suite=suite))


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    app.command("synth")(user_errors(out_dirs=("out",), out_files=("sheet",))(synth))
    app.command("synth-suite")(user_errors(synth_suite))
