"""CLI commands of the fit: ``fit`` and ``eval``; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import BODY_MODELS, SMOOTH_TERMS, choice_option, user_errors
from lemo_phys.errors import InputError, InputFileError, OptionError

log = logging.getLogger("lemo_phys")


def _parse_stages(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.replace(" ", "").split(",") if s)
    except ValueError:
        raise OptionError(f"--stages must be a comma-separated list like 1,2,3, got {text!r}") from None


#: the fewest frames Stage 3 can fit: the motion infiller's window (lemo_phys.priors.infill)
INFILL_MIN_FRAMES = 16


def _check_stage3_length(root: Path, name: str) -> None:
    """:class:`InputError` before any work when the recording is shorter than Stage 3's infiller needs."""
    from lemo_phys.io.prox import ProxRecording

    try:
        n = len(ProxRecording.open(root, name).frames)
    except InputError:
        return  # the fit itself reports what is wrong with the recording
    if n < INFILL_MIN_FRAMES:
        raise InputFileError(
            f"{root / 'recordings' / name}: {n} frames, but Stage 3's motion infiller needs at least {INFILL_MIN_FRAMES}; "
            "fit Stages 1-2 only (--stages 1,2) or use a longer recording"
        )


def _fit_scene(fit_dir: Path, recording: Path | None) -> Path | None:
    """The scene ``eval`` scores NonColl against when ``--scene`` is not given.

    The scene the fit used (``fit.json`` ``scene``), else the recording's scene
    (``<root>/scenes/<Scene>.ply``); None, with a warning, when neither exists.
    """
    import json

    used = None
    try:
        used = json.loads((fit_dir / "fit.json").read_text(encoding="utf-8")).get("scene")
    except (OSError, ValueError, AttributeError):
        pass
    if used and used != "ground-plane" and Path(used).is_file():
        log.info("NonColl against the fit's scene %s (fit.json)", used)
        return Path(used)
    if recording is not None and Path(recording).parent.name == "recordings":
        from lemo_phys.io.prox import scene_from_recording

        candidate = Path(recording).parent.parent / "scenes" / f"{scene_from_recording(Path(recording).name)}.ply"
        if candidate.is_file():
            log.info("NonColl against the recording's scene %s", candidate)
            return candidate
    if used == "ground-plane":
        log.info("the fit used the ground plane only: NonColl is not computed (give --scene to score one)")
    else:
        log.warning("no scene found (fit.json names none, the recording has none): NonColl is not computed; give --scene")
    return None


def register(app: typer.Typer) -> None:
    """Add ``fit`` and ``eval`` to ``app``."""

    @app.command("fit")
    @user_errors
    def fit(
        rec: Path = typer.Argument(..., help="Recording folder <root>/recordings/<name> (PROX layout)."),
        out: Path = typer.Option(..., "--out", help="Output folder: stage1.npz, stage2.npz, stage3.npz, fit.json."),
        scene: Optional[Path] = typer.Option(None, "--scene", help="Scene mesh (PLY/OBJ). Default: <root>/scenes/<Scene>.ply if present, else the ground plane."),
        no_scene: bool = typer.Option(False, "--no-scene", help="Fit against the ground plane z = 0 only."),
        stages: str = typer.Option("1,2,3", "--stages", help="Stages to run: 1, 1,2 or 1,2,3."),
        body_model: str = choice_option("anny", "--body-model", BODY_MODELS, "Body model."),
        smooth: str = choice_option("latent", "--smooth", SMOOTH_TERMS, "Stage 2/3 smoothness term: latent (LEMO's learned prior) or a baseline."),
        no_friction: bool = typer.Option(False, "--no-friction", help="Drop the contact friction term."),
        rgb_only: bool = typer.Option(False, "--rgb-only", help="Do not use depth (E_D off)."),
        model_path: Optional[Path] = typer.Option(None, "--model-path", help="Folder with the SMPL-X model files (SMPLX_NEUTRAL.npz; --body-model smplx only)."),
    ) -> None:
        """Fit the body model to a recording with LEMO's three stages (resumable)."""
        if smooth not in ("latent", "l2_velocity", "l2_acceleration", "dct", "none"):
            raise OptionError(f"--smooth must be latent, l2_velocity, l2_acceleration, dct or none, got {smooth!r}")
        if body_model not in ("anny", "smplx"):
            raise OptionError(f"--body-model must be anny or smplx, got {body_model!r}")
        if model_path is not None and body_model != "smplx":
            raise OptionError("--model-path is for --body-model smplx (Anny needs no model files)")
        stage_list = _parse_stages(stages)
        if not rec.is_dir():  # before the heavy imports: a mistyped path answers in well under a second
            raise InputFileError(f"{rec}: recording folder not found (expected <root>/recordings/<name>)")
        if scene is not None and not no_scene and not scene.is_file():
            raise InputFileError(f"{scene}: scene mesh not found")
        from lemo_phys.fit.observations import ObservationConfig
        from lemo_phys.fit.observations import split_recording_path
        from lemo_phys.fit.pipeline import FitConfig, fit_recording

        root, name = split_recording_path(rec)
        if 3 in stage_list:
            _check_stage3_length(root, name)
        if no_scene:
            scene = None
        elif scene is None:
            from lemo_phys.io.prox import scene_from_recording

            candidate = root / "scenes" / f"{scene_from_recording(name)}.ply"
            scene = candidate if candidate.is_file() else None
        elif not scene.is_file():
            raise InputFileError(f"{scene}: scene mesh not found")
        cfg = FitConfig(stages=stage_list, smooth=smooth, friction=not no_friction,  # type: ignore[arg-type]
                        observations=ObservationConfig(use_depth=not rgb_only))  # fmt: skip
        model = None
        if body_model == "smplx":
            from lemo_phys.body import load_body_model

            model = load_body_model("smplx", model_path=model_path)
        record = fit_recording(rec, out, scene, config=cfg, body_model=body_model, model=model)
        for stage, info in record["stages"].items():
            if "seconds" in info:
                typer.echo(f"stage {stage}: {info['seconds']:.1f} s -> {out / info['file']}")
            else:
                typer.echo(f"stage {stage}: already done")
        typer.echo(f"fit record: {out / 'fit.json'}")

    @app.command("eval")
    @user_errors(out_dirs=(), out_files=("out",))
    def evaluate(
        fit_dir: Path = typer.Argument(..., help="A `lemo-phys fit` output folder."),
        gt: Optional[Path] = typer.Option(None, "--gt", help="The recording folder (its gt.npz gives ground truth when synthetic)."),
        scene: Optional[Path] = typer.Option(None, "--scene", help="Scene mesh for the non-collision score."),
        out: Optional[Path] = typer.Option(None, "--out", help="metrics.json path (default FIT_DIR/metrics.json)."),
    ) -> None:
        """Metrics of each fitted stage: 2DJE, MPJPE, PVE, PSKL, skating, non-collision, acceleration."""
        if not fit_dir.is_dir():  # before the heavy imports
            raise InputFileError(f"{fit_dir}: fit output folder not found")
        if gt is not None and not gt.is_dir():
            raise InputFileError(f"--gt {gt}: recording folder not found (expected <root>/recordings/<name>)")
        from lemo_phys.body import load_body_model
        from lemo_phys.fit.evaluate import evaluate_fit, markdown_table, write_metrics
        from lemo_phys.fit.scene_field import load_scene_field

        if scene is None:
            scene = _fit_scene(fit_dir, gt)
        elif not scene.is_file():
            raise InputFileError(f"--scene {scene}: scene mesh not found")
        sdf = load_scene_field(scene) if scene is not None else None
        metrics = evaluate_fit(fit_dir, gt, sdf, load_body_model("anny"))
        path = write_metrics(metrics, out or fit_dir / "metrics.json")
        typer.echo(markdown_table(metrics))
        typer.echo(f"metrics: {path}")
