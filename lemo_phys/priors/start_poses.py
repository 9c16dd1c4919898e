"""Stage-1 start poses: a small bank of representative body poses learned from mocap.

Stage 1 starts every frame from one pose and L-BFGS only finds the nearest minimum: from a
standing start it does not reach a sitting pose (the hips and knees must bend by ~90 deg
against the pose prior). The bank holds ``K`` cluster centres of the training poses, clustered
on the lower body and spine (where the large, discrete differences are: standing, sitting,
crouching, stepping) and averaged over all joints; :func:`lemo_phys.fit.init.choose_start_poses`
picks, per frame, the bank pose (or the warm start) whose 2D keypoints fit best.

File ``priors/pose_init_v1.npz``: ``poses (K, 21, 3)`` axis-angle radians of the 21 body joints
(the body model's ``joint_names`` order, world-aligned rest axes; no quaternions stored),
``weights (K,)`` fraction of training frames per cluster, ``joint_names``, ``body_model``,
``conventions`` and ``info`` (JSON). Built by :func:`train_start_poses`
(``lemo-phys train-priors --model start-poses``).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lemo_phys.errors import ConfigError, InputFileError, MissingModelFilesError
from lemo_phys.paths import PRIORS_DIR
from lemo_phys.utils.atomic import write_npz

DEFAULT_START_POSES = PRIORS_DIR / "pose_init_v1.npz"
TRAIN_HINT = ("rebuild it with `lemo-phys train-priors --model start-poses --data INGEST_DIR --out priors/` "
              "(lemo_phys.priors.start_poses.train_start_poses)")
#: file names written into the output folder
START_POSES_FILE = "pose_init_v1.npz"
START_POSES_CARD = "pose_init_v1.md"
#: joints the clustering looks at (the lower body and spine)
CLUSTER_JOINTS: tuple[str, ...] = ("left_hip", "right_hip", "left_knee", "right_knee", "spine1", "spine2", "spine3")


@dataclass(frozen=True)
class StartPoses:
    """A bank of start poses.

    Attributes:
        poses: ``(K, 21, 3)`` axis-angle radians.
        weights: ``(K,)`` fraction of training frames nearest each pose.
        joint_names: the 21 body joints.
        body_model: the body model the poses are for.
        info: provenance (clips, frames, seed).
    """

    poses: np.ndarray
    weights: np.ndarray
    joint_names: tuple[str, ...]
    body_model: str
    info: dict

    @classmethod
    def load(cls, path: str | Path | None = None) -> "StartPoses":
        """Load ``priors/pose_init_v1.npz`` (or ``path``)."""
        path = Path(path) if path is not None else DEFAULT_START_POSES
        if not path.is_file():
            raise MissingModelFilesError(f"start-pose bank not found at {path}: {TRAIN_HINT}")
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("poses", "weights", "joint_names", "body_model") if k not in z.files]
            if missing:
                raise InputFileError(f"{path} lacks {missing}: not a start-pose file; {TRAIN_HINT}")
            poses = np.asarray(z["poses"], np.float32)
            if poses.ndim != 3 or poses.shape[1:] != (21, 3):
                raise InputFileError(f"{path}: poses must be (K, 21, 3), got {poses.shape}; {TRAIN_HINT}")
            return cls(poses, np.asarray(z["weights"], np.float64), tuple(str(n) for n in z["joint_names"]),
                       str(z["body_model"]), json.loads(str(z["info"])) if "info" in z.files else {})  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Write atomically."""
        conv = {"rotations": "axis-angle radians, body joints in joint_names order", "quaternion_order": "wxyz (none stored)"}
        return write_npz(Path(path), {
            "poses": self.poses.astype(np.float32), "weights": self.weights, "joint_names": np.array(self.joint_names),
            "body_model": np.array(self.body_model), "conventions": np.array(json.dumps(conv)), "info": np.array(json.dumps(self.info)),
        })  # fmt: skip


def cluster_start_poses(
    poses: np.ndarray, joint_names: tuple[str, ...], k: int, seed: int = 0, iters: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """k-means of ``poses (N, 21, 3)`` on :data:`CLUSTER_JOINTS`; returns ``(K, 21, 3)``
    per-cluster mean poses (all joints) and ``(K,)`` cluster fractions."""
    from lemo_phys.priors.pose_prior import _kmeans_init

    if len(poses) < k:
        raise InputFileError(f"need at least {k} poses to build {k} start poses, got {len(poses)}")
    idx = [joint_names.index(n) for n in CLUSTER_JOINTS]
    feats = poses[:, idx].reshape(len(poses), -1)
    centres = _kmeans_init(feats, k, iters, np.random.default_rng(seed))
    dist = (feats**2).sum(1)[:, None] - 2 * feats @ centres.T + (centres**2).sum(1)[None]
    lab = np.argmin(dist, axis=1)
    out = np.stack([poses[lab == j].mean(0) if np.any(lab == j) else poses[0] for j in range(k)])
    frac = np.bincount(lab, minlength=k) / len(lab)
    order = np.argsort(-frac)
    return out[order], frac[order]


def load_start_poses_for(body_model: str, path: str | Path | None = None) -> np.ndarray | None:
    """``(K, 21, 3)`` bank poses for ``body_model``, or None when the bank is for another model
    (Stage 1 then starts from the warm start only)."""
    bank = StartPoses.load(path)
    return bank.poses if bank.body_model == body_model else None


# --------------------------------------------------------------------------- building the bank
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StartPosesTrainConfig:
    """Settings of :func:`train_start_poses` (the ``lemo-phys train-priors --model start-poses`` options).

    Attributes:
        k: number of poses in the bank (``--k``).
        stride: use every N-th train frame (30 fps clips) (``--stride``).
        iters: Lloyd iterations of the k-means after k-means++ seeding (``--iters``).
        seed: k-means seed (``--seed``).
        mirror: add the left/right mirror image of every train pose (``--no-mirror`` turns it off).
    """

    k: int = 12
    stride: int = 4
    iters: int = 30
    seed: int = 0
    mirror: bool = True

    def __post_init__(self) -> None:
        for name, flag, value in (("k", "--k", self.k), ("stride", "--stride", self.stride),
                                  ("iters", "--iters", self.iters)):  # fmt: skip
            if value < 1:
                raise ConfigError(f"start poses {name} ({flag}) must be at least 1, got {value}")


def _hip_knee_deg(poses: np.ndarray, joint_names: tuple[str, ...]) -> np.ndarray:
    """``(K, 2)`` mean hip and knee rotation angles (degrees, left/right averaged) of ``poses (K, 21, 3)``."""
    j = {n: i for i, n in enumerate(joint_names)}
    ang = np.linalg.norm(poses, axis=-1)
    return np.degrees(np.stack([(ang[:, j["left_hip"]] + ang[:, j["right_hip"]]) / 2,
                                (ang[:, j["left_knee"]] + ang[:, j["right_knee"]]) / 2], 1))  # fmt: skip


def start_poses_card(bank: StartPoses, hip_knee: np.ndarray) -> str:
    """The model card ``pose_init_v1.md`` (markdown) of ``bank``; ``hip_knee (K, 2)`` from :func:`_hip_knee_deg`."""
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
ReActIdle, DeepMimic; see NOTICE), every {info.get('stride')}-th frame, {info.get('frames')} frames{' with mirror images' if info.get('mirror', True) else ''}.

**Method**: k-means (k-means++ seeding, {info.get('iters')} Lloyd iterations, seed {info.get('seed')}) on the
axis-angle of {', '.join(info.get('cluster_joints', []))}; each pose is its cluster's mean over all joints.
Rebuild: `lemo-phys train-priors --model start-poses --data INGEST_DIR --out priors/`.

| pose | % of frames | mean hip flexion (deg) | mean knee flexion (deg) |
|---|---|---|---|
{rows}

(Flexion here is the rotation angle of the hip and knee joints, averaged over left and right.)

**Limits**: poses absent from the training clips (lying, kneeling) are not in the bank; the bank is for the
Anny body model only (another body model starts from its warm start alone).
"""


def train_start_poses(data: str | Path, out: str | Path, config: StartPosesTrainConfig | None = None,
                      card_only: bool = False) -> dict:
    """Build the start-pose bank from the train split of the ingest folder ``data``: k-means
    (:func:`cluster_start_poses`) of every ``stride``-th train pose plus its mirror image; writes
    ``out/pose_init_v1.npz`` and its model card ``out/pose_init_v1.md`` (``card_only``: only
    rewrite the card from the npz). Seconds on one core. Returns ``{"bank": path, "card": path,
    "info": info}``."""
    from lemo_phys.body.anny_model import ANNY_JOINT_NAMES
    from lemo_phys.priors.train_pose import load_split, mirror_poses
    from lemo_phys.utils.atomic import write_text

    cfg = config or StartPosesTrainConfig()
    out = Path(out)
    path, card = out / START_POSES_FILE, out / START_POSES_CARD
    if card_only:
        if not path.is_file():
            raise InputFileError(f"{path} not found: build it first (without --card-only)")
        bank = StartPoses.load(path)
        write_text(card, start_poses_card(bank, _hip_knee_deg(bank.poses.astype(np.float64), bank.joint_names)))
        return {"bank": path, "card": card, "info": bank.info}
    t0 = time.time()
    names = tuple(ANNY_JOINT_NAMES)
    train, clips = load_split(Path(data), "train")
    x = train[:: cfg.stride]
    if cfg.mirror:
        x = np.concatenate([x, mirror_poses(x, names)])
    poses, weights = cluster_start_poses(x, names, cfg.k, cfg.seed, cfg.iters)
    info = {"clips": len(clips), "frames": int(len(x)), "stride": cfg.stride, "k": cfg.k, "iters": cfg.iters,
            "seed": cfg.seed, "cluster_joints": list(CLUSTER_JOINTS), "built": time.strftime("%Y-%m-%d")}  # fmt: skip
    if not cfg.mirror:
        info["mirror"] = False
    bank = StartPoses(poses.astype(np.float32), weights, names, "anny", info)
    out.mkdir(parents=True, exist_ok=True)
    bank.save(path)
    hip_knee = _hip_knee_deg(poses, names)
    write_text(card, start_poses_card(bank, hip_knee))
    log.info("wrote %s (%d poses) in %.1f s; hip/knee flexion deg: %s", path, cfg.k, time.time() - t0,
             np.round(hip_knee).astype(int).tolist())
    return {"bank": path, "card": card, "info": info}


__all__ = [
    "CLUSTER_JOINTS", "DEFAULT_START_POSES", "START_POSES_CARD", "START_POSES_FILE", "StartPoses", "StartPosesTrainConfig",
    "cluster_start_poses", "load_start_poses_for", "start_poses_card", "train_start_poses",
]
