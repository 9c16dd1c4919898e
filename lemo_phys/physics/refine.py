"""Physics-aware refinement of a fitted body motion (torch, Adam over all frames at once).

:func:`refine_motion` adjusts the body parameters (root translation, root orientation,
joint rotations; shape fixed) of every frame to reduce what the MuJoCo checks
(:mod:`lemo_phys.physics.checks`) flag, while staying close to the input motion:

=====================  ==========================================================  =========
term                   definition (means over frames unless stated)                scale
=====================  ==========================================================  =========
``joints``             mean squared joint displacement from the input motion        1 cm
``pose``               mean squared change of the axis-angle parameters             1 rad
``penetration``        per frame, sum over body vertices of ``s^2 (1 - exp(-(p/s)^2))``  5 mm
                       with ``p = relu(-d)``, ``d`` the signed distance to the scene
                       (SDF) and the floor, ``s = penetration_saturation`` (4 cm)
``contact``            enforced foot contacts (heel/toe): the lowest vertex of the  1 cm
                       contact patch must touch the surface (``d = contact_clearance``)
``slide``              claimed in consecutive frames: horizontal patch velocity     5 cm/s
``accel``              joint accelerations (second differences; removes jitter)    10 m/s^2
``flight``             frames with no claimed contact: the centre-of-mass proxy     g
                       must fall freely (``a_z = -g``), else a ghost force holds it
``balance``            quasi-static frames (input COM acceleration < 1 m/s^2) with  2 cm
                       a claimed contact: COM proxy (xy) outside the support
                       polygon of the claimed patches
``smooth``             LEMO's learned ``E_smooth`` of the 81 markers               0.1
                       (:class:`lemo_phys.priors.smoothness.SmoothnessPrior`)
``keypoints``          optional user term ``keypoint_loss(BodyOutput)``             as given
``infilled``           optional: joints towards an infilled motion's joints         1 cm
``pose_anchor``        optional (``w_pose_anchor`` > 0): squared change of the     0.05 rad
                       upper body's axis-angle (``pose_anchor_joints``) from the
                       input's, summed over those joints
=====================  ==========================================================  =========

Each term is divided by the square of its scale so weights are dimensionless
(:class:`RefineConfig`). The optimised update to the start motion is per frame or, with
``update_basis`` "dct" / "bspline", confined to a low-pass span (:mod:`lemo_phys.physics.refine_basis`). The signed distance ``d`` of a point is the minimum of the scene
SDF (:func:`lemo_phys.scene.sdf.cached_sdf`, trilinear, differentiable) and the height
above the floor plane ``z = floor_z`` (when set): :class:`lemo_phys.fit.scene_field.SceneField`,
the field the fit uses too. The centre-of-mass proxy is the mean
of the sampled body vertices (uniform vertex subsample, not mass-weighted).

Conventions: world z-up, metres, seconds; rotations axis-angle (no quaternions here;
the MuJoCo qpos uses wxyz).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_81
from lemo_phys.body.model import BodyModel, BodyOutput, BodyParams
from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.fit.scene_field import SceneField
from lemo_phys.io.amass import AmassMotion
from lemo_phys.physics.checks import support_distance
from lemo_phys.io.motion import motion_params

if TYPE_CHECKING:
    from lemo_phys.priors.smoothness import SmoothnessPrior
    from lemo_phys.scene import Scene
    from lemo_phys.scene.mesh import SceneMesh
    from lemo_phys.scene.sdf import SceneSDF

log = logging.getLogger(__name__)

#: further refinement terms: ``f(BodyOutput of chunk frames start:stop, start, stop) -> {name: (weight, scalar)}``
ExtraTerms = Callable[[BodyOutput, int, int], dict[str, tuple[float, torch.Tensor]]]

GRAVITY = 9.81
#: the smoothness prior needs this many frames (shorter chunks skip E_smooth)
MIN_PRIOR_FRAMES = 10
#: LEMO contact order (L heel, R heel, L toe, R toe) -> Anny contact vertex set
ANNY_PATCHES: tuple[str, ...] = ("left_heel", "right_heel", "left_toe", "right_toe")


#: the joints above the pelvis (spine, neck, head, arms): the default joints of the ``pose_anchor`` term
UPPER_BODY_JOINTS: tuple[str, ...] = ("spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "head", "left_shoulder",
                                      "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")  # fmt: skip


@dataclass(frozen=True)
class RefineConfig:
    """Weights (dimensionless, see the module table) and optimiser settings."""

    iterations: int = 80
    #: Adam learning rate (radians / metres per step scale)
    lr: float = 0.005
    w_joints: float = 1.0
    w_pose: float = 0.1
    w_penetration: float = 1.0
    w_contact: float = 2.5
    w_slide: float = 1.0
    w_flight: float = 0.2
    w_balance: float = 0.02
    w_smooth: float = 0.5
    #: E_smooth is divided by this (typical values of real motions: 0.05-0.2; static ~1e-9)
    smooth_scale: float = 0.1
    #: joint acceleration (removes per-frame jitter), scale ``accel_scale``
    w_accel: float = 1.0
    accel_scale: float = 10.0
    w_keypoints: float = 1.0
    w_infilled: float = 0.5
    #: penetration penalty saturates beyond this depth, m: ``s^2 (1 - exp(-(depth/s)^2))``
    #: (~depth^2 when shallow); much deeper "penetrations" (scene errors, soft cushions, a
    #: fit on the wrong side of a wall) are left to the fidelity terms instead of being
    #: resolved by moving the whole body
    penetration_saturation: float = 0.04
    #: every n-th body vertex is sampled for penetration and the COM proxy
    vertex_stride: int = 10
    #: floor plane height, metres (None: scene SDF only)
    floor_z: float | None = 0.0
    #: SDF grid nodes per axis (cached)
    sdf_dim: int = 128
    #: claimed contact patches are pulled to this height above the surface, m (the
    #: MuJoCo foot boxes reach slightly below the mesh sole)
    contact_clearance: float = 0.008
    #: prior window (frames) for E_smooth on long motions
    smooth_window: int = 120
    #: contacts enforced = the motion's labels OR the patch rule (:func:`_contact_labels`):
    #: lowest patch vertex closer than this to the surface, m ...
    contact_rule_height: float = 0.08
    #: ... and smoothed horizontal patch speed below this, m/s ...
    contact_rule_speed: float = 0.22
    #: ... Savitzky-Golay window of that speed, s
    contact_smooth_s: float = 0.3
    #: the flight term applies only where every contact patch is higher than this, m
    flight_height: float = 0.1
    #: quasi-static frames for the balance term: input COM-proxy acceleration <, m/s^2
    quasi_static_acc: float = 1.0
    #: balance hinge: COM may be this far outside the support polygon, m
    balance_margin: float = 0.02
    #: frames optimised together (longer motions are split into overlapping chunks)
    chunk_frames: int = 300
    seed: int = 0
    #: parameterisation of the update to the start motion (:mod:`lemo_phys.physics.refine_basis`):
    #: "frame" (every frame free), "dct" (cosines up to ``update_cutoff_hz``) or "bspline"
    #: (cubic B-splines with a knot every ``update_knot_frames`` frames)
    update_basis: str = "frame"
    #: highest frequency of the "dct" update, Hz
    update_cutoff_hz: float = 6.0
    #: knot spacing of the "bspline" update, frames
    update_knot_frames: float = 3.0
    #: weight of the ``pose_anchor`` term (0: off): squared change of the axis-angle of the
    #: ``pose_anchor_joints`` from the input's, summed over those joints, mean over frames,
    #: scale ``pose_anchor_scale_rad`` (holds the upper body at the input's pose while the
    #: contact and stance terms move the legs and the root)
    w_pose_anchor: float = 0.0
    #: joints of that term (body-model joint names; names the model lacks are skipped)
    pose_anchor_joints: tuple[str, ...] = UPPER_BODY_JOINTS
    #: its scale, rad
    pose_anchor_scale_rad: float = 0.05
    #: Adam's step of the root translation as a fraction of ``lr`` (1: the same step, in metres,
    #: as the rotations' in radians). Adam moves every parameter by about its step per iteration
    #: whatever its gradient, so at 1 the root (2 mm per iteration at lr 0.002) outruns the legs
    #: (a joint's 0.002 rad moves the foot about 1 mm): within the fit's iterations a hovering
    #: foot is brought down by lowering the whole body rather than by the legs
    transl_lr_scale: float = 1.0


@dataclass
class _Targets:
    joints: torch.Tensor  # (T, 22, 3) input joints
    claimed: torch.Tensor  # (T, 4) bool
    quasi: torch.Tensor  # (T,) bool
    infilled_joints: torch.Tensor | None
    airborne: torch.Tensor  # (T,) bool: every patch far above the surface in the input


def _contact_labels(motion: AmassMotion, low: np.ndarray, cent: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """(T, 4) contacts to enforce: the motion's LEMO labels OR a patch rule on the input:
    the patch's lowest vertex closer than ``contact_rule_height`` to the surface and its
    centroid's horizontal speed (Savitzky-Golay smoothed over ``contact_smooth_s``) below
    ``contact_rule_speed``. (LEMO's marker rule misses stance feet that hover a few cm: the
    heel/toe markers sit on the skin several cm above the sole.)

    Args:
        low: (T, 4) input distance of each patch's lowest vertex to the surface, m.
        cent: (T, 4, 3) input patch centroids, m.
    """
    from scipy.signal import savgol_filter

    T = cent.shape[0]
    w = max(3, int(round(cfg.contact_smooth_s * motion.fps)) | 1)
    xy = cent[..., :2].astype(np.float64)
    if w <= T:
        speed = np.linalg.norm(savgol_filter(xy, w, min(2, w - 1), deriv=1, delta=1.0 / motion.fps, axis=0), axis=-1)
    else:
        speed = np.linalg.norm(np.gradient(xy, 1.0 / motion.fps, axis=0), axis=-1)
    labels = (low < cfg.contact_rule_height) & (speed < cfg.contact_rule_speed)
    if motion.contacts is not None and motion.contact_names is not None and set(FOOT_CONTACT_MARKERS) <= set(motion.contact_names):
        names = tuple(motion.contact_names)
        labels |= np.stack([motion.contacts[:, names.index(n)] for n in FOOT_CONTACT_MARKERS], axis=1).astype(bool)
    return labels


def _patches(body: BodyModel) -> list[np.ndarray]:
    """Vertex ids of the 4 contact patches in LEMO order (Anny sets, else the foot markers)."""
    if body.name == "anny":
        from lemo_phys.body.markers import anny_contact_sets

        sets = anny_contact_sets()
        return [np.asarray(sets[k], dtype=np.int64) for k in ANNY_PATCHES]
    return [np.asarray(body.marker_vertex_ids([m]), dtype=np.int64) for m in FOOT_CONTACT_MARKERS]


def scene_distance(scene: SceneMesh | Scene | SceneSDF | None, cfg: RefineConfig) -> SceneField:
    """The :class:`~lemo_phys.fit.scene_field.SceneField` (SDF and/or the floor plane
    ``z = cfg.floor_z``) of a ``SceneMesh`` / ``Scene`` / ``SceneSDF`` / None."""
    from lemo_phys.scene import Scene
    from lemo_phys.scene.mesh import SceneMesh
    from lemo_phys.scene.sdf import SceneSDF, cached_sdf

    plane = cfg.floor_z is not None
    floor_z = 0.0 if cfg.floor_z is None else cfg.floor_z
    if scene is None:
        if not plane:
            raise OptionError("refinement needs a scene (mesh or SDF) or a floor height")
        return SceneField(None, floor_z)
    if isinstance(scene, SceneSDF):
        return SceneField(scene, floor_z, floor_plane=plane)
    if isinstance(scene, Scene):
        return SceneField(scene.sdf(cfg.sdf_dim), floor_z, floor_plane=plane)
    scene = getattr(scene, "mesh", scene)
    if not isinstance(scene, SceneMesh):
        raise TypeError(f"scene must be a SceneMesh, Scene or SceneSDF, got {type(scene).__name__}")
    return SceneField(cached_sdf(scene, dim=cfg.sdf_dim), floor_z, floor_plane=plane)


def _segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ab = b - a
    t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)
    q = a + t.clamp(0, 1)[..., None] * ab
    return (p - q).norm(dim=-1)


def _balance_term(com_xy: torch.Tensor, patch_xy: torch.Tensor, claimed: torch.Tensor, quasi: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean of relu(dist(COM, support hull) - margin)^2 over quasi-static supported frames."""
    frames = torch.nonzero(quasi & claimed.any(dim=1)).squeeze(1)
    if frames.numel() == 0:
        return com_xy.new_zeros(())
    pairs = [(i, j) for i in range(4) for j in range(i, 4)]
    total = com_xy.new_zeros(())
    count = 0
    for t in frames.tolist():
        c = claimed[t]
        pts = patch_xy[t][c]
        outside = support_distance(com_xy[t].detach().numpy(), pts.detach().numpy()) > 0
        if not outside:
            continue
        dists = [_segment_distance(com_xy[t], patch_xy[t, i], patch_xy[t, j]) for i, j in pairs if c[i] and c[j]]
        total = total + torch.relu(torch.stack(dists).min() - margin) ** 2
        count += 1
    return total / max(len(frames), 1) if count else total


def _chunks(T: int, size: int, overlap: int = 30) -> list[tuple[int, int]]:
    if T <= size:
        return [(0, T)]
    out, s = [], 0
    while s < T:
        e = min(T, s + size)
        out.append((s, e))
        if e == T:
            break
        s = e - overlap
    return out


def refine_motion(
    motion: AmassMotion,
    body: BodyModel,
    scene: SceneMesh | Scene | SceneSDF | None = None,
    *,
    smoothness_prior: SmoothnessPrior | Literal[False] | None = None,
    infilled: AmassMotion | None = None,
    keypoints: Callable[[BodyOutput], torch.Tensor] | None = None,
    cfg: RefineConfig = RefineConfig(),
    progress: bool = True,
    init: AmassMotion | None = None,
    extra_terms: ExtraTerms | None = None,
    extra_vertex_ids: np.ndarray | None = None,
) -> tuple[AmassMotion, dict[str, Any]]:
    """Refine ``motion`` against the scene (see the module docstring).

    Args:
        motion: the fitted motion (its ``contacts (T, 4)``, LEMO order, are the claimed foot
            contacts; computed from its markers by LEMO's rule when absent).
        body: the body model it was fitted with.
        scene: ``SceneMesh`` / ``Scene`` / ``SceneSDF`` or None (floor plane only).
        smoothness_prior: a loaded :class:`~lemo_phys.priors.smoothness.SmoothnessPrior`;
            None loads the shipped one (``SmoothnessPrior.load()``); ``False`` disables E_smooth.
        infilled: optional infilled motion (same frames) whose joints are a second target.
        keypoints: optional differentiable term ``f(BodyOutput of the chunk) -> scalar``
            (e.g. a 2-D keypoint reprojection loss); it receives chunk frames only.
        cfg: weights and optimiser settings.
        progress: tqdm bar over iterations.
        init: optional start of the optimisation (same frames and shape); the data terms
            (``joints``, ``pose``) still measure the distance to ``motion``. None: ``motion``.
        extra_terms: optional ``f(BodyOutput of the chunk, start, stop) -> {name: (weight,
            scalar)}``: further weighted terms on chunk frames ``start:stop`` of the motion
            (e.g. targets from a simulation, :mod:`lemo_phys.physics.refine_sim`).
        extra_vertex_ids: body vertex ids that ``extra_terms`` reads: appended last to the
            evaluated vertices, so they are ``out.vertices[:, -len(extra_vertex_ids):]``
            (e.g. keypoint vertices, :mod:`lemo_phys.physics.refine_observations`).

    Returns:
        (refined motion: parameters, joints, markers, the input's claimed contacts;
        info: loss terms before/after, joint displacement from the input in metres, seconds).
    """
    from lemo_phys.io.motion import body_motion

    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    if smoothness_prior is None:
        from lemo_phys.priors.smoothness import SmoothnessPrior

        smoothness_prior = SmoothnessPrior.load()
    prior = smoothness_prior or None
    if prior is not None and motion.n_frames < MIN_PRIOR_FRAMES:
        log.warning("motion has %d frames (< %d): refining without the smoothness prior", motion.n_frames, MIN_PRIOR_FRAMES)
    params_in = motion_params(motion, body)
    T = params_in.num_frames
    if T < 3:
        raise InputFileError(f"refinement needs at least 3 frames, got {T}")
    if infilled is not None and infilled.n_frames != T:
        raise OptionError(f"infilled motion has {infilled.n_frames} frames, the motion {T}")
    if infilled is not None and (infilled.joints is None or infilled.joints.shape[1] != 22):
        raise OptionError("infilled motion must carry joints (T, 22, 3) (write it with lemo_phys.io.motion.body_motion)")
    dist_fn = scene_distance(scene, cfg).distance
    patches = _patches(body)
    sample = np.arange(0, body.num_vertices, max(1, cfg.vertex_stride))
    extra_ids = [] if extra_vertex_ids is None else [np.asarray(extra_vertex_ids, dtype=np.int64).reshape(-1)]
    ids = np.concatenate([sample] + patches + extra_ids)
    n_s = len(sample)
    patch_slices, off = [], n_s
    for p in patches:
        patch_slices.append(slice(off, off + len(p)))
        off += len(p)

    with torch.no_grad():
        out_in = body(params_in, vertex_ids=ids, markers=SSM2_81)
    joints_in = out_in.joints.detach()
    with torch.no_grad():
        low_in = torch.stack([dist_fn(out_in.vertices[:, sl]).min(dim=1).values for sl in patch_slices], dim=1)
        cent_in = torch.stack([out_in.vertices[:, sl].mean(dim=1) for sl in patch_slices], dim=1)
    claimed_np = _contact_labels(motion, low_in.numpy(), cent_in.numpy(), cfg)
    airborne = (low_in > cfg.flight_height).all(dim=1)
    com_in = out_in.vertices[:, :n_s].mean(dim=1)
    dt = 1.0 / motion.fps
    acc_in = torch.zeros(T)
    acc_in[1:-1] = ((com_in[2:] - 2 * com_in[1:-1] + com_in[:-2]) / dt**2).norm(dim=-1)
    quasi = acc_in < cfg.quasi_static_acc
    quasi[0] = quasi[-1] = False
    targets = _Targets(
        joints_in,
        torch.as_tensor(claimed_np),
        quasi,
        None if infilled is None else torch.as_tensor(np.asarray(infilled.joints), dtype=torch.float32),
        airborne,
    )

    start = params_in if init is None else motion_params(init, body)
    if start.num_frames != T:
        raise OptionError(f"init motion has {start.num_frames} frames, the motion {T}")
    refined = BodyParams(start.global_orient.clone(), start.transl.clone(), start.body_pose.clone(), params_in.betas.clone())
    history: list[dict[str, float]] = []
    first_terms: dict[str, float] | None = None
    last_terms: dict[str, float] = {}
    for s, e in _chunks(T, cfg.chunk_frames):
        terms0, terms1, hist = _optimise_chunk(
            body, params_in.slice(s, e), refined, s, e, ids, n_s, patch_slices, dist_fn, prior, targets, keypoints, cfg, motion.fps, progress,
            extra_terms,
        )
        history.extend(hist)
        first_terms = first_terms or terms0
        last_terms = terms1

    with torch.no_grad():
        out_ref = body(refined, return_vertices=False)
    disp = (out_ref.joints - joints_in).norm(dim=-1)
    refined_motion = body_motion(body, refined, motion.fps, floor_z=cfg.floor_z or 0.0, gender=motion.gender)
    refined_motion = dataclasses.replace(refined_motion, contacts=claimed_np, contact_names=tuple(FOOT_CONTACT_MARKERS))
    info = {
        "iterations": cfg.iterations,
        "frames": T,
        "seconds": time.perf_counter() - t0,
        "terms_before": first_terms,
        "terms_after": last_terms,
        "enforced_contacts_ratio": float(claimed_np.mean()),
        "mean_joint_displacement_m": float(disp.mean()),
        "max_joint_displacement_m": float(disp.max()),
        "history": history,
        "config": dataclasses.asdict(cfg),
    }
    log.info(
        "refined %d frames in %.1f s: mean joint displacement %.1f mm (max %.1f mm)",
        T, info["seconds"], 1000 * info["mean_joint_displacement_m"], 1000 * info["max_joint_displacement_m"],
    )
    return refined_motion, info


def _optimise_chunk(body, p_in, refined, s, e, ids, n_s, patch_slices, dist_fn, prior, targets, keypoints, cfg, fps, progress, extra_terms=None):
    from lemo_phys.physics.refine_basis import update_projection

    T = e - s
    dt = 1.0 / fps
    start = (refined.global_orient[s:e].clone(), refined.transl[s:e].clone(), refined.body_pose[s:e].clone())
    P_np = update_projection(T, fps, cfg.update_basis, cfg.update_cutoff_hz, cfg.update_knot_frames)
    if P_np is None:  # every frame free: the parameters themselves are optimised
        free = [x.clone().requires_grad_(True) for x in start]
    else:  # free per-frame z, update P z in the smooth span (refine_basis)
        P = torch.as_tensor(P_np, dtype=start[0].dtype)
        free = [torch.zeros_like(x).requires_grad_(True) for x in start]

    def current() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if P_np is None:
            return free[0], free[1], free[2]
        return tuple(x0 + torch.tensordot(P, z, dims=([1], [0])) for x0, z in zip(start, free))  # type: ignore[return-value]

    extra_w: dict[str, float] = {}
    names = tuple(getattr(body, "joint_names", ()))
    anchor = [names.index(n) for n in cfg.pose_anchor_joints if n in names] if cfg.w_pose_anchor > 0 else []
    opt = torch.optim.Adam([{"params": [free[0], free[2]]}, {"params": [free[1]], "lr": cfg.lr * cfg.transl_lr_scale}], lr=cfg.lr)
    j_in = targets.joints[s:e]
    claimed = targets.claimed[s:e]
    quasi = targets.quasi[s:e]
    inf_j = targets.infilled_joints[s:e] if targets.infilled_joints is not None else None
    both = claimed[1:] & claimed[:-1]  # (T-1, 4)
    flight = ~claimed.any(dim=1) & targets.airborne[s:e]
    flight_mid = flight[1:-1]

    def terms() -> dict[str, torch.Tensor]:
        orient, transl, pose = current()
        params = BodyParams(orient, transl, pose, p_in.betas)
        out = body(params, vertex_ids=ids, markers=SSM2_81)
        verts = out.vertices
        d = dist_fn(verts)  # (T, N)
        t: dict[str, torch.Tensor] = {}
        t["joints"] = ((out.joints - j_in) ** 2).sum(-1).mean() / 0.01**2
        t["pose"] = ((pose - p_in.body_pose) ** 2).sum(-1).mean() + ((orient - p_in.global_orient) ** 2).sum(-1).mean()
        if anchor:
            d_anchor = pose[:, anchor] - p_in.body_pose[:, anchor]
            t["pose_anchor"] = (d_anchor**2).sum(dim=(-1, -2)).mean() / cfg.pose_anchor_scale_rad**2
        depth = torch.relu(-d[:, :n_s])
        dsat = cfg.penetration_saturation
        t["penetration"] = (dsat**2 * (1.0 - torch.exp(-((depth / dsat) ** 2)))).sum(dim=1).mean() / 0.005**2
        low = torch.stack([d[:, sl].min(dim=1).values for sl in patch_slices], dim=1)  # (T, 4)
        t["contact"] = ((low[claimed] - cfg.contact_clearance) ** 2).sum() / max(int(claimed.sum()), 1) / 0.01**2
        cent = torch.stack([verts[:, sl].mean(dim=1) for sl in patch_slices], dim=1)  # (T, 4, 3)
        vel = (cent[1:, :, :2] - cent[:-1, :, :2]) / dt
        t["slide"] = ((vel**2).sum(-1)[both]).sum() / max(int(both.sum()), 1) / 0.05**2
        com = verts[:, :n_s].mean(dim=1)
        if T >= 3 and bool(flight_mid.any()):
            az = (com[2:, 2] - 2 * com[1:-1, 2] + com[:-2, 2]) / dt**2
            t["flight"] = ((az + GRAVITY) ** 2)[flight_mid].mean() / GRAVITY**2
        else:
            t["flight"] = com.new_zeros(())
        if T >= 3:
            acc = (out.joints[2:] - 2 * out.joints[1:-1] + out.joints[:-2]) / dt**2
            t["accel"] = (acc**2).sum(-1).mean() / cfg.accel_scale**2
        t["balance"] = _balance_term(com[:, :2], cent[..., :2], claimed, quasi, cfg.balance_margin) / 0.02**2
        if prior is not None and T >= MIN_PRIOR_FRAMES:
            t["smooth"] = prior.energy(out.markers, window=cfg.smooth_window) / cfg.smooth_scale
        if keypoints is not None:
            t["keypoints"] = keypoints(out)
        if inf_j is not None:
            t["infilled"] = ((out.joints - inf_j) ** 2).sum(-1).mean() / 0.01**2
        if extra_terms is not None:
            for k, (w, v) in extra_terms(out, s, e).items():
                extra_w[k] = float(w)
                t[k] = v
        return t

    weights = {
        "joints": cfg.w_joints, "pose": cfg.w_pose, "penetration": cfg.w_penetration, "contact": cfg.w_contact,
        "slide": cfg.w_slide, "accel": cfg.w_accel, "flight": cfg.w_flight, "balance": cfg.w_balance, "smooth": cfg.w_smooth,
        "keypoints": cfg.w_keypoints, "infilled": cfg.w_infilled, "pose_anchor": cfg.w_pose_anchor,
    }
    hist: list[dict[str, float]] = []
    first: dict[str, float] = {}
    it = range(cfg.iterations)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"refine frames {s}-{e}", unit="it", leave=False)
    for i in it:
        opt.zero_grad()
        tt = terms()
        loss = sum((weights[k] if k in weights else extra_w[k]) * v for k, v in tt.items())
        loss.backward()
        opt.step()
        rec = {k: float(v.detach()) for k, v in tt.items()}
        rec["total"] = float(loss.detach())
        if i == 0:
            first = rec
        if i % 10 == 0 or i == cfg.iterations - 1:
            hist.append({"iteration": i, "frames": [s, e], **rec})
    with torch.no_grad():
        last = {k: float(v) for k, v in terms().items()}
    # write back (later chunks overwrite the overlap's first half, keeping continuity)
    keep = slice(0 if s == 0 else 15, T)
    with torch.no_grad():
        orient, transl, pose = current()
    refined.global_orient[s + keep.start : e] = orient.detach()[keep]
    refined.transl[s + keep.start : e] = transl.detach()[keep]
    refined.body_pose[s + keep.start : e] = pose.detach()[keep]
    return first, last, hist
