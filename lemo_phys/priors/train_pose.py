"""Training of the Gaussian-mixture pose prior on ingested clips (``lemo-phys train-priors --model pose``).

Data: ``poses (T, 63)`` (axis-angle radians of the 21 body joints, SMPL order, world-aligned
rest axes; no quaternions are written, lemo-phys' quaternion order would be wxyz) of the
accepted clips of the manifest's train split, every ``stride``-th frame, plus their
left/right mirror images (``mirror=False`` to disable). The number of components and the
covariance regulariser are chosen from ``components`` x ``reg_covar`` on the val split by
``select`` (default ``"p5"``: the 5th percentile of the per-frame log-likelihood, i.e. the
prior that least punishes unusual held-out poses; ``"mean"``: the mean log-likelihood); the
test split is only used for the numbers in the model card. Seeded; about 3-5 minutes on one
(shared) CPU core for the shipped prior.

Writes ``OUT/pose_gmm_v1.npz`` (format and runtime prior: :mod:`lemo_phys.priors.pose_prior`)
and the model card ``OUT/pose_gmm_v1.md``. :func:`mirror_poses` and :func:`load_split` are
shared with the start-pose bank (:func:`lemo_phys.priors.start_poses.train_start_poses`).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lemo_phys.errors import ConfigError, InputFileError

log = logging.getLogger(__name__)

#: file names written into the output folder
POSE_PRIOR_FILE = "pose_gmm_v1.npz"
POSE_PRIOR_CARD = "pose_gmm_v1.md"


@dataclass(frozen=True)
class PosePriorTrainConfig:
    """Settings of :func:`train_pose_prior` (the ``lemo-phys train-priors --model pose`` options).

    Attributes:
        components: candidate numbers of mixture components K (``--components 4,6,8``).
        stride: use every N-th train frame (30 fps clips) (``--stride``).
        reg_covar: candidate covariance diagonal regularisers, rad^2 (``--reg-covar 1e-4,1e-3,3e-3``).
        max_iter: EM iterations at most per candidate (``--max-iter``).
        unmodelled_sigma: std (rad) of the isotropic Gaussian on joints constant in the data,
            the toes (``--unmodelled-sigma``).
        mirror: add the left/right mirror image of every train pose (``--no-mirror`` turns it off).
        seed: seed of the EM initialisation and of the card's random/perturbed poses (``--seed``).
        select: model selection on val, ``"p5"`` (5th-percentile log-likelihood; robust to
            unusual poses) or ``"mean"`` (mean log-likelihood) (``--select``).
    """

    components: tuple[int, ...] = (4, 6, 8)
    stride: int = 4
    reg_covar: tuple[float, ...] = (1e-4, 1e-3, 3e-3)
    max_iter: int = 150
    unmodelled_sigma: float = 0.2
    mirror: bool = True
    seed: int = 0
    select: str = "p5"

    def __post_init__(self) -> None:
        object.__setattr__(self, "components", tuple(int(k) for k in self.components))
        object.__setattr__(self, "reg_covar", tuple(float(r) for r in self.reg_covar))
        if not self.components or any(k < 1 for k in self.components):
            raise ConfigError(f"pose prior components (--components) must be positive integers, got {list(self.components)}")
        if not self.reg_covar or any(not np.isfinite(r) or r <= 0 for r in self.reg_covar):
            raise ConfigError(f"pose prior reg_covar (--reg-covar) must be positive numbers, got {list(self.reg_covar)}")
        if self.stride < 1:
            raise ConfigError(f"pose prior stride (--stride) must be at least 1, got {self.stride}")
        if self.max_iter < 1:
            raise ConfigError(f"pose prior max_iter (--max-iter) must be at least 1, got {self.max_iter}")
        if not np.isfinite(self.unmodelled_sigma) or self.unmodelled_sigma <= 0:
            raise ConfigError("pose prior unmodelled_sigma (--unmodelled-sigma) must be a positive number of "
                              f"radians, got {self.unmodelled_sigma}")
        if self.select not in ("p5", "mean"):
            raise ConfigError(f"pose prior select (--select) must be p5 or mean, got {self.select!r}")


def mirror_poses(poses: np.ndarray, joint_names: tuple[str, ...]) -> np.ndarray:
    """Left/right mirror image of ``poses (N, 21, 3)`` axis-angle for a body whose left side is
    at +x: reflection x -> -x maps a rotation vector (x, y, z) to (x, -y, -z), and left_* and
    right_* joints swap."""
    idx = {n: i for i, n in enumerate(joint_names)}
    perm = []
    for n in joint_names:
        if n.startswith("left_"):
            perm.append(idx["right_" + n[5:]])
        elif n.startswith("right_"):
            perm.append(idx["left_" + n[6:]])
        else:
            perm.append(idx[n])
    out = poses[:, perm].copy()
    out[..., 1:] *= -1.0
    return out


def load_split(root: Path, split: str) -> tuple[np.ndarray, list[dict]]:
    """``(N, 21, 3)`` body poses (float64) of the accepted ``split`` clips of the ingest folder
    ``root``, concatenated in manifest order, and their manifest entries. :class:`InputFileError`
    when the split has no accepted clip."""
    from lemo_phys.io.amass import read_amass
    from lemo_phys.mocap.ingest import read_manifest

    root = Path(root)
    clips = read_manifest(root, split)
    if not clips:
        raise InputFileError(f"no accepted {split} clips in {root}/manifest.json: ingest more mocap or check "
                         "lemo_phys/mocap/splits.yaml")
    poses = []
    for c in clips:
        # read_amass: body joints in memory whatever the file version (v2 files store AMASS's root-first (T, 165))
        poses.append(np.asarray(read_amass(root / c["file"]).poses, dtype=np.float64))
    return np.concatenate(poses).reshape(-1, 21, 3), clips


def rest_joints() -> np.ndarray:
    """``(22, 3)`` canonical joints of Anny's rest pose at default betas (metres, z-up)."""
    import torch

    from lemo_phys.body.anny_model import AnnyBody

    body = AnnyBody()
    with torch.no_grad():
        out = body(body.empty_params(1), return_vertices=False)
    return out.joints[0].double().numpy()


def select_gmm(x_train: np.ndarray, val: np.ndarray, modelled: np.ndarray, cfg: PosePriorTrainConfig):
    """Fit one GMM per ``components`` x ``reg_covar`` candidate on ``x_train (N, 21, 3)`` (the
    ``modelled`` joints) and pick the best on ``val`` by ``cfg.select``. Returns
    ``(best_key, selection, fitted)``: the key of the chosen candidate, a dict of per-candidate
    numbers (train/val log-likelihood, iterations) and the fitted GMMs by key."""
    from lemo_phys.priors.pose_prior import GMMConfig, fit_gmm

    def feat(p):
        return p[:, modelled].reshape(len(p), -1)

    selection: dict[str, dict] = {}
    fitted = {}
    for k in cfg.components:
        for reg in cfg.reg_covar:
            gmm = fit_gmm(feat(x_train), GMMConfig(n_components=k, reg_covar=reg, max_iter=cfg.max_iter, seed=cfg.seed))
            val_lls = gmm.log_likelihood(feat(val))
            val_ll = float(val_lls.mean())
            key = f"K={k} reg={reg:g}"
            selection[key] = {"K": k, "reg_covar": reg, "train_ll": gmm.history[-1], "val_ll": val_ll,
                              "val_ll_p5": float(np.percentile(val_lls, 5)), "iterations": len(gmm.history)}
            fitted[key] = gmm
            log.info("%s: train ll %.3f, val ll %.3f (%d iterations)", key, gmm.history[-1], val_ll, len(gmm.history))
    crit = _criterion(cfg)
    best = max(selection, key=lambda k: selection[k][crit])
    return best, selection, fitted


def _criterion(cfg: PosePriorTrainConfig) -> str:
    return "val_ll_p5" if cfg.select == "p5" else "val_ll"


def train_pose_prior(data: Path, out: Path, config: PosePriorTrainConfig | None = None, threads: int = 1,
                     card_only: bool = False) -> dict:
    """Train the pose prior on the ingest folder ``data`` and write ``out/pose_gmm_v1.npz`` and
    its model card ``out/pose_gmm_v1.md`` (``card_only``: only rewrite the card from the info
    stored in the npz). Torch runs on ``threads`` CPU threads (the evaluation). Returns
    ``{"prior": path, "card": path, "info": info}``."""
    import torch

    from lemo_phys.body.anny_model import ANNY_JOINT_NAMES
    from lemo_phys.priors.pose_prior import (
        FLEXION_JOINTS, BendingPriorConfig, PosePrior, flexion_axes_from_rest, save_pose_prior,
    )
    from lemo_phys.utils.atomic import write_text

    cfg = config or PosePriorTrainConfig()
    data, out = Path(data), Path(out)
    path, card_path = out / POSE_PRIOR_FILE, out / POSE_PRIOR_CARD
    if card_only:
        if not path.is_file():
            raise InputFileError(f"{path} not found: train first (without --card-only)")
        info = PosePrior.load(path).info
        write_text(card_path, model_card(info, cfg))
        return {"prior": path, "card": card_path, "info": info}
    torch.set_num_threads(threads)
    t0 = time.time()
    rng = np.random.default_rng(cfg.seed)
    train, train_clips = load_split(data, "train")
    val, val_clips = load_split(data, "val")
    test, test_clips = load_split(data, "test")
    names = ANNY_JOINT_NAMES
    std = train.std(0).max(-1)  # (21,)
    modelled = np.nonzero(std > 1e-6)[0]
    unmodelled = [names[j] for j in range(21) if j not in modelled]
    log.info("train %d frames (%d clips), val %d, test %d; unmodelled joints %s",
             len(train), len(train_clips), len(val), len(test), unmodelled)
    x_train = train[:: cfg.stride]
    if cfg.mirror:
        x_train = np.concatenate([x_train, mirror_poses(x_train, names)])
    best, selection, fitted = select_gmm(x_train, val, modelled, cfg)
    gmm = fitted[best]
    k_best, reg_best = selection[best]["K"], selection[best]["reg_covar"]

    axes, prox, dist = flexion_axes_from_rest(rest_joints())
    rest_bend = np.arccos(np.clip((prox * dist).sum(-1), -1, 1))
    splits = (("train", train_clips), ("val", val_clips), ("test", test_clips))
    minutes = {s: sum(c["duration_s"] for c in cl) / 60 for s, cl in splits}
    info = {
        "data": str(data), "body_model": "anny", "representation": "axis-angle (21 joints, world-aligned rest axes)",
        "splits": {s: {"clips": len(cl), "minutes": round(minutes[s], 2)} for s, cl in splits},
        "train_frames_used": int(len(x_train)), "stride": cfg.stride, "mirror": cfg.mirror,
        "components": k_best, "reg_covar": reg_best, "selection_criterion": _criterion(cfg), "seed": cfg.seed,
        "selection": selection, "modelled_joints": [names[j] for j in modelled], "unmodelled_joints": unmodelled,
    }
    out.mkdir(parents=True, exist_ok=True)
    path = save_pose_prior(path, gmm, names, modelled, cfg.unmodelled_sigma, axes, info, prox, dist)

    # ---- evaluation on the shipped file (test split held out throughout)
    prior = PosePrior.load(path)
    test_lls = prior.log_likelihood(test)
    test_ll = float(test_lls.mean())
    val_ll = float(prior.log_likelihood(val).mean())
    with torch.no_grad():
        t_test = torch.as_tensor(test)
        e_test = prior.energy(t_test).numpy()
        rand = torch.as_tensor(rng.uniform(-np.pi / 2, np.pi / 2, size=test.shape))
        rand[:, prior.unmodelled] = 0.0
        e_rand = prior.energy(rand).numpy()
        pert = t_test + torch.as_tensor(rng.normal(0, 0.2, size=test.shape))
        pert[:, prior.unmodelled] = 0.0
        e_pert = prior.energy(pert).numpy()
        phi_train = prior.flexion_angles(torch.as_tensor(train)).numpy()
        bend = prior.bending_prior(t_test, BendingPriorConfig("hinge")).numpy()
    flex = {
        n: {"median_rad": float(np.median(phi_train[:, i])), "p05_rad": float(np.percentile(phi_train[:, i], 5)),
            "frac_below_0": float((phi_train[:, i] < 0).mean()),
            "frac_below_-0.1": float((phi_train[:, i] < -0.1).mean()), "axis": [round(float(a), 4) for a in axes[i]],
            "rest_bend_rad": round(float(rest_bend[i]), 4)}
        for i, n in enumerate(FLEXION_JOINTS)
    }
    ev = {
        "val_ll": val_ll, "test_ll": test_ll, "test_ll_p5": float(np.percentile(test_lls, 5)),
        "E_test_median": float(np.median(e_test)), "E_perturbed_0.2rad_median": float(np.median(e_pert)),
        "E_random_median": float(np.median(e_rand)),
        "frac_test_below_perturbed": float((e_test < e_pert).mean()),
        "frac_test_below_random_median": float((e_test < np.median(e_rand)).mean()),
        "bending_hinge_test_mean": float(bend.mean()), "flexion_train": flex,
        "wall_s": round(time.time() - t0, 1),
    }
    log.info("evaluation: %s", json.dumps(ev))
    info["evaluation"] = ev
    # rewrite with the evaluation in the info (same GMM)
    save_pose_prior(path, gmm, names, modelled, cfg.unmodelled_sigma, axes, info, prox, dist)
    write_text(card_path, model_card(info, cfg))
    log.info("wrote %s (%.0f kB) in %.1f s", path, path.stat().st_size / 1024, time.time() - t0)
    return {"prior": path, "card": card_path, "info": info}


def _csv(values) -> str:
    return ",".join(f"{v:g}" for v in values)


def model_card(info: dict, cfg: PosePriorTrainConfig) -> str:
    """The model card ``pose_gmm_v1.md`` (markdown) from the prior's ``info`` and the settings."""
    ev = info["evaluation"]
    sp = info["splits"]
    lines = [
        "# Pose prior v1 (Gaussian mixture over Anny body-joint rotations)",
        "",
        "File: `pose_gmm_v1.npz` (format in `lemo_phys/priors/pose_prior.py`). Loaded by",
        "`lemo_phys.priors.pose_prior.PosePrior.load()`; `energy(body_pose (T, 21, 3))` is E_prior's pose term,",
        "`bending_prior(...)` the elbow/knee angle prior, `shape_prior(betas)` the phenotype prior.",
        "",
        "## Data",
        f"- ingested clips `{info['data']}` (`lemo-phys ingest`: CMU, ReActIdle and DeepMimic mocap fitted to the",
        "  Anny body at 30 fps; split by subject from `lemo_phys/mocap/splits.yaml`).",
        f"- train: {sp['train']['clips']} clips, {sp['train']['minutes']:.1f} min ({sp['train']['minutes'] / 60:.2f} h); "
        f"val (model selection): {sp['val']['clips']} clips, {sp['val']['minutes']:.1f} min; "
        f"test (numbers below only): {sp['test']['clips']} clips, {sp['test']['minutes']:.1f} min.",
        f"- every {info['stride']}th train frame{', plus its left/right mirror image' if info['mirror'] else ''}: "
        f"{info['train_frames_used']} samples.",
        "- representation: axis-angle (radians) of the 21 body joints (SMPL order), world-aligned rest axes,",
        f"  z-up, rest facing -y, left at +x. Modelled: {len(info['modelled_joints'])} joints "
        f"({3 * len(info['modelled_joints'])}-D); not modelled (constant in the data): "
        f"{', '.join(info['unmodelled_joints']) or 'none'} -> isotropic Gaussian, sigma {cfg.unmodelled_sigma} rad.",
        "- NOT AMASS and not VPoser: about 40 minutes of mocap, so the prior is much narrower than",
        "  PROX's (SMPLify's 8-component GMM on CMU); poses far from walking/idle/DeepMimic skills are rare in it.",
        "",
        "## Model",
        f"- full-covariance GMM, K = {info['components']}, reg_covar {info['reg_covar']:g} rad^2, EM in numpy (k-means++ init,",
        f"  seed {info['seed']}); K and reg_covar chosen on val by `{info.get('selection_criterion', 'val_ll')}`"
        " (val_ll_p5 = 5th percentile of the per-frame log-likelihood: a prior",
        "  that does not punish unusual-but-real poses; the mean favours tighter priors with a heavy tail).",
        "- energy = min_k [0.5 Mahalanobis_k - log w_k + 0.5 log det Sigma_k] - min_k(-log w_k + 0.5 log det Sigma_k)",
        "  (PROX MaxMixturePrior form, shifted to be >= 0).",
        "",
        "| K | reg_covar | train mean ll (nats) | val mean ll | val 5th-percentile ll | EM iterations |",
        "|---|---|---|---|---|---|",
    ]
    for s in info["selection"].values():
        lines.append(f"| {s['K']} | {s['reg_covar']:g} | {s['train_ll']:.2f} | {s['val_ll']:.2f} | "
                     f"{s.get('val_ll_p5', float('nan')):.2f} | {s['iterations']} |")
    lines += [
        "",
        "## Evaluation",
        f"- held-out log-likelihood (mixture density, nats per frame): val mean {ev['val_ll']:.2f}; test mean {ev['test_ll']:.2f},"
        f" 5th percentile {ev.get('test_ll_p5', float('nan')):.2f}.",
        f"- energy, test poses: median {ev['E_test_median']:.1f}; same poses + N(0, 0.2 rad) per coordinate: "
        f"median {ev['E_perturbed_0.2rad_median']:.1f} (test lower in {100 * ev['frac_test_below_perturbed']:.1f} % of frames);",
        f"  uniform random poses in [-pi/2, pi/2]: median {ev['E_random_median']:.1f} "
        f"({100 * ev['frac_test_below_random_median']:.1f} % of test frames below it).",
        "- bending prior sign check on the train poses (phi = signed angle between the proximal and distal",
        "  segments in the flexion plane; > 0 = flexed, < 0 = hyper-extended):",
        "",
        "| joint | axis (world-aligned rest) | rest bend (rad) | median phi (rad) | 5th percentile | phi < 0 | phi < -0.1 |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, f in ev["flexion_train"].items():
        lines.append(f"| {n} | {f['axis']} | {f['rest_bend_rad']:.3f} | {f['median_rad']:.3f} | {f['p05_rad']:.3f} | "
                     f"{100 * f['frac_below_0']:.1f} % | {100 * f['frac_below_-0.1']:.1f} % |")
    lines += [
        "",
        f"- hinge bending energy on test poses: mean {ev['bending_hinge_test_mean']:.4f}.",
        f"- training + evaluation wall time: {ev['wall_s']} s (1 CPU thread).",
        "",
        "## Reproduce",
        "```",
        f"lemo-phys train-priors --model pose --data {info['data']} --out priors/ --components {_csv(cfg.components)} "
        f"--stride {cfg.stride} --reg-covar {_csv(cfg.reg_covar)} --select {cfg.select} --seed {cfg.seed}",
        "```",
        "`tests/test_pose_prior.py` checks that held-out real poses have lower energy than perturbed and random ones.",
        "",
        "## Notes and caveats",
        "- The prior is tight (about 40 minutes of mocap): real held-out poses have energies of tens (median",
        "  above), 0.2 rad of noise per coordinate already costs hundreds to thousands. Start the fit weight low",
        "  (PROX's pose-prior weights are for SMPLify's broader GMM) and tune it on the suite.",
        "- Hyper-extended knees in the train data come almost only from the ReActIdle clips (idle standing,",
        "  knees locked by up to ~0.25 rad in the ingested fits: 10-14 % of their frames below -0.1 rad);",
        "  CMU and DeepMimic clips stay above -0.1 rad in >99.7 % of frames. The bending prior's flexion",
        "  angle matches the geometric hip-knee-ankle / shoulder-elbow-wrist angle to about a degree (Anny",
        "  rotates bones about reference orientations that differ slightly from the rest segment geometry).",
        "- Val is small and nearly CMU-only (13 clips, one ReActIdle); the test log-likelihood is lower because",
        "  the test subjects (including ReActIdle idling) move differently. Measured once, not used for selection:",
        "  K=6 with reg_covar 1e-3 has about the same test mean (84.4 vs 85.2 nats) but a far lighter tail",
        "  (test 5th percentile 42.3 vs -10.8), i.e. it punishes unusual held-out poses much less. If the fit",
        "  fights the prior, retrain with `--reg-covar 1e-3` (a broader prior).",
        "- Max-mixture energy: every component mean is a local minimum with energy c_k - min c (the",
        "  component's -log w + 0.5 log det Sigma, shifted); the tightest components (idle standing is a large,",
        "  tight cluster) sit at 0 and broad ones higher, so gradient descent from a random pose stops at the",
        "  nearest component, not the global minimum (`tests/test_pose_prior.py`). Measured on the train split:",
        "  ReActIdle frames fall 76 % / 23 % into the two lowest components (c = 11.5 and 0), CMU frames into",
        "  components with c = 39.8 (53 %) and 63.6 (38 %), so the default energy prefers standing poses by",
        "  ~30-60 nats. `energy(body_pose, constants=False)` drops c_k (pure Mahalanobis distance to the nearest",
        "  component) if that bias hurts the fit of walking or sitting.",
        "- Toe joints (`left_foot`, `right_foot`) never move in the ingested data, so their term is a",
        "  fixed isotropic Gaussian, not learned.",
        "",
    ]
    return "\n".join(lines)


__all__ = [
    "POSE_PRIOR_CARD", "POSE_PRIOR_FILE", "PosePriorTrainConfig", "load_split", "mirror_poses", "model_card",
    "rest_joints", "select_gmm", "train_pose_prior",
]
