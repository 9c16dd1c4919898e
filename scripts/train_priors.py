#!/usr/bin/env python
"""Train the learned priors on ingested clips (thin wrapper of ``lemo-phys train-priors``).

``--model smoothness|infill|pose|start-poses|both|all`` (default ``both`` = smoothness + infill;
``pose`` and ``start-poses`` are also wrapped by ``scripts/train_pose_prior.py`` and
``scripts/train_start_poses.py``).

    python scripts/train_priors.py --data /tmp/ingest_all --out priors --model infill --minutes 30

Writes ``OUT/<model>_v1.pt``, ``OUT/<model>_v1_loss.png`` and the model card
``OUT/<model>_v1.md`` (package code: :func:`lemo_phys.priors.train.train_and_document`).
Resumes from ``OUT/<model>_ckpt.pt``.
"""

from __future__ import annotations

import sys

from lemo_phys.app.cli import app

if __name__ == "__main__":
    sys.exit(app(["train-priors", *sys.argv[1:]]))
