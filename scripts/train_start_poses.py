#!/usr/bin/env python
"""Build Stage 1's start-pose bank (thin wrapper of ``lemo-phys train-priors --model start-poses``).

    python scripts/train_start_poses.py --data /tmp/ingest_all --out priors/ [--k 12]

Writes ``OUT/pose_init_v1.npz`` and its model card ``OUT/pose_init_v1.md`` (package code:
:func:`lemo_phys.priors.start_poses.train_start_poses`; options: ``lemo-phys train-priors --help``,
``--clips`` is accepted for ``--data``).
"""

from __future__ import annotations

import sys

from lemo_phys.app.cli import app

if __name__ == "__main__":
    sys.exit(app(["train-priors", "--model", "start-poses", *sys.argv[1:]]))
