#!/usr/bin/env python
"""Train the Gaussian-mixture pose prior (thin wrapper of ``lemo-phys train-priors --model pose``).

    python scripts/train_pose_prior.py --data /tmp/ingest_all --out priors/

Writes ``OUT/pose_gmm_v1.npz`` and its model card ``OUT/pose_gmm_v1.md`` (package code:
:func:`lemo_phys.priors.train_pose.train_pose_prior`; options: ``lemo-phys train-priors --help``,
``--clips`` is accepted for ``--data``).
"""

from __future__ import annotations

import sys

from lemo_phys.app.cli import app

if __name__ == "__main__":
    sys.exit(app(["train-priors", "--model", "pose", *sys.argv[1:]]))
