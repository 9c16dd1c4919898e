"""LEMO Stage 3 (Alg. 2): occlusion-robust motion with the contact-aware infiller.

Marker visibility comes from the recording, never from ground truth: a marker of the
current body estimate is *occluded by the scene* when the measured depth at its pixel is
nearer than the marker by more than ``margin_m`` (LEMO: 0.1 m) and that pixel is not on the
person mask (so the body's own parts do not count as occluders). Per window, the infiller
(optionally fine-tuned on the visible markers of this sequence, LEMO's Alg. 2; off by
default, ``finetune_steps`` 0, see the attribute) predicts the hidden markers X-hat and the
foot contacts C-hat once, and the temporal fit then adds
E_infill (Eq. 8): L1 between X-hat and the body's markers on occluded markers, and foot
speed above 0.1 m/s penalised in frames with predicted contact. Not in LEMO: E_fric's contact
set also holds the soles of feet predicted in contact (``Stage3InfillConfig.hold_distance_m``), a
marker hidden in more than a tenth of a window is hidden in all of it
(``Stage3InfillConfig.window_hidden_fraction``), optionally a hidden stretch that reaches a window's
end while the body walks on is fed to the infiller from the current estimate instead of the held
world position (``Stage3InfillConfig.end_stretch``, off), E_D (LEMO has none in Stage 3) leaves the
surface vertices near the markers E_infill fills (``Stage3InfillConfig.depth_exclude_radius_m``), and
Stage 3 has a stiffer high-frequency floor than Stage 2 (docs/fit.md).

Stage 3's settings are in two parts: its temporal fit (windows, iterations, weights) is a
:class:`lemo_phys.fit.temporal.TemporalConfig` (``FitConfig.stage3``), and the occlusion test
and infiller here are a :class:`Stage3InfillConfig` (``FitConfig.stage3_infill``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from lemo_phys.body.markers import SSM2_67, SSM2_81
from lemo_phys.body.model import BodyParams
from lemo_phys.errors import ConfigError
from lemo_phys.fit.body_points import body25_points, depth_hidden, in_person_mask
from lemo_phys.fit.problem import FitProblem, InfillTargets
from lemo_phys.fit.windows import Window

log = logging.getLogger(__name__)


#: the values of ``Stage3InfillConfig.end_stretch``
END_STRETCH_MODES = (None, "estimate", "observed")
#: the values of ``Stage3InfillConfig.leg_completion``
LEG_COMPLETION_MODES = (None, "side", "both")


@dataclass(frozen=True)
class Stage3InfillConfig:
    """Stage 3's occlusion test and infiller (its temporal fit: ``FitConfig.stage3``).

    Attributes:
        margin_m: depth margin of the occlusion test (LEMO: 0.1 m).
        finetune_steps, finetune_lr: per-instance fine-tuning of the infiller on the window's
            visible markers (LEMO: 60 steps at 3e-6; 0 = the shipped infiller as it is, the
            default: LEMO's objective and the masked one,
            :func:`lemo_phys.priors.infill.finetune_masked`, both raised the hidden-marker
            error on the test split, docs/priors.md).
        contact_speed_m_per_s: foot speed tolerated in predicted contact (LEMO: 0.1 m/s).
        infiller: weights file (None = the shipped ``priors/infill_v1.pt``).
        occluded_keypoint_weight: factor on the E_J confidence of BODY_25 keypoints the scene
            hides (the same depth test as the markers, on the Stage-2 body); 1 = LEMO, which
            keeps them. A detector's guess at a hidden joint is biased in a way that persists
            over frames, and lowering it lets the infilled markers speak for those joints.
        hold_distance_m: E_fric also holds the sole vertices of a foot the infiller predicts in
            contact when they are within this distance (m) of the scene, whatever their speed in
            the starting motion (:meth:`FitProblem.set_friction_contacts`; not in LEMO, whose
            E_fric contact set is by distance only); None = off.
        window_hidden_fraction: a marker the depth test hides in more than this fraction of a
            window's frames counts as hidden in all of them, both for the infiller's input and
            for E_infill's L1 (:func:`window_unobserved`; not in LEMO); None = per frame, as LEMO.
            A hidden stretch that reaches a window's end has no later observed frame: per frame,
            the infiller's input holds the marker where it was last seen while the body moves on,
            so such a stretch longer than 0.1 of the window is treated as hidden throughout
            (docs/fit.md, "Stage 3 at a recording's end").
        reliability_scale_m: E_infill's L1 weight in a window is multiplied by
            ``min(1, (reliability_scale_m / e) ** reliability_power)``, where ``e`` (m) is the
            infiller's mean error at re-predicting the window's visible lower-body markers when
            they are hidden from it (:func:`infill_reliability`; not in LEMO); None = off (factor 1).
        reliability_power: the exponent of that factor.
        clearance_m: the ``clearance`` term (weight ``Weights.clearance``) keeps the foot joint of
            a swinging foot at least this far (m) from the scene; a foot swings in a frame where
            the infiller predicts neither its heel nor its toe in contact and it moves faster than
            ``swing_speed_m_per_s`` along the floor in the window's starting motion
            (:func:`swing_frames`; not in LEMO); None = off, the default (0.045 m raised the tuning turn
            SynRoom05's occluded-joint error by 3.5 mm, which the per-recording adoption rule refuses,
            docs/fit.md fifth round).
        swing_speed_m_per_s: that speed (horizontal, central differences).
        end_stretch: how a marker's hidden stretch that reaches the window's first or last frame
            (the marker observed elsewhere in the window; :func:`end_stretches`) is treated (not in
            LEMO). None: like any other hidden frame (it counts towards ``window_hidden_fraction``,
            and the infiller's input holds the marker's world position from its nearest observed
            frame). ``"estimate"``: it does not count towards ``window_hidden_fraction``, and the
            infiller's input there is the window's starting estimate of the marker, which moves
            with the body (:func:`lemo_phys.priors.infill.fill_linear`'s ``given``); E_infill applies
            as usual. ``"observed"``: it does not count either, and the starting estimate is given to
            the infiller as observed there and left out of E_infill (the fit keeps its Stage-2 body
            there unless other terms move it).
        leg_completion: the infiller's *input* mask of a window in which a leg's shank or foot marker
            is hidden in every frame (not in LEMO; E_infill's L1 set is unchanged): ``"side"`` hides that
            leg's shank and foot markers (``priors.infill.LEG_MARKERS``) in every frame, ``"both"`` those of
            both legs; None = the depth test's mask after the window rule. The infiller was trained on
            whole-leg and below-a-height masks; a foot hidden while its ankle and shin stay visible is
            outside them, and its prediction of such a foot is worse than with the whole leg hidden
            (:func:`complete_legs`, docs/fit.md fifth round).
        foot_gate_speed_m_per_s: per-foot gate on E_infill (not in LEMO): in a window where a leg's
            foot is walking -- its foot markers' centroid (``priors.infill.FOOT_MARKERS``) travels from
            the window's first to its last frame faster than this (m/s, net floor distance / duration)
            in the window's starting motion -- the L1
            entries of that leg's shank and foot markers (``LEG_MARKERS`` and RSTBEEF) get the factor
            ``foot_gate_weight`` (:func:`walking_feet`, :func:`foot_gate_weights`): the infiller is poor
            at a hidden walking foot and good at a still one (docs/fit.md fifth round); None = off.
        foot_gate_weight: that factor (0 = the gated entries leave E_infill; Stage 2's estimate and the
            contact terms hold the leg).
        foot_gate_markers: which of a walking leg's markers are gated: ``"leg"`` its shank and foot
            markers, ``"foot"`` its foot markers and ankle (:func:`foot_gate_weights`).
        depth_exclude_radius_m: in a window, the surface vertices within this distance (m) of a
            marker E_infill fills (its L1 set, per frame, in the window's starting estimate) leave
            E_D's visible set (:func:`depth_exclusion`; not in LEMO, whose Stage 3 has no E_D). E_D
            (``FitConfig.stage3``'s depth weight by keypoint source) then holds the parts the camera
            sees, and the infiller alone speaks for the hidden ones; the depth test's per-frame
            visibility otherwise lets E_D pull a hidden part the estimate has put beside its occluder
            towards the person's point cloud. None = E_D's visible set as the depth test finds it.
            The default 0.1 m goes with Stage 3's E_D for OpenPose keypoints
            (:data:`lemo_phys.fit.pipeline.STAGE3_OPENPOSE_DEPTH_WEIGHT`); docs/fit.md, eighth round.
        end_travel_m: with ``end_stretch`` set, only the end stretches along which the window's
            starting estimate of the marker moves more than this (m) along the floor from its
            nearest observed frame are treated so (:func:`end_stretches`); the others stay as with
            None. None = every end stretch.

    How the defaults were chosen: ``docs/fit.md`` (the older ones on the v2 suite, which was also
    its benchmark; the rest on the tuning suite, the test suite only reporting).
    """

    margin_m: float = 0.1
    finetune_steps: int = 0
    finetune_lr: float = 3e-6
    contact_speed_m_per_s: float = 0.1
    infiller: str | None = None
    occluded_keypoint_weight: float = 0.25
    hold_distance_m: float | None = 0.03
    window_hidden_fraction: float | None = 0.1
    reliability_scale_m: float | None = None
    reliability_power: float = 1.0
    clearance_m: float | None = None
    swing_speed_m_per_s: float = 0.25
    end_stretch: str | None = None
    end_travel_m: float | None = 0.1
    leg_completion: str | None = None
    foot_gate_speed_m_per_s: float | None = None
    foot_gate_weight: float = 0.0
    foot_gate_markers: str = "leg"
    depth_exclude_radius_m: float | None = 0.1

    def __post_init__(self) -> None:
        if self.depth_exclude_radius_m is not None and not self.depth_exclude_radius_m > 0:
            raise ConfigError(f"depth_exclude_radius_m must be > 0 m or None, got {self.depth_exclude_radius_m}")
        if self.foot_gate_speed_m_per_s is not None and not self.foot_gate_speed_m_per_s >= 0:
            raise ConfigError(f"foot_gate_speed_m_per_s must be >= 0 m/s or None, got {self.foot_gate_speed_m_per_s}")
        if self.foot_gate_markers not in FOOT_GATE_MARKERS:
            raise ConfigError(f"foot_gate_markers must be one of {FOOT_GATE_MARKERS}, got {self.foot_gate_markers!r}")
        if not 0.0 <= self.foot_gate_weight <= 1.0:
            raise ConfigError(f"foot_gate_weight must be in [0, 1], got {self.foot_gate_weight}")
        if self.leg_completion not in LEG_COMPLETION_MODES:
            raise ConfigError(f"leg_completion must be one of {LEG_COMPLETION_MODES}, got {self.leg_completion!r}")
        if self.end_travel_m is not None and not self.end_travel_m >= 0:
            raise ConfigError(f"end_travel_m must be >= 0 m or None, got {self.end_travel_m}")
        if self.end_stretch not in END_STRETCH_MODES:
            raise ConfigError(f"end_stretch must be one of {END_STRETCH_MODES}, got {self.end_stretch!r}")
        if self.reliability_scale_m is not None and not self.reliability_scale_m > 0:
            raise ConfigError(f"reliability_scale_m must be > 0 m or None, got {self.reliability_scale_m}")
        if self.clearance_m is not None and not self.clearance_m > 0:
            raise ConfigError(f"clearance_m must be > 0 m or None, got {self.clearance_m}")
        if not self.reliability_power > 0:
            raise ConfigError(f"reliability_power must be > 0, got {self.reliability_power}")
        if self.window_hidden_fraction is not None and not 0.0 <= self.window_hidden_fraction < 1.0:
            raise ConfigError(f"window_hidden_fraction must be in [0, 1) or None, got {self.window_hidden_fraction}")
        if self.hold_distance_m is not None and not self.hold_distance_m > 0:
            raise ConfigError(f"hold_distance_m must be > 0 m or None, got {self.hold_distance_m}")


def marker_occlusion(problem: FitProblem, points: np.ndarray, frames: slice = slice(None), margin_m: float = 0.1) -> np.ndarray:
    """``(T, P)`` bool: body points ``(T, P, 3)`` world metres (the 81 markers, or BODY_25
    keypoints) the scene hides from the camera (from the recording's depth and person masks).
    Without depth images nothing is marked occluded."""
    obs = problem.obs
    if obs.depth is None:
        return np.zeros(points.shape[:2], bool)
    hidden, _ = depth_hidden(points, obs.depth[frames], obs.calibration, obs.T_world_camera, margin_m)
    on_person = in_person_mask(points, obs.masks[frames], obs.mask_downsample, problem.projector)
    return hidden & ~on_person


def end_stretches(occluded: np.ndarray, markers: np.ndarray | None = None, travel_m: float | None = None) -> np.ndarray:
    """``(T, M)`` bool: the entries of ``occluded (T, M)`` before a marker's first or after its
    last unoccluded frame, for the markers unoccluded in at least one frame (a hidden stretch
    that reaches the window's start or end; a marker hidden throughout has none).

    With ``markers (T, M, 3)`` (world metres, z up; the current estimate) and ``travel_m``, only
    the stretches along which the body (the markers' centroid) moves more than ``travel_m`` along
    the floor from the marker's nearest unoccluded frame count (where the last seen world position
    falls behind a walking body; a standing person's hidden feet keep theirs)."""
    occ = np.asarray(occluded, bool)
    seen = ~occ
    t_n, m_n = occ.shape
    any_seen = seen.any(0)
    first = np.where(any_seen, seen.argmax(0), t_n)
    last = np.where(any_seen, t_n - 1 - seen[::-1].argmax(0), -1)
    t = np.arange(t_n)[:, None]
    before = occ & any_seen[None] & (t < first[None])
    after = occ & any_seen[None] & (t > last[None])
    if markers is None or travel_m is None:
        return before | after
    body_xy = np.asarray(markers, float)[..., :2].mean(1)  # (T, 2)
    for mask, ref in ((before, first), (after, last)):
        anchor = body_xy[np.clip(ref, 0, t_n - 1)]  # (M, 2)
        dist = np.linalg.norm(body_xy[:, None] - anchor[None], axis=-1)  # (T, M)
        travel = np.where(mask, dist, 0.0).max(0)  # (M,)
        mask &= (travel > travel_m)[None]
    return before | after


def window_unobserved(occluded: np.ndarray, fraction: float | None, exempt: np.ndarray | None = None) -> np.ndarray:
    """``(T, M)`` bool: ``occluded (T, M)`` plus, for every marker occluded in more than
    ``fraction`` of the window's T frames, all its frames (None = ``occluded`` unchanged).
    ``exempt (T, M)`` (optional): occluded entries that do not count towards the fraction.

    Visibility is tested on the current estimate, so a marker near an occluder's edge flickers:
    in the frames where the test calls it visible, its position is the estimate's (fitted to
    the same weak evidence), and the infiller takes it as an observation."""
    occ = np.asarray(occluded, bool)
    if fraction is None:
        return occ.copy()
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"window_hidden_fraction must be in [0, 1), got {fraction}")
    counted = occ if exempt is None else occ & ~np.asarray(exempt, bool)
    return occ | (counted.mean(0, keepdims=True) > fraction)


def end_treatment(occluded: np.ndarray, fraction: float | None, mode: str | None, markers: np.ndarray | None = None,
                  travel_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(unobserved, ends)``, both ``(T, M)`` bool, for ``occluded (T, M)`` of one window:
    ``unobserved`` = the hidden entries after the window rule (``window_hidden_fraction``
    ``fraction``; with ``mode`` not None the end stretches, :func:`end_stretches` with
    ``markers`` and ``travel_m``, do not count towards it), ``ends`` = the end-stretch entries of
    the markers the rule did not hide in the whole window (all False when ``mode`` is None).
    See ``Stage3InfillConfig.end_stretch``."""
    if mode not in END_STRETCH_MODES:
        raise ValueError(f"end_stretch must be one of {END_STRETCH_MODES}, got {mode!r}")
    occ = np.asarray(occluded, bool)
    if mode is None:
        return window_unobserved(occ, fraction), np.zeros_like(occ)
    ends = end_stretches(occ, markers, travel_m)
    unobserved = window_unobserved(occ, fraction, exempt=ends)
    whole = unobserved.all(0, keepdims=True)
    return unobserved, ends & ~whole


def infiller_inputs(markers67: np.ndarray, occluded: np.ndarray, config: Stage3InfillConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(unobserved, ends, given)`` for one window of the current estimate's ``markers67 (T, 67, 3)``
    and the depth test's ``occluded (T, 67)``: ``unobserved (T, 67)`` bool = hidden from the
    infiller and E_infill's L1 set; ``ends (T, 67)`` = the end-stretch entries treated by
    ``config.end_stretch`` (:func:`end_treatment`); ``given`` = the infiller's input at hidden
    entries where it is not the time interpolation (``(T, 67, 3)``, NaN elsewhere; None = none)."""
    unobserved, ends = end_treatment(occluded, config.window_hidden_fraction, config.end_stretch, markers67, config.end_travel_m)
    given = None
    if config.end_stretch == "observed":
        unobserved = unobserved & ~ends
    elif config.end_stretch == "estimate" and ends.any():
        given = np.where(ends[..., None], np.asarray(markers67, np.float32), np.nan)
    return unobserved, ends, given


def complete_legs(unobserved: np.ndarray, mode: str | None) -> np.ndarray:
    """``(T, 67)`` bool: the infiller's input mask for one window's ``unobserved (T, 67)`` (``SSM2_67``
    order). A leg *triggers* when one of its shank or foot markers (``priors.infill.LEG_MARKERS``, or
    its ``RSTBEEF`` foot marker) is unobserved in every frame; ``mode`` ``"side"`` then hides that
    leg's ``LEG_MARKERS`` in every frame, ``"both"`` those of both legs; None returns a copy of
    ``unobserved``. Entries are only ever added. See ``Stage3InfillConfig.leg_completion``."""
    if mode not in LEG_COMPLETION_MODES:
        raise ValueError(f"leg_completion must be one of {LEG_COMPLETION_MODES}, got {mode!r}")
    out = np.array(unobserved, dtype=bool, copy=True)
    if out.ndim != 2 or out.shape[1] != len(SSM2_67):
        raise ValueError(f"unobserved must be (T, {len(SSM2_67)}), got {out.shape}")
    if mode is None or out.shape[0] == 0:
        return out
    from lemo_phys.priors.infill import LEG_MARKERS

    whole = out.all(0)
    sides = [s for s in "LR" if whole[LEG_MARKERS[s]].any() or whole[SSM2_67.index(f"{s}RSTBEEF")]]
    if mode == "both" and sides:
        sides = ["L", "R"]
    for s in sides:
        out[:, LEG_MARKERS[s]] = True
    return out


def infill_reliability(infiller, markers67: np.ndarray, unobserved: np.ndarray) -> float | None:
    """The infiller's mean error (m) on this window's motion, measured on the window itself:
    the visible entries of the lower-body markers (``priors.infill.LOWER_BODY_MARKERS``) of
    ``markers67 (T, 67, 3)`` are hidden from it as well as ``unobserved (T, 67)``, and its
    prediction of them is compared with their values. None when no lower-body entry is visible.

    The hidden markers of a recording are mostly lower-body markers; an infiller that cannot
    re-predict the visible ones from the rest of the window (e.g. the swing of walking feet,
    docs/fit.md) is not trusted more on the hidden ones."""
    from lemo_phys.priors.infill import LOWER_BODY_MARKERS

    m = np.asarray(markers67, np.float32)
    unobs = np.asarray(unobserved, bool)
    probe = np.isin(np.array(SSM2_67), LOWER_BODY_MARKERS)[None] & ~unobs
    if not probe.any() or (unobs | probe).all():
        return None
    res = infiller.infill(m, ~(unobs | probe), finetune_steps=0)
    return float(np.linalg.norm(np.asarray(res.markers) - m, axis=-1)[probe].mean())


def reliability_weight(error_m: float | None, scale_m: float | None, power: float = 1.0) -> float:
    """E_infill's L1 factor ``min(1, (scale_m / error_m) ** power)`` (1 when either is None)."""
    if error_m is None or scale_m is None:
        return 1.0
    return float(min(1.0, (scale_m / max(error_m, 1e-9)) ** power))


def swing_frames(foot_joints: np.ndarray, contacts: np.ndarray, fps: float, speed_m_per_s: float) -> np.ndarray:
    """``(T, 2)`` bool [left, right]: the foot is not in predicted contact (``contacts (T, 4)``
    [L heel, R heel, L toe, R toe]: neither its heel nor its toe) and its joint
    (``foot_joints (T, 2, 3)`` world metres, z up) moves faster than ``speed_m_per_s`` along the
    floor (horizontal central differences; one-sided at the ends)."""
    f = np.asarray(foot_joints, float)
    c = np.asarray(contacts, bool)
    if f.shape[0] < 2:
        return np.zeros((f.shape[0], 2), bool)
    speed = np.linalg.norm(np.gradient(f[..., :2], axis=0), axis=-1) * fps  # (T, 2)
    in_contact = np.stack([c[:, 0] | c[:, 2], c[:, 1] | c[:, 3]], axis=1)
    return (speed > speed_m_per_s) & ~in_contact


def walking_feet(markers67: np.ndarray, fps: float, speed_m_per_s: float) -> np.ndarray:
    """``(2,)`` bool [left, right]: the leg's foot travels -- its foot markers' centroid
    (``priors.infill.FOOT_MARKERS``; ``markers67 (T, 67, 3)`` world metres, z up) moves from the
    window's first to its last frame faster than ``speed_m_per_s`` along the floor (net floor
    distance / window duration; False below 2 frames). The net distance, not the mean speed: a
    hidden still foot in Stage 2's estimate jitters at a mean 0.2-0.5 m/s on the tuning idles, but
    goes nowhere (net <= 0.05 m/s), while the tuning walks' and turns' feet travel 0.55-1.07 m/s."""
    from lemo_phys.priors.infill import FOOT_MARKERS

    m = np.asarray(markers67, float)
    if m.shape[0] < 2:
        return np.zeros(2, bool)
    duration_s = (m.shape[0] - 1) / fps
    net = [np.linalg.norm(m[-1, FOOT_MARKERS[s], :2].mean(0) - m[0, FOOT_MARKERS[s], :2].mean(0)) for s in "LR"]
    return np.array(net) / duration_s > speed_m_per_s


def depth_exclusion(surface: np.ndarray, markers67: np.ndarray, filled: np.ndarray, radius_m: float) -> np.ndarray:
    """``(T, S)`` bool: the surface vertices ``surface (T, S, 3)`` within ``radius_m`` (m) of a
    marker of ``markers67 (T, 67, 3)`` (world metres) that ``filled (T, 67)`` marks in the same
    frame (the entries E_infill fills): the vertices E_D leaves to the infiller
    (``Stage3InfillConfig.depth_exclude_radius_m``). All False where a frame fills nothing."""
    v = torch.as_tensor(np.asarray(surface), dtype=torch.float32)
    m = torch.as_tensor(np.asarray(markers67), dtype=torch.float32)
    f = torch.as_tensor(np.asarray(filled, bool))
    if v.ndim != 3 or m.ndim != 3 or f.shape != m.shape[:2] or v.shape[0] != m.shape[0]:
        raise ValueError(f"surface (T, S, 3), markers67 (T, 67, 3) and filled (T, 67) must agree, got {tuple(v.shape)}, {tuple(m.shape)}, {tuple(f.shape)}")
    out = torch.zeros(v.shape[:2], dtype=torch.bool)
    rows = torch.nonzero(f.any(1)).flatten()
    if len(rows):
        d = torch.cdist(v[rows], m[rows])  # (n, S, 67)
        d = torch.where(f[rows][:, None, :], d, torch.full_like(d, float("inf")))
        out[rows] = d.min(-1).values < radius_m
    return out.numpy()


#: the values of ``Stage3InfillConfig.foot_gate_markers``
FOOT_GATE_MARKERS = ("leg", "foot")


def foot_gate_weights(walking: np.ndarray, num_frames: int, weight: float, markers: str = "leg") -> np.ndarray | None:
    """``(T, 67)`` E_infill entry factors: ``weight`` on the gated markers of the legs with
    ``walking (2,)`` [left, right] True, 1 elsewhere; None when no leg walks. ``markers`` ``"leg"``:
    the shank and foot markers (``LEG_MARKERS`` and RSTBEEF); ``"foot"``: the foot markers
    (``FOOT_MARKERS``) and the ankle, so the knee and shin keep the infiller's pull."""
    from lemo_phys.priors.infill import FOOT_MARKERS, LEG_MARKERS

    if markers not in FOOT_GATE_MARKERS:
        raise ValueError(f"markers must be one of {FOOT_GATE_MARKERS}, got {markers!r}")
    walking = np.asarray(walking, bool)
    if walking.shape != (2,):
        raise ValueError(f"walking must be (2,) [left, right], got {walking.shape}")
    if not walking.any():
        return None
    w = np.ones((num_frames, len(SSM2_67)), np.float32)
    for side, on in zip("LR", walking):
        if on and markers == "leg":
            w[:, list(LEG_MARKERS[side]) + [SSM2_67.index(f"{side}RSTBEEF")]] = weight
        elif on:
            w[:, list(FOOT_MARKERS[side]) + [SSM2_67.index(f"{side}ANK")]] = weight
    return w


class InfillProvider:
    """Per-window infill targets for :func:`lemo_phys.fit.temporal.fit_temporal`."""

    def __init__(self, problem: FitProblem, config: Stage3InfillConfig = Stage3InfillConfig()):
        from lemo_phys.priors.infill import MotionInfiller

        self.problem = problem
        self.config = config
        self.infiller = MotionInfiller.load(config.infiller)
        self.stats: list[dict] = []
        self.occluded_all = np.zeros((problem.obs.num_frames, 81), bool)
        #: ``(T, 4)`` the infiller's foot contacts [L heel, R heel, L toe, R toe] (a later window's overwrite an earlier's)
        self.contacts_all = np.zeros((problem.obs.num_frames, 4), bool)

    def __call__(self, w: Window, params: BodyParams) -> InfillTargets:
        with torch.no_grad():
            out = self.problem.model(params, return_vertices=False, markers=SSM2_81)
        m81 = out.markers.double().numpy()
        sl = slice(w.start, w.stop)
        occ81 = marker_occlusion(self.problem, m81, sl, self.config.margin_m)
        self.occluded_all[sl] = occ81
        idx67 = [SSM2_81.index(n) for n in SSM2_67]
        m67, occ67 = m81[:, idx67], occ81[:, idx67]
        unobserved, ends, given = infiller_inputs(m67, occ67, self.config)
        hidden_in = complete_legs(unobserved, self.config.leg_completion)
        res = self.infiller.infill(
            m67, ~hidden_in, finetune_steps=self.config.finetune_steps, finetune_lr=self.config.finetune_lr, given=given
        )
        self.contacts_all[sl] = np.asarray(res.contacts, bool)
        fit_out = None  # the fit's own forward of ``params`` (vertex subset), made once if a test below needs it

        def fit_forward():
            nonlocal fit_out
            if fit_out is None:
                with torch.no_grad():
                    fit_out = self.problem.forward(params)
            return fit_out

        kp_scale = None
        if self.config.occluded_keypoint_weight != 1.0:
            with torch.no_grad():
                kp = body25_points(fit_forward(), self.problem.points).double().numpy()
            kp_occ = marker_occlusion(self.problem, kp, sl, self.config.margin_m)
            kp_scale = torch.as_tensor(np.where(kp_occ, self.config.occluded_keypoint_weight, 1.0), dtype=torch.float32)
        error_m = None
        if self.config.reliability_scale_m is not None and unobserved.any():
            error_m = infill_reliability(self.infiller, m67, unobserved)
        weight = reliability_weight(error_m, self.config.reliability_scale_m, self.config.reliability_power)
        swing = None
        if self.config.clearance_m is not None:
            from lemo_phys.fit.terms.infill_clearance import FOOT_JOINTS

            feet = out.joints[:, list(FOOT_JOINTS)].double().numpy()
            swing = torch.as_tensor(swing_frames(feet, res.contacts, self.problem.obs.fps, self.config.swing_speed_m_per_s))
        entry_weight, gated = None, np.zeros(2, bool)
        if self.config.foot_gate_speed_m_per_s is not None:
            gated = walking_feet(m67, self.problem.obs.fps, self.config.foot_gate_speed_m_per_s)
            entry_weight = foot_gate_weights(gated, len(m67), self.config.foot_gate_weight, self.config.foot_gate_markers)
        depth_exclude = None
        if self.config.depth_exclude_radius_m is not None and unobserved.any():
            surface = fit_forward().vertices[:, self.problem.points.surface].double().numpy()
            depth_exclude = torch.as_tensor(depth_exclusion(surface, m67, unobserved, self.config.depth_exclude_radius_m))
        self.stats.append({"window": w.index, "occluded_fraction": float(occ67.mean()), "infilled_fraction": float(unobserved.mean()),
                           "probe_error_m": error_m, "marker_weight": weight, "end_fraction": float(ends.mean()),
                           "infiller_hidden_fraction": float(hidden_in.mean()),
                           "gated_feet": [bool(g) for g in gated],
                           "depth_excluded_fraction": 0.0 if depth_exclude is None else float(depth_exclude.float().mean())})  # fmt: skip
        log.info("%s stage 3 window %d: %.1f%% of markers occluded, %.1f%% infilled, E_infill factor %.2f", self.problem.obs.name, w.index,
                 100 * occ67.mean(), 100 * unobserved.mean(), weight)  # fmt: skip
        return InfillTargets(
            markers67=torch.as_tensor(np.asarray(res.markers), dtype=torch.float32),
            occluded=torch.as_tensor(unobserved),
            contacts=torch.as_tensor(np.asarray(res.contacts)),
            speed_m_per_s=self.config.contact_speed_m_per_s,
            keypoint_scale=kp_scale,
            hold_distance_m=self.config.hold_distance_m,
            marker_weight=weight,
            swing=swing,
            clearance_m=self.config.clearance_m,
            entry_weight=None if entry_weight is None else torch.as_tensor(entry_weight),
            depth_exclude=depth_exclude,
        )
