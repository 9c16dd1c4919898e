"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`.

``lemo-phys train-priors --data CLIPS_DIR --out DIR [--model smoothness|infill|both]
[--minutes M] [--epochs N] [--seed S] [--threads N]`` trains LEMO's priors on ingested clips
(see :func:`lemo_phys.priors.train.train_and_document`).
"""

from __future__ import annotations

from pathlib import Path

import typer

from lemo_phys.app.clitools import user_errors


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("train-priors")
    @user_errors
    def train_priors(
        data: Path = typer.Option(..., "--data", help="ingested clips (manifest.json + clips/, from `lemo-phys ingest`)"),
        out: Path = typer.Option(..., "--out", help="output folder for <model>_v1.pt, _loss.png and the model card .md"),
        model: str = typer.Option("both", "--model", help="smoothness | infill | both"),
        minutes: float = typer.Option(20.0, "--minutes", help="wall-time budget per model (minutes)"),
        epochs: int = typer.Option(1000, "--epochs", help="maximum epochs per model (an epoch = steps-per-epoch steps)"),
        seed: int = typer.Option(0, "--seed", help="random seed (sampling, masks, init)"),
        threads: int = typer.Option(1, "--threads", help="CPU threads for torch (other jobs share the machine)"),
        lr: float = typer.Option(None, "--lr", help="Adam learning rate (default: per model, see docs/priors.md)"),
        batch: int = typer.Option(None, "--batch", help="windows per step (default: per model)"),
        steps_per_epoch: int = typer.Option(None, "--steps-per-epoch", help="optimiser steps per epoch (default: smoothness 25, infill 50)"),
        no_contacts: bool = typer.Option(False, "--no-contacts", help="infill: train the contact-free baseline"),
        card_only: bool = typer.Option(False, "--card-only", help="re-evaluate OUT/<model>_v1.pt and rewrite its card"),
    ) -> None:
        """Train LEMO's smoothness prior and/or motion infiller (seeded; GPU if available)."""
        from lemo_phys.errors import OptionError
        from lemo_phys.priors.train import train_and_document

        if model not in ("smoothness", "infill", "both"):
            raise OptionError(f"--model must be smoothness, infill or both, got {model!r}")
        names = ["smoothness", "infill"] if model == "both" else [model]
        for name in names:
            res = train_and_document(name, data, out, minutes=minutes, epochs=epochs, seed=seed, threads=threads,
                                     lr=lr, batch=batch, steps_per_epoch=steps_per_epoch,
                                     contact_rows=not no_contacts, card_only=card_only)
            typer.echo(f"{name}: wrote {res['weights']} and {res['card']}")
