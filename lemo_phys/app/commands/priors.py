"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`.

``lemo-phys train-priors --data CLIPS_DIR --out DIR [--model smoothness|infill|pose|start-poses|both|all]``
trains the learned priors on ingested clips, all from one command:

* ``smoothness``, ``infill``: LEMO's motion priors (:func:`lemo_phys.priors.train.train_and_document`;
  ``--minutes --epochs --lr --batch --steps-per-epoch --no-contacts``);
* ``pose``: the Gaussian-mixture pose prior ``pose_gmm_v1.npz``
  (:func:`lemo_phys.priors.train_pose.train_pose_prior`; ``--components --reg-covar --max-iter
  --unmodelled-sigma --select --stride --no-mirror``);
* ``start-poses``: Stage 1's start-pose bank ``pose_init_v1.npz``
  (:func:`lemo_phys.priors.start_poses.train_start_poses`; ``--k --iters --stride --no-mirror``);
* ``both`` = smoothness + infill (the historical default), ``all`` = pose, start-poses,
  smoothness, infill (the quick ones first).

``--seed``, ``--threads`` and ``--card-only`` apply to every model. The defaults below are those
of :class:`~lemo_phys.priors.train_pose.PosePriorTrainConfig` and
:class:`~lemo_phys.priors.start_poses.StartPosesTrainConfig` (tests/test_priors_train_pose.py
checks they agree).
"""

from __future__ import annotations

from pathlib import Path

import typer

from lemo_phys.app.clitools import user_errors

#: values of ``--model``; ``both`` and ``all`` expand to several models
MODEL_CHOICES: dict[str, tuple[str, ...]] = {
    "smoothness": ("smoothness",), "infill": ("infill",), "pose": ("pose",), "start-poses": ("start-poses",),
    "both": ("smoothness", "infill"), "all": ("pose", "start-poses", "smoothness", "infill"),
}
#: manifest splits each model reads
_SPLITS = {"smoothness": ("train", "val"), "infill": ("train", "val"), "pose": ("train", "val", "test"),
           "start-poses": ("train",)}


def _numbers(text: str, kind: type, flag: str) -> tuple:
    """``"4,6,8"`` -> ``(4, 6, 8)`` (``kind`` int or float); an OptionError naming ``flag`` otherwise."""
    from lemo_phys.errors import OptionError

    try:
        values = tuple(kind(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values:
        raise OptionError(f"{flag} must be a comma-separated list of {'integers' if kind is int else 'numbers'}, got {text!r}")
    return values


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("train-priors")
    @user_errors
    def train_priors(
        data: Path = typer.Option(..., "--data", "--clips", help="ingested clips (manifest.json + clips/, from `lemo-phys ingest`)"),
        out: Path = typer.Option(..., "--out", help="output folder for the weights / npz files and their model cards (.md)"),
        model: str = typer.Option("both", "--model", help="smoothness | infill | pose | start-poses | both (= smoothness + infill) | all"),
        minutes: float = typer.Option(20.0, "--minutes", help="smoothness/infill: wall-time budget per model (minutes)"),
        epochs: int = typer.Option(1000, "--epochs", help="smoothness/infill: maximum epochs per model (an epoch = steps-per-epoch steps)"),
        seed: int = typer.Option(0, "--seed", help="random seed (sampling, masks, init, EM and k-means seeding)"),
        threads: int = typer.Option(1, "--threads", help="CPU threads for torch (other jobs share the machine)"),
        lr: float = typer.Option(None, "--lr", help="smoothness/infill: Adam learning rate (default: per model, see docs/priors.md)"),
        batch: int = typer.Option(None, "--batch", help="smoothness/infill: windows per step (default: per model)"),
        steps_per_epoch: int = typer.Option(None, "--steps-per-epoch", help="smoothness/infill: optimiser steps per epoch (default: smoothness 25, infill 50)"),
        no_contacts: bool = typer.Option(False, "--no-contacts", help="infill: train the contact-free baseline"),
        card_only: bool = typer.Option(False, "--card-only", help="only rewrite the model card(s) from the files in OUT (smoothness/infill: re-evaluate)"),
        stride: int = typer.Option(4, "--stride", help="pose, start-poses: use every N-th train frame (30 fps clips)"),
        no_mirror: bool = typer.Option(False, "--no-mirror", help="pose, start-poses: do not add the left/right mirror image of each train pose"),
        components: str = typer.Option("4,6,8", "--components", help="pose: candidate numbers of mixture components K, comma separated"),
        reg_covar: str = typer.Option("1e-4,1e-3,3e-3", "--reg-covar", help="pose: candidate covariance diagonal regularisers (rad^2), comma separated"),
        max_iter: int = typer.Option(150, "--max-iter", help="pose: EM iterations at most per candidate"),
        unmodelled_sigma: float = typer.Option(0.2, "--unmodelled-sigma", help="pose: std (rad) of the isotropic Gaussian on joints constant in the data (toes)"),
        select: str = typer.Option("p5", "--select", help="pose: model selection on val, p5 (5th-percentile log-likelihood; robust to unusual poses) or mean"),
        k: int = typer.Option(12, "--k", help="start-poses: number of poses in the bank"),
        iters: int = typer.Option(30, "--iters", help="start-poses: k-means (Lloyd) iterations"),
    ) -> None:
        """Train the learned priors: LEMO's smoothness prior and motion infiller, the GMM pose prior, the start-pose bank (seeded)."""
        import os

        from lemo_phys.errors import InputFileError, OptionError

        if model in MODEL_CHOICES and {"pose", "start-poses"} & set(MODEL_CHOICES[model]):
            # before torch / OpenMP start (as the old scripts did): on a shared machine extra OpenMP
            # threads only spin; the pose prior's EM took twice the CPU time without this
            os.environ.setdefault("OMP_NUM_THREADS", str(max(threads, 1)))
        if model not in MODEL_CHOICES:
            raise OptionError(f"--model must be one of {' | '.join(MODEL_CHOICES)}, got {model!r}")
        names = MODEL_CHOICES[model]
        if threads < 1:
            raise OptionError(f"--threads must be at least 1, got {threads}")
        # settings first, so a bad option fails before hours of training
        pose_cfg = start_cfg = None
        if "pose" in names:
            from lemo_phys.priors.train_pose import PosePriorTrainConfig

            pose_cfg = PosePriorTrainConfig(
                components=_numbers(components, int, "--components"), stride=stride,
                reg_covar=_numbers(reg_covar, float, "--reg-covar"), max_iter=max_iter,
                unmodelled_sigma=unmodelled_sigma, mirror=not no_mirror, seed=seed, select=select)  # fmt: skip
        if "start-poses" in names:
            from lemo_phys.priors.start_poses import StartPosesTrainConfig

            start_cfg = StartPosesTrainConfig(k=k, stride=stride, iters=iters, seed=seed, mirror=not no_mirror)
        if not card_only:
            from lemo_phys.mocap.ingest import read_manifest

            if not data.is_dir():
                raise InputFileError(f"{data} is not a folder: pass the output folder of `lemo-phys ingest` as --data")
            for split in ("train", "val", "test"):
                if any(split in _SPLITS[n] for n in names) and not read_manifest(data, split=split):
                    raise InputFileError(f"{data}/manifest.json has no accepted clips in the {split!r} split "
                                         f"(--model {model} needs it): ingest more mocap or check lemo_phys/mocap/splits.yaml")
        for name in names:
            if name == "pose":
                from lemo_phys.priors.train_pose import train_pose_prior

                res = train_pose_prior(data, out, pose_cfg, threads=threads, card_only=card_only)
                typer.echo(f"pose: wrote {res['card']}" if card_only else f"pose: wrote {res['prior']} and {res['card']}")
            elif name == "start-poses":
                from lemo_phys.priors.start_poses import train_start_poses

                res = train_start_poses(data, out, start_cfg, card_only=card_only)
                typer.echo(f"start-poses: wrote {res['card']}" if card_only else f"start-poses: wrote {res['bank']} and {res['card']}")
            else:
                from lemo_phys.priors.train import train_and_document

                res = train_and_document(name, data, out, minutes=minutes, epochs=epochs, seed=seed, threads=threads,
                                         lr=lr, batch=batch, steps_per_epoch=steps_per_epoch,
                                         contact_rows=not no_contacts, card_only=card_only)
                typer.echo(f"{name}: wrote {res['weights']} and {res['card']}")
