#!/usr/bin/env python
"""Build the embedded demo clip from ../shared (development only; the result is committed).

Reads one CMU walking clip of the held-out test split (subject 07, "walk"), resamples it to
30 fps and stores only its canonical joint trajectories (float32, metres, z-up) in
``lemo_phys/data/demo/demo_walk_joints.npz`` — a compact derived asset, not the raw BVH.
The demo fits the body model to these joints on first run.

    .venv/bin/python scripts/build_demo_clip.py [--clip cmu/07/07_01.bvh] [--frames 120]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lemo_phys.mocap.readers import load_mocap

from lemo_phys.mocap.skeleton import resample
from lemo_phys.mocap.skeletons import load_mapping, mapped_positions
from lemo_phys.paths import PACKAGE_DATA_DIR, shared_dir
from lemo_phys.utils import atomic


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", default="cmu/07/07_01.bvh", help="path under ../shared/data/mocap")
    ap.add_argument("--frames", type=int, default=150, help="frames at 30 fps to keep")
    args = ap.parse_args()
    shared = shared_dir()
    if shared is None:
        raise SystemExit("../shared is needed to build the demo clip")
    src = shared / "data" / "mocap" / args.clip
    motion = resample(load_mocap(src), 30.0)
    mapping = load_mapping(motion.skeleton)
    names, joints, weights = mapped_positions(motion, mapping)
    joints = joints[: args.frames].astype(np.float32)
    out = PACKAGE_DATA_DIR / "demo" / "demo_walk_joints.npz"
    atomic.write_npz(
        out,
        {
            "joints": joints,
            "joint_names": np.array(names),
            "weights": weights.astype(np.float32),
            "fps": np.float32(30.0),
            "source": np.array(f"CMU Graphics Lab Motion Capture Database, clip {Path(args.clip).name}"),
            "conventions": np.array(json.dumps({"up": "z", "units": "metres", "fps": 30.0})),
        },
    )
    print(f"wrote {out} ({out.stat().st_size / 1024:.1f} KiB, {joints.shape[0]} frames, {len(names)} joints)")


if __name__ == "__main__":
    main()
