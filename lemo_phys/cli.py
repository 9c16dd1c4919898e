"""The ``lemo-phys`` command line.

Every user error (bad file, missing model files, wrong option) is printed as one
message and exits with status 2; a traceback means a bug.
"""

from __future__ import annotations

import importlib
import logging
import sys
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.clitools import BODY_MODELS, OCCLUSIONS, PLACEMENT_MODES, choice_option, user_errors
from lemo_phys.errors import InputError
from lemo_phys.utils.logs import setup_logging

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="lemo-phys: capture 4D human motion in 3D scenes (LEMO) and check it against MuJoCo physics.",
)
log = logging.getLogger("lemo_phys")


_user_errors = user_errors


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"lemo-phys {version('lemo-phys')}")
        except PackageNotFoundError:  # running from a source tree that was not installed
            typer.echo("lemo-phys (not installed)")
        raise typer.Exit(0)


@app.callback()
def main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    setup_logging(verbose)


@app.command()
@_user_errors
def ingest(
    src: Path = typer.Option(..., "--src", help="Folder of mocap clips (BVH, DeepMimic humanoid3d_*.txt), searched recursively."),
    out: Path = typer.Option(..., "--out", help="Output folder: clips/<subject>/<clip>.npz and manifest.json."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Parallel worker processes (one per core is best)."),
    body_model: str = choice_option("anny", "--body-model", BODY_MODELS, "Body model backend."),
    limit: Optional[int] = typer.Option(None, "--limit", min=1, help="Only the first N clips (for a quick try)."),
) -> None:
    """Turn mocap skeleton clips into body-model motion clips (AMASS-style npz) with a train/val/test manifest."""
    from lemo_phys.io.ingest import ingest as run_ingest

    if body_model not in ("anny", "smplx"):
        raise InputError(f"--body-model must be anny or smplx, got {body_model!r}")
    from lemo_phys.io.ingest import load_splits

    summary = run_ingest(src, out, jobs=jobs, body_model=body_model, limit=limit)
    for split, row in summary.table().items():
        log.info(
            "%-5s %3d clips, %3d accepted, %6.2f min, mean joint error %.1f mm, max %.1f mm",
            split, row["clips"], row["accepted"], row["minutes"], 1000 * row["mean_joint_error_m"], 1000 * row["max_joint_error_m"],
        )
    log.info("wrote %s (%.0f s)", out / "manifest.json", summary.seconds)
    listed = load_splits()
    unlisted = sorted({r.subject for r in summary.records} - set(listed))
    if unlisted:
        log.warning("%d subject(s) not named in lemo_phys/io/splits.yaml were put in the train split: %s",
                    len(unlisted), ", ".join(unlisted[:20]) + (" ..." if len(unlisted) > 20 else ""))  # fmt: skip
    if summary.records and not any(r.accepted for r in summary.records):
        first = summary.records[0]
        raise InputError(f"no clip was accepted: all {len(summary.records)} rejected (e.g. {first.source}: {first.reason[:160]}); "
                         f"every reason is in {out / 'manifest.json'}")  # fmt: skip


@app.command("body-figure")
@_user_errors(out_dirs=(), out_files=("out",))
def body_figure(
    out: Path = typer.Option(Path("body_markers.png"), "--out", help="PNG to write."),
    body_model: str = choice_option("anny", "--body-model", BODY_MODELS, "Body model backend."),
    model_path: Optional[Path] = typer.Option(None, "--model-path", help="Folder of SMPL-X model files (smplx only)."),
) -> None:
    """Render the body model with LEMO's markers and contact vertices (PNG, offscreen)."""
    from lemo_phys.body import load_body_model
    from lemo_phys.report.body_figure import render_body_markers_png

    model = load_body_model(body_model, model_path=model_path)
    render_body_markers_png(model, out)
    log.info("wrote %s", out)


def _scene_from_arg(spec: str):
    """``demo`` (embedded room), ``room:SEED`` (seeded primitive room) or a mesh path."""
    from lemo_phys.scene import load_demo_scene, load_scene
    from lemo_phys.scene.primitives import make_room

    if spec == "demo":
        return load_demo_scene()
    if spec.startswith("room:"):
        try:
            seed = int(spec.split(":", 1)[1])
        except ValueError:
            raise typer.BadParameter(f"--scene room:SEED needs an integer seed, got {spec!r}") from None
        return make_room(seed)
    return load_scene(Path(spec))


@app.command()
@_user_errors(out_dirs=("out",), out_files=("sheet",))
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
    from lemo_phys.errors import InputError
    from lemo_phys.io.amass import read_amass
    from lemo_phys.synth.camera_rig import CameraConfig
    from lemo_phys.synth.contact_sheet import contact_sheet_png
    from lemo_phys.synth.motion import slice_motion
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.placement import PlacementConfig
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.render import RenderConfig

    from lemo_phys.utils.validate import check_motion_dtypes, check_motion_values

    rec_dir, kp_dir = out / "recordings" / rec, out / "keypoints" / rec
    if not overwrite and any(d.is_dir() and any(d.iterdir()) for d in (rec_dir, kp_dir)):
        raise InputError(f"{rec_dir}: recording exists already; add --overwrite to replace it")
    motion = read_amass(clip)
    check_motion_dtypes(clip)  # floats, Anny betas in [0, 1], sane rotations
    check_motion_values(motion, str(clip))
    if frames:
        try:
            start, stop = (int(x) for x in frames.split(":"))
        except ValueError:
            raise InputError(f"--frames must be START:STOP (integers), got {frames!r}") from None
        if not 0 <= start < stop <= motion.n_frames:
            raise InputError(f"--frames {frames}: needs 0 <= START < STOP <= {motion.n_frames} (the frames of {clip})")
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


@app.command("synth-suite")
@_user_errors
def synth_suite(
    clips: Path = typer.Option(..., "--clips", help="Ingested clip folder (manifest.json) from `lemo-phys ingest`."),
    out: Path = typer.Option(..., "--out", help="PROX-layout dataset root for the suite (suite.json inside)."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Write the fixed synthetic benchmark suite (walk, turn, sit, idle; occlusion none..heavy; two rooms)."""
    from lemo_phys.synth.suite import synthesize_suite

    log.info("wrote %s", synthesize_suite(clips, out, seed=seed))


@app.command()
@_user_errors
def demo(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Output folder."),
) -> None:
    """Run the demo on the embedded data and print where everything is."""
    from lemo_phys.demo import run_demo

    outputs = run_demo(out)
    typer.echo("demo outputs:")
    for label, path in outputs.items():
        typer.echo(f"  {label:<28} {path}")


# Commands owned by each stage of the data flow live next to their code; each module
# has ``register(app)`` that adds its commands (see lemo_phys/clitools.py).
COMMAND_MODULES: tuple[str, ...] = (
    "lemo_phys.priors.commands",
    "lemo_phys.fit.commands",
    "lemo_phys.physics.commands",
    "lemo_phys.retarget.commands",
    "lemo_phys.batch.commands",
    "lemo_phys.view.commands",
)
for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def run() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
