"""Learned pose prior, bending prior and shape prior for the body model (E_prior of LEMO/PROX).

Anny has no VPoser, so lemo-phys learns a Gaussian mixture over the body-pose axis-angle
vectors of the ingested mocap (``lemo-phys ingest``; train split), the same family of prior
as SMPLify's / PROX's ``MaxMixturePrior``.

Representation
--------------
``body_pose (T, 21, 3)`` axis-angle, radians, in the body model's ``joint_names`` order
(SMPL's 21 body joints; see :mod:`lemo_phys.body.anny_model`), each relative to its parent in
world-aligned axes of the rest pose (z-up; Anny's rest faces -y with its left side at +x).
No quaternions are used here (if any are converted elsewhere, lemo-phys' order is **wxyz**).

The mixture covers the *modelled* joints stored in the prior file (all joints whose rotation
varies in the training data: for Anny the two toe joints ``left_foot``/``right_foot`` are
always at rest in the ingested clips and are left out). Unmodelled joints get an isotropic
Gaussian ``0.5 * |theta|^2 / sigma^2`` with ``sigma = unmodelled_sigma`` (stored in the file).

Energies (all per frame, ``(T,)``, differentiable torch)
--------------------------------------------------------
* :meth:`PosePrior.energy`: ``min_k [0.5 (x - mu_k)^T Sigma_k^-1 (x - mu_k) + c_k] - min_k c_k``
  with ``c_k = -log w_k + 0.5 log det Sigma_k`` (the negative log of the best component's
  weighted density up to a constant), plus the unmodelled-joint term. The constant makes the
  energy >= 0, and 0 at the mean of the component with the largest weighted peak density.
* :meth:`PosePrior.bending_prior`: penalises elbows and knees bent the wrong way
  (hyper-extension). ``phi_j`` is the joint's signed bend angle: with ``p_j``, ``d_j`` the
  rest directions of the proximal and distal segments and ``a_j`` the flexion axis (the normal
  of their plane; all stored in the prior file, :func:`flexion_axes_from_rest`),
  ``phi_j = atan2(<p_j x R(theta_j) d_j, a_j>, <p_j, R(theta_j) d_j>)`` -- the angle between
  the segments in the flexion plane, defined for any rotation (a twist about the distal segment
  leaves it unchanged; it matches the angle between the posed joint positions to about a
  degree, as Anny rotates bones about reference orientations slightly off the rest segments;
  Anny's rest A-pose has bent elbows, ~0.73 rad, and slightly bent knees, ~0.15 rad). ``phi > 0`` is flexion,
  ``phi < 0`` hyper-extension. Form ``"exp"`` (PROX/SMPLify's angle prior): ``sum_j exp(-phi_j)^2``;
  form ``"hinge"``: ``sum_j relu(-phi_j - margin)^2``.
* :func:`shape_prior`: ``sum_s ((beta_s - beta0_s) / scale)^2 + w_box * sum_s
  (relu(-beta_s) + relu(beta_s - 1))^2`` for Anny's six phenotype values (default 0.5, valid
  range [0, 1]).

File format (``priors/pose_gmm_v1.npz``)
----------------------------------------
``weights (K,)``, ``means (K, D)``, ``covariances (K, D, D)``, ``precision_chol (K, D, D)``
(lower-triangular ``L`` with ``L L^T = Sigma^-1``), ``log_det_cov (K,)``, ``joint_names (J,)``,
``modelled_joints (D/3,)`` int indices into ``joint_names``, ``unmodelled_sigma ()`` radians,
``flexion_joints (4,)`` int, ``flexion_axes``, ``flexion_proximal``, ``flexion_distal``
``(4, 3)`` unit vectors, ``body_model ()`` str,
``representation ()`` = ``"axis-angle"``, ``conventions ()`` JSON string, ``info ()`` JSON
string (data, split, clip count, held-out log-likelihood). Written by
:func:`lemo_phys.priors.train_pose.train_pose_prior` (``lemo-phys train-priors --model pose``).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import scipy.linalg
import torch

from lemo_phys.errors import ConfigError, InputFileError, MissingModelFilesError
from lemo_phys.paths import PRIORS_DIR

log = logging.getLogger(__name__)

DEFAULT_POSE_PRIOR = PRIORS_DIR / "pose_gmm_v1.npz"
TRAIN_HINT = (
    "train it with `lemo-phys train-priors --model pose --data INGEST_DIR --out priors/` "
    "(INGEST_DIR from `lemo-phys ingest`), or pass path= to an existing pose_gmm_v1.npz"
)
#: the joints whose hyper-extension the bending prior penalises
FLEXION_JOINTS: tuple[str, ...] = ("left_elbow", "right_elbow", "left_knee", "right_knee")


# --------------------------------------------------------------------------- EM (numpy)
@dataclass
class GMMConfig:
    """Settings of the full-covariance Gaussian-mixture EM (:func:`fit_gmm`).

    Attributes:
        n_components: number of mixture components K.
        reg_covar: added to every covariance diagonal (rad^2) so no component collapses.
        max_iter: EM iterations at most.
        tol: stop when the mean per-sample log-likelihood (nats) changes by less than this.
        kmeans_iter: Lloyd iterations after k-means++ seeding, to initialise the means.
        seed: RNG seed of the initialisation.
    """

    n_components: int = 12
    reg_covar: float = 1e-4
    max_iter: int = 300
    tol: float = 1e-3
    kmeans_iter: int = 20
    seed: int = 0


@dataclass
class GMM:
    """A fitted Gaussian mixture: ``weights (K,)``, ``means (K, D)``, ``covariances (K, D, D)``."""

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    history: list[float] = field(default_factory=list)  # mean log-likelihood per EM iteration

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    def precision_chol(self) -> np.ndarray:
        """``(K, D, D)`` lower-triangular ``L`` with ``L @ L.T = inv(Sigma)``."""
        precisions = np.stack([np.linalg.inv(c) for c in self.covariances])
        precisions = 0.5 * (precisions + precisions.transpose(0, 2, 1))
        return np.stack([np.linalg.cholesky(p) for p in precisions])

    def log_det_cov(self) -> np.ndarray:
        return np.array([np.linalg.slogdet(c)[1] for c in self.covariances])

    def component_log_prob(self, x: np.ndarray) -> np.ndarray:
        """``(N, K)`` ``log w_k + log N(x | mu_k, Sigma_k)`` for samples ``x (N, D)``."""
        return _component_log_prob(x, self.weights, self.means, self.covariances)

    def log_likelihood(self, x: np.ndarray) -> np.ndarray:
        """``(N,)`` mixture log-density (nats) of samples ``x (N, D)``."""
        return _logsumexp(self.component_log_prob(x), axis=1)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True))).squeeze(axis)


def _component_log_prob(x: np.ndarray, weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    n, d = x.shape
    out = np.empty((n, len(weights)))
    eye = np.eye(d)
    for k in range(len(weights)):
        c = np.linalg.cholesky(covs[k])  # Sigma = C C^T
        inv_c = scipy.linalg.solve_triangular(c, eye, lower=True)  # C^-1, (D, D)
        z = (x - means[k].astype(x.dtype)) @ inv_c.T.astype(x.dtype)  # (N, D) whitened; one GEMM
        maha = np.einsum("nd,nd->n", z, z).astype(np.float64)
        log_det = 2.0 * np.sum(np.log(np.diag(c)))
        out[:, k] = math.log(weights[k]) - 0.5 * (d * math.log(2 * math.pi) + log_det + maha)
    return out


def _kmeans_init(x: np.ndarray, k: int, iters: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding followed by ``iters`` Lloyd iterations: ``(k, D)`` centres."""
    n = len(x)
    centres = [x[rng.integers(n)]]
    d2 = np.sum((x - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        idx = rng.choice(n, p=d2 / d2.sum())
        centres.append(x[idx])
        d2 = np.minimum(d2, np.sum((x - x[idx]) ** 2, axis=1))
    c = np.stack(centres)
    for _ in range(iters):
        dist = (x**2).sum(1)[:, None] - 2 * x @ c.T + (c**2).sum(1)[None]
        lab = np.argmin(dist, axis=1)
        for j in range(k):
            members = x[lab == j]
            if len(members):
                c[j] = members.mean(0)
    return c


def fit_gmm(x: np.ndarray, config: GMMConfig | None = None) -> GMM:
    """Fit a full-covariance Gaussian mixture to ``x (N, D)`` by EM (seeded, deterministic).

    Initialisation: k-means++ + Lloyd means, responsibilities from the hard assignment. Each
    M-step adds ``reg_covar`` to the covariance diagonals. Raises :class:`ValueError` if there
    are fewer samples than components or non-finite samples.
    """
    cfg = config or GMMConfig()
    x = np.asarray(x, dtype=np.float64)
    x32 = x.astype(np.float32)  # the per-component GEMMs run in float32 (2x faster); sums in float64
    if x.ndim != 2 or len(x) < max(cfg.n_components, 2) or not np.isfinite(x).all():
        raise ValueError(
            f"fit_gmm needs finite samples (N, D) with N >= {cfg.n_components}; got shape {x.shape}"
        )
    n, d = x.shape
    k = cfg.n_components
    rng = np.random.default_rng(cfg.seed)
    centres = _kmeans_init(x, k, cfg.kmeans_iter, rng)
    dist = (x**2).sum(1)[:, None] - 2 * x @ centres.T + (centres**2).sum(1)[None]
    resp = np.zeros((n, k))
    resp[np.arange(n), np.argmin(dist, axis=1)] = 1.0
    eye = np.eye(d)
    history: list[float] = []
    weights = means = covs = None
    for it in range(cfg.max_iter):
        # M-step
        nk = resp.sum(0) + 10 * np.finfo(float).eps
        weights = nk / n
        means = (resp.T @ x) / nk[:, None]
        covs = np.empty((k, d, d))
        for j in range(k):
            diff = (x32 - means[j].astype(np.float32)) * np.sqrt(resp[:, j, None]).astype(np.float32)
            covs[j] = (diff.T @ diff).astype(np.float64) / nk[j] + cfg.reg_covar * eye
        # E-step
        logp = _component_log_prob(x32, weights, means, covs)
        ll = _logsumexp(logp, axis=1)
        resp = np.exp(logp - ll[:, None])
        history.append(float(ll.mean()))
        if it > 0 and abs(history[-1] - history[-2]) < cfg.tol:
            break
    log.info("GMM K=%d D=%d: %d EM iterations, mean log-likelihood %.4f", k, d, len(history), history[-1])
    return GMM(weights=weights, means=means, covariances=covs, history=history)


# --------------------------------------------------------------------------- flexion axes
def flexion_axes_from_rest(joints_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flexion geometry of :data:`FLEXION_JOINTS` from rest joint positions.

    Args:
        joints_rest: ``(22, 3)`` metres, canonical joints
            (:data:`lemo_phys.body.model.CANONICAL_JOINTS`) of the rest pose, z-up, facing -y.

    Returns:
        ``axes (4, 3)``: unit flexion axes, ``normalize(prox x dist)`` with ``prox`` the
        proximal segment (shoulder->elbow, hip->knee) and ``dist`` the distal one
        (elbow->wrist, knee->ankle): rotating the distal segment about it increases the bend.
        ``prox (4, 3)`` and ``dist (4, 3)``: the unit segment directions at rest. For a limb
        straight within 1e-3 rad at rest the axis falls back to ``normalize(dist x back)``,
        ``back = +y`` for knees (the shank swings backwards), ``-y`` for elbows.
        Anny's rest pose has bent elbows (~0.73 rad) and slightly bent knees (~0.15 rad).
    """
    from lemo_phys.body.model import CANONICAL_JOINTS

    j = {n: np.asarray(joints_rest[i], dtype=np.float64) for i, n in enumerate(CANONICAL_JOINTS)}
    chains = [(f"{s}_shoulder", f"{s}_elbow", f"{s}_wrist", -1.0) for s in ("left", "right")]
    chains += [(f"{s}_hip", f"{s}_knee", f"{s}_ankle", 1.0) for s in ("left", "right")]
    axes, proxs, dists = [], [], []
    for a, b, c, back_y in chains:
        prox, dist = j[b] - j[a], j[c] - j[b]
        prox, dist = prox / np.linalg.norm(prox), dist / np.linalg.norm(dist)
        n = np.cross(prox, dist)
        if np.linalg.norm(n) < 1e-3:
            n = np.cross(dist, np.array([0.0, back_y, 0.0]))
        axes.append(n / np.linalg.norm(n))
        proxs.append(prox)
        dists.append(dist)
    return np.stack(axes), np.stack(proxs), np.stack(dists)


# --------------------------------------------------------------------------- shape prior
@dataclass
class ShapePriorConfig:
    """Shape prior for Anny's phenotype betas (gender, age, muscle, weight, height, proportions).

    Attributes:
        default: the default value of every beta (Anny's average body is 0.5).
        scale: distance from the default that costs 1 (unitless, betas live in [0, 1]).
        box_weight: weight of the squared violation of the valid range [0, 1].
    """

    default: float = 0.5
    scale: float = 0.5
    box_weight: float = 100.0


def shape_prior(betas: torch.Tensor, config: ShapePriorConfig | None = None) -> torch.Tensor:
    """``(B,)`` shape energy of ``betas (B, S)`` (or ``(S,)`` -> ``(1,)``), differentiable.

    ``sum_s ((beta_s - default) / scale)^2 + box_weight * sum_s (relu(-beta_s) + relu(beta_s - 1))^2``.
    """
    cfg = config or ShapePriorConfig()
    if not torch.is_tensor(betas):
        betas = torch.as_tensor(betas, dtype=torch.float32)
    b = betas[None] if betas.ndim == 1 else betas
    if b.ndim != 2:
        raise ValueError(f"betas must have shape (B, S) or (S,), got {tuple(betas.shape)}")
    dist = (((b - cfg.default) / cfg.scale) ** 2).sum(-1)
    box = (torch.relu(-b) + torch.relu(b - 1.0)) ** 2
    return dist + cfg.box_weight * box.sum(-1)


# --------------------------------------------------------------------------- the prior
@dataclass
class BendingPriorConfig:
    """Bending (angle) prior settings.

    Attributes:
        form: ``"exp"`` = PROX/SMPLify's ``exp(-phi)^2`` (always > 0, gently pushes towards
            flexion); ``"hinge"`` = ``relu(-phi)^2`` (zero unless hyper-extended).
        margin: radians of hyper-extension tolerated by the hinge before it costs anything.
    """

    form: str = "exp"
    margin: float = 0.0


class PosePrior(torch.nn.Module):
    """Gaussian-mixture pose prior + bending prior (see the module docstring).

    Build with :meth:`load`. Buffers follow the input's dtype and device on every call.
    """

    def __init__(
        self,
        weights: np.ndarray,
        means: np.ndarray,
        precision_chol: np.ndarray,
        log_det_cov: np.ndarray,
        joint_names: Sequence[str],
        modelled_joints: np.ndarray,
        unmodelled_sigma: float,
        flexion_joints: np.ndarray,
        flexion_axes: np.ndarray,
        flexion_proximal: np.ndarray,
        flexion_distal: np.ndarray,
        info: dict | None = None,
        body_model: str = "anny",
    ) -> None:
        super().__init__()
        #: the body model whose ``body_pose`` convention the prior was learned in (Anny's rest is
        #: an A-pose: a prior learned on it does not fit SMPL-X's T-pose axis-angles)
        self.body_model = str(body_model)
        self.joint_names = tuple(str(n) for n in joint_names)
        self.num_joints = len(self.joint_names)
        self.info = info or {}
        self.unmodelled_sigma = float(unmodelled_sigma)
        modelled = np.asarray(modelled_joints, dtype=np.int64)
        unmodelled = np.setdiff1d(np.arange(self.num_joints), modelled)
        if means.shape[1] != 3 * len(modelled):
            raise InputFileError(f"pose prior file inconsistent: means {means.shape} for {len(modelled)} modelled joints")
        consts = -np.log(weights) + 0.5 * log_det_cov
        consts = consts - consts.min()
        f64 = torch.float64
        self.register_buffer("means", torch.as_tensor(means, dtype=f64))
        self.register_buffer("precision_chol", torch.as_tensor(precision_chol, dtype=f64))
        self.register_buffer("consts", torch.as_tensor(consts, dtype=f64))
        self.register_buffer("weights", torch.as_tensor(weights, dtype=f64))
        self.register_buffer("log_det_cov", torch.as_tensor(log_det_cov, dtype=f64))
        self.register_buffer("modelled", torch.as_tensor(modelled))
        self.register_buffer("unmodelled", torch.as_tensor(unmodelled, dtype=torch.long))
        self.register_buffer("flexion_joints", torch.as_tensor(np.asarray(flexion_joints, dtype=np.int64)))
        self.register_buffer("flexion_axes", torch.as_tensor(flexion_axes, dtype=f64))
        self.register_buffer("flexion_proximal", torch.as_tensor(flexion_proximal, dtype=f64))
        self.register_buffer("flexion_distal", torch.as_tensor(flexion_distal, dtype=f64))

    @property
    def n_components(self) -> int:
        return int(self.means.shape[0])

    # ---------------------------------------------------------------- loading
    @classmethod
    def load(cls, path: str | Path | None = None) -> "PosePrior":
        """Load ``priors/pose_gmm_v1.npz`` (or ``path``); :class:`MissingModelFilesError` if absent."""
        path = Path(path) if path is not None else DEFAULT_POSE_PRIOR
        if not path.is_file():
            raise MissingModelFilesError(f"pose prior not found at {path}: {TRAIN_HINT}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zip/format errors
            raise InputFileError(f"{path} is not a readable pose-prior npz ({exc}): {TRAIN_HINT}") from exc
        need = ("weights", "means", "precision_chol", "log_det_cov", "joint_names", "modelled_joints",
                "unmodelled_sigma", "flexion_joints", "flexion_axes", "flexion_proximal", "flexion_distal")
        missing = [k for k in need if k not in data]
        if missing:
            raise InputFileError(f"{path} lacks {missing}; it is not a pose_gmm file: {TRAIN_HINT}")
        info = json.loads(str(data["info"])) if "info" in data else {}
        return cls(
            data["weights"], data["means"], data["precision_chol"], data["log_det_cov"],
            [str(n) for n in data["joint_names"]], data["modelled_joints"], float(data["unmodelled_sigma"]),
            data["flexion_joints"], data["flexion_axes"], data["flexion_proximal"], data["flexion_distal"], info,
            str(data["body_model"]) if "body_model" in data else "anny",
        )

    # ---------------------------------------------------------------- energies
    def _check(self, body_pose: torch.Tensor) -> torch.Tensor:
        if not torch.is_tensor(body_pose):
            body_pose = torch.as_tensor(np.asarray(body_pose), dtype=torch.float64)
        J = self.num_joints
        if body_pose.ndim == 2 and body_pose.shape[1] == 3 * J:
            body_pose = body_pose.reshape(-1, J, 3)
        if body_pose.ndim != 3 or tuple(body_pose.shape[1:]) != (J, 3):
            raise ValueError(
                f"body_pose must be (T, {J}, 3) or (T, {3 * J}) axis-angle radians "
                f"({', '.join(self.joint_names[:3])}, ...), got {tuple(body_pose.shape)}"
            )
        return body_pose

    def component_energies(self, body_pose: torch.Tensor, constants: bool = True) -> torch.Tensor:
        """``(T, K)`` ``0.5 * Mahalanobis_k + c_k - min c`` of the modelled joints
        (``0.5 * Mahalanobis_k`` alone with ``constants=False``)."""
        body_pose = self._check(body_pose)
        dt, dev = body_pose.dtype, body_pose.device
        x = body_pose[:, self.modelled.to(dev)].reshape(body_pose.shape[0], -1)  # (T, D)
        diff = x[:, None, :] - self.means.to(dtype=dt, device=dev)[None]  # (T, K, D)
        z = torch.einsum("tkd,kde->tke", diff, self.precision_chol.to(dtype=dt, device=dev))
        maha = 0.5 * (z * z).sum(-1)
        return maha + self.consts.to(dtype=dt, device=dev)[None] if constants else maha

    def energy(self, body_pose: torch.Tensor, constants: bool = True) -> torch.Tensor:
        """``(T,)`` pose-prior energy (>= 0) of ``body_pose (T, 21, 3)`` axis-angle radians.

        Max-mixture (PROX's ``MaxMixturePrior``): the minimum over components of
        ``0.5 * Mahalanobis + c_k``, plus ``0.5 * |theta|^2 / unmodelled_sigma^2`` summed over the
        joints the mixture does not model. Differentiable in ``body_pose``.

        ``constants=False`` drops ``c_k`` (weight and log-determinant): every component's mean
        then costs 0. With the shipped prior the constants range over 0-64 nats and the lowest
        belong to the tight idle-standing components, so the default form pulls towards standing
        poses more than towards (broader) walking ones; ``False`` is the pure distance to the
        nearest component.
        """
        body_pose = self._check(body_pose)
        e = self.component_energies(body_pose, constants).min(dim=1).values
        if len(self.unmodelled):
            rest = body_pose[:, self.unmodelled.to(body_pose.device)]
            e = e + 0.5 * (rest**2).sum((-1, -2)) / self.unmodelled_sigma**2
        return e

    def flexion_angles(self, body_pose: torch.Tensor) -> torch.Tensor:
        """``(T, 4)`` radians: signed bend angle of each of :data:`FLEXION_JOINTS`
        (> 0 = flexed, < 0 = bent the wrong way; see the module docstring)."""
        from lemo_phys.body.rotations import axis_angle_to_matrix

        body_pose = self._check(body_pose)
        dt, dev = body_pose.dtype, body_pose.device
        R = axis_angle_to_matrix(body_pose[:, self.flexion_joints.to(dev)])  # (T, 4, 3, 3)
        p = self.flexion_proximal.to(dtype=dt, device=dev)[None].expand(R.shape[0], -1, -1)
        d = torch.einsum("tjab,jb->tja", R, self.flexion_distal.to(dtype=dt, device=dev))
        a = self.flexion_axes.to(dtype=dt, device=dev)[None]
        sin = (torch.cross(p, d, dim=-1) * a).sum(-1)
        cos = (p * d).sum(-1)
        return torch.atan2(sin, cos)

    def bending_prior(self, body_pose: torch.Tensor, config: BendingPriorConfig | None = None) -> torch.Tensor:
        """``(T,)`` elbow/knee bending energy of ``body_pose (T, 21, 3)`` (see the module docstring)."""
        cfg = config or BendingPriorConfig()
        phi = self.flexion_angles(body_pose)
        if cfg.form == "exp":
            return torch.exp(-phi).pow(2).sum(-1)
        if cfg.form == "hinge":
            return torch.relu(-phi - cfg.margin).pow(2).sum(-1)
        raise ConfigError(f"unknown bending prior form {cfg.form!r}: use 'exp' or 'hinge'")

    def shape_prior(self, betas: torch.Tensor, config: ShapePriorConfig | None = None) -> torch.Tensor:
        """``(B,)`` shape energy of Anny betas (see :func:`shape_prior`)."""
        return shape_prior(betas, config)

    # ---------------------------------------------------------------- evaluation
    def log_likelihood(self, body_pose: np.ndarray | torch.Tensor) -> np.ndarray:
        """``(T,)`` mixture log-density (nats) of the modelled joints of ``body_pose``
        (the full sum over components, not the max; for model cards and tests)."""
        body_pose = self._check(torch.as_tensor(np.asarray(body_pose.detach() if torch.is_tensor(body_pose) else body_pose), dtype=torch.float64))
        with torch.no_grad():
            comp = self.component_energies(body_pose)  # 0.5 maha + c_k - min c
            d = self.means.shape[1]
            consts_abs = -torch.log(self.weights) + 0.5 * self.log_det_cov
            shift = consts_abs.min()
            logp = -(comp + shift) - 0.5 * d * math.log(2 * math.pi)
            return torch.logsumexp(logp, dim=1).numpy()


def save_pose_prior(
    path: str | Path,
    gmm: GMM,
    joint_names: Sequence[str],
    modelled_joints: np.ndarray,
    unmodelled_sigma: float,
    flexion_axes: np.ndarray,
    info: dict,
    flexion_proximal: np.ndarray,
    flexion_distal: np.ndarray,
    body_model: str = "anny",
) -> Path:
    """Write a pose-prior npz (format in the module docstring) atomically; float32 arrays."""
    from lemo_phys.utils.atomic import write_npz

    names = list(joint_names)
    arrays = {
        "weights": gmm.weights.astype(np.float64),
        "means": gmm.means.astype(np.float32),
        "covariances": gmm.covariances.astype(np.float32),
        "precision_chol": gmm.precision_chol().astype(np.float32),
        "log_det_cov": gmm.log_det_cov().astype(np.float64),
        "joint_names": np.array(names),
        "modelled_joints": np.asarray(modelled_joints, dtype=np.int64),
        "unmodelled_sigma": np.float64(unmodelled_sigma),
        "flexion_joints": np.array([names.index(n) for n in FLEXION_JOINTS], dtype=np.int64),
        "flexion_axes": np.asarray(flexion_axes, dtype=np.float64),
        "flexion_proximal": np.asarray(flexion_proximal, dtype=np.float64),
        "flexion_distal": np.asarray(flexion_distal, dtype=np.float64),
        "body_model": np.array(body_model),
        "representation": np.array("axis-angle"),
        "conventions": np.array(json.dumps({"up": "z", "units": "radians", "rotation": "axis-angle",
                                            "quaternion_order": "wxyz", "rest_facing": "-y", "left": "+x"})),
        "info": np.array(json.dumps(info)),
    }
    return write_npz(path, arrays)


__all__ = [
    "FLEXION_JOINTS", "GMM", "GMMConfig", "fit_gmm", "flexion_axes_from_rest", "ShapePriorConfig",
    "shape_prior", "BendingPriorConfig", "PosePrior", "save_pose_prior", "DEFAULT_POSE_PRIOR",
]
