#!/usr/bin/env python
"""Build Stage 1's start-pose bank (``priors/pose_init_v1.npz`` + model card) from ingested clips.

    python scripts/train_start_poses.py --clips /tmp/ingest_all --out priors/ [--k 12]

Data: ``poses`` of the accepted train-split clips (every ``--stride``-th frame) plus their
left/right mirror images; k-means on the lower body and spine
(:data:`lemo_phys.priors.start_poses.CLUSTER_JOINTS`), seeded. Seconds on one core.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("train_start_poses")


def _pose_prior_script():
    spec = importlib.util.spec_from_file_location("train_pose_prior", Path(__file__).with_name("train_pose_prior.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def card(bank, hip_knee: np.ndarray) -> str:
    rows = "\n".join(
        f"| {i} | {w * 100:.1f} | {h:.0f} | {k:.0f} |" for i, (w, (h, k)) in enumerate(zip(bank.weights, hip_knee))
    )
    info = bank.info
    return f"""# Model card: Stage-1 start poses `pose_init_v1.npz`

**What**: {len(bank.poses)} body poses (axis-angle, 21 joints, {bank.body_model}) that Stage 1 of `lemo-phys fit`
tries per frame besides its warm start (`lemo_phys.fit.init.choose_start_poses`): the one whose BODY_25
keypoints reproject best after the root-only phase is where L-BFGS starts. Without them Stage 1 does not
reach sitting poses from a standing start.

**Data**: {info.get('clips')} accepted train-split clips of the ingested open mocap (CMU subjects 01-06,
ReActIdle, DeepMimic; see NOTICE), every {info.get('stride')}-th frame, {info.get('frames')} frames with mirror images.

**Method**: k-means (k-means++ seeding, {info.get('iters')} Lloyd iterations, seed {info.get('seed')}) on the
axis-angle of {', '.join(info.get('cluster_joints', []))}; each pose is its cluster's mean over all joints.
Rebuild: `python scripts/train_start_poses.py --clips INGEST_DIR --out priors/`.

| pose | % of frames | mean hip flexion (deg) | mean knee flexion (deg) |
|---|---|---|---|
{rows}

(Flexion here is the rotation angle of the hip and knee joints, averaged over left and right.)

**Limits**: poses absent from the training clips (lying, kneeling) are not in the bank; the bank is for the
Anny body model only (another body model starts from its warm start alone).
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("priors"))
    ap.add_argument("--k", type=int, default=12)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    from lemo_phys.body.anny_model import ANNY_JOINT_NAMES
    from lemo_phys.priors.start_poses import CLUSTER_JOINTS, StartPoses, cluster_start_poses
    from lemo_phys.utils.atomic import write_text

    t0 = time.time()
    tp = _pose_prior_script()
    train, clips = tp.load_split(args.clips, "train")
    x = train[:: args.stride]
    x = np.concatenate([x, tp.mirror_poses(x, ANNY_JOINT_NAMES)])
    poses, weights = cluster_start_poses(x, tuple(ANNY_JOINT_NAMES), args.k, args.seed, args.iters)
    info = {"clips": len(clips), "frames": int(len(x)), "stride": args.stride, "k": args.k, "iters": args.iters,
            "seed": args.seed, "cluster_joints": list(CLUSTER_JOINTS), "built": time.strftime("%Y-%m-%d")}  # fmt: skip
    bank = StartPoses(poses.astype(np.float32), weights, tuple(ANNY_JOINT_NAMES), "anny", info)
    args.out.mkdir(parents=True, exist_ok=True)
    bank.save(args.out / "pose_init_v1.npz")
    j = {n: i for i, n in enumerate(ANNY_JOINT_NAMES)}
    ang = np.linalg.norm(poses, axis=-1)
    hip_knee = np.degrees(np.stack([(ang[:, j["left_hip"]] + ang[:, j["right_hip"]]) / 2, (ang[:, j["left_knee"]] + ang[:, j["right_knee"]]) / 2], 1))
    write_text(args.out / "pose_init_v1.md", card(bank, hip_knee))
    log.info("wrote %s (%d poses) in %.1f s; hip/knee flexion deg: %s", args.out / "pose_init_v1.npz", args.k, time.time() - t0,
             np.round(hip_knee).astype(int).tolist())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
