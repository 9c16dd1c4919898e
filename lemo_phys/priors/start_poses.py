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
``conventions`` and ``info`` (JSON). Built by ``scripts/train_start_poses.py``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lemo_phys.errors import InputError, MissingModelFilesError
from lemo_phys.paths import PRIORS_DIR
from lemo_phys.utils.atomic import write_npz

DEFAULT_START_POSES = PRIORS_DIR / "pose_init_v1.npz"
TRAIN_HINT = "rebuild it with `python scripts/train_start_poses.py --clips INGEST_DIR --out priors/`"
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
                raise InputError(f"{path} lacks {missing}: not a start-pose file; {TRAIN_HINT}")
            poses = np.asarray(z["poses"], np.float32)
            if poses.ndim != 3 or poses.shape[1:] != (21, 3):
                raise InputError(f"{path}: poses must be (K, 21, 3), got {poses.shape}; {TRAIN_HINT}")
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
        raise InputError(f"need at least {k} poses to build {k} start poses, got {len(poses)}")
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


__all__ = ["CLUSTER_JOINTS", "DEFAULT_START_POSES", "StartPoses", "cluster_start_poses", "load_start_poses_for"]
