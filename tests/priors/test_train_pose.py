"""Training of the pose prior and the start-pose bank (lemo_phys.priors.train_pose,
lemo_phys.priors.start_poses) and their ``lemo-phys train-priors`` models, on a tiny synthetic
ingest folder built here (no ../shared data needed)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.cli_errors import assert_one_error_line  # noqa: E402
from lemo_phys.app.cli import app
from lemo_phys.body.anny_model import ANNY_JOINT_NAMES
from lemo_phys.errors import ConfigError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.priors.start_poses import StartPoses, StartPosesTrainConfig, train_start_poses
from lemo_phys.priors.train_pose import PosePriorTrainConfig, mirror_poses, train_pose_prior

#: toe joints stay at rest in ingested data: the prior leaves them unmodelled
TOES = ("left_foot", "right_foot")


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 21, 3)`` poses around two 'postures' (standing-ish and knees bent), toes at rest."""
    centre = np.zeros((2, 21, 3))
    j = {name: i for i, name in enumerate(ANNY_JOINT_NAMES)}
    for side in ("left", "right"):
        centre[1, j[f"{side}_hip"], 0] = -1.2
        centre[1, j[f"{side}_knee"], 0] = 1.3
        centre[:, j[f"{side}_elbow"], 2] = 0.6 if side == "left" else -0.6
    which = rng.integers(0, 2, size=n)
    out = centre[which] + rng.normal(0.0, 0.08, size=(n, 21, 3))
    out[:, [j[t] for t in TOES]] = 0.0
    return out


@pytest.fixture(scope="module")
def ingest(tmp_path_factory) -> Path:
    """An ingest folder (manifest.json + clips/) with 3 train, 1 val and 1 test clip of 40 frames."""
    root = tmp_path_factory.mktemp("ingest")
    rng = np.random.default_rng(7)
    clips = []
    for i, split in enumerate(("train", "train", "train", "val", "test")):
        t = 40
        motion = AmassMotion(trans=np.zeros((t, 3)), root_orient=np.zeros((t, 3)),
                             poses=_poses(rng, t).reshape(t, 63), betas=np.full(6, 0.5), fps=30.0,
                             gender="neutral", body_model="anny", joint_names=ANNY_JOINT_NAMES)  # fmt: skip
        rel = f"clips/s{i}/c{i}.npz"
        write_motion_npz(root / rel, motion)
        clips.append({"clip": f"s{i}/c{i}", "subject": f"s{i}", "split": split, "accepted": True, "file": rel,
                      "frames": t, "duration_s": t / 30.0})  # fmt: skip
    (root / "manifest.json").write_text(json.dumps({"version": 1, "body_model": "anny", "fps": 30.0, "clips": clips}))
    return root


def test_mirror_twice_is_identity():
    x = np.random.default_rng(0).normal(size=(5, 21, 3))
    m = mirror_poses(x, ANNY_JOINT_NAMES)
    assert not np.allclose(m, x)
    np.testing.assert_array_equal(mirror_poses(m, ANNY_JOINT_NAMES), x)


def test_train_pose_prior_end_to_end(ingest, tmp_path):
    from lemo_phys.priors.pose_prior import PosePrior

    cfg = PosePriorTrainConfig(components=(1, 2), reg_covar=(1e-3, 1e-2), max_iter=30, stride=2)
    res = train_pose_prior(ingest, tmp_path, cfg)
    prior = PosePrior.load(res["prior"])  # the runtime loader reads what training wrote
    info = prior.info
    assert info["splits"]["train"]["clips"] == 3 and info["train_frames_used"] == 2 * 3 * 20  # stride 2, mirrored
    assert sorted(info["unmodelled_joints"]) == sorted(TOES)
    # the selection rule: the candidate with the best 5th-percentile val log-likelihood
    sel = info["selection"]
    assert len(sel) == 4
    best = max(sel.values(), key=lambda s: s["val_ll_p5"])
    assert (info["components"], info["reg_covar"]) == (best["K"], best["reg_covar"])
    # the prior prefers the data over random poses
    import torch

    data = torch.as_tensor(_poses(np.random.default_rng(1), 50))
    rand = torch.as_tensor(np.random.default_rng(2).uniform(-1.5, 1.5, size=(50, 21, 3)))
    assert prior.energy(data).median() < prior.energy(rand).median()
    card = res["card"].read_text()
    assert "lemo-phys train-priors --model pose" in card and "--components 1,2" in card
    # --card-only rewrites the card from the npz
    res["card"].unlink()
    train_pose_prior(ingest, tmp_path, cfg, card_only=True)
    assert res["card"].read_text() == card


def test_train_start_poses_end_to_end(ingest, tmp_path):
    res = train_start_poses(ingest, tmp_path, StartPosesTrainConfig(k=3, stride=2))
    bank = StartPoses.load(res["bank"])
    assert bank.poses.shape == (3, 21, 3) and bank.body_model == "anny"
    assert bank.weights.sum() == pytest.approx(1.0) and np.all(np.diff(bank.weights) <= 0)
    assert bank.info["frames"] == 2 * 3 * 20
    assert "--model start-poses" in res["card"].read_text()


def test_bad_config_values():
    with pytest.raises(ConfigError, match="components"):
        PosePriorTrainConfig(components=(0,))
    with pytest.raises(ConfigError, match="select"):
        PosePriorTrainConfig(select="median")
    with pytest.raises(ConfigError, match="k"):
        StartPosesTrainConfig(k=0)


def test_cli_start_poses(ingest, tmp_path):
    res = CliRunner().invoke(app, ["train-priors", "--model", "start-poses", "--data", str(ingest),
                                   "--out", str(tmp_path), "--k", "2", "--stride", "3"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert StartPoses.load(tmp_path / "pose_init_v1.npz").poses.shape == (2, 21, 3)


def test_cli_bad_model(tmp_path):
    res = CliRunner().invoke(app, ["train-priors", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--model", "gmm"])
    assert_one_error_line(res, "--model", "gmm", "start-poses")


def test_cli_bad_pose_options(ingest, tmp_path):
    res = CliRunner().invoke(app, ["train-priors", "--data", str(ingest), "--out", str(tmp_path / "o"),
                                   "--model", "pose", "--components", "4,six"])  # fmt: skip
    assert_one_error_line(res, "--components")
    res = CliRunner().invoke(app, ["train-priors", "--data", str(ingest), "--out", str(tmp_path / "o"),
                                   "--model", "all", "--select", "median"])  # fmt: skip
    assert_one_error_line(res, "--select")


def test_cli_needs_every_split(ingest, tmp_path):
    """`--model pose` needs a test split; the error comes before any training."""
    data = tmp_path / "data"
    data.mkdir()
    man = json.loads((ingest / "manifest.json").read_text())
    man["clips"] = [c for c in man["clips"] if c["split"] != "test"]
    (data / "manifest.json").write_text(json.dumps(man))
    res = CliRunner().invoke(app, ["train-priors", "--data", str(data), "--out", str(tmp_path / "o"), "--model", "pose"])
    assert_one_error_line(res, "'test'")


def test_cli_defaults_are_the_config_defaults():
    """The CLI's documented defaults are those of the frozen trainer configs."""
    import typer.main

    cmd = typer.main.get_command(app).commands["train-priors"]  # type: ignore[attr-defined]
    defaults = {p.name: p.default for p in cmd.params}
    pose, start = PosePriorTrainConfig(), StartPosesTrainConfig()
    assert tuple(int(v) for v in defaults["components"].split(",")) == pose.components
    assert tuple(float(v) for v in defaults["reg_covar"].split(",")) == pose.reg_covar
    for f in ("stride", "max_iter", "unmodelled_sigma", "select", "seed"):
        assert defaults[f] == getattr(pose, f), f
    for f in ("k", "stride", "iters", "seed"):
        assert defaults[f] == getattr(start, f), f
    assert defaults["no_mirror"] is (not pose.mirror) and pose.mirror == start.mirror
    assert defaults["model"] == "both"
    assert dataclasses.is_dataclass(pose) and type(pose).__dataclass_params__.frozen  # type: ignore[attr-defined]
    assert isinstance(app, typer.Typer)
