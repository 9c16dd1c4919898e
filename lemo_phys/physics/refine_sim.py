"""Refinement against the MuJoCo simulation: the motion is fitted to what a simulated body performs.

:func:`refine_against_simulation` alternates tracking in MuJoCo and a kinematic fit:

1. **Track** the current motion in the scene (:func:`lemo_phys.physics.tracking_mpc.track_motion_mpc`,
   sampling MPC with the dead-band root residual, or the feed-forward tracker
   :func:`lemo_phys.physics.tracking.track_motion`). The simulated trajectory is physically valid
   up to the residual root wrench, which is reported.
2. **Fit** the body parameters (torch, Adam; :func:`lemo_phys.physics.refine.refine_motion` with
   its proxy dynamics terms -- ``flight``, ``balance`` -- off) to the *input* motion's data and to
   what the simulation achieved where it matters physically:

   ====================  ================================================================  ======
   term                  definition (means over frames)                                      scale
   ====================  ================================================================  ======
   ``joints``            squared joint distance to the input motion (Stage 3: its joints)    1 cm
   ``pose``              squared change of the axis-angle parameters from the input          1 rad
   ``smooth``            LEMO's learned ``E_smooth`` of the 81 markers                       0.1
   ``infilled``          joints towards an infilled motion's joints (when given)             1 cm
   ``keypoints``         a user 2-D keypoint term (when given)                               as given
   ``reproject``,        the recording's BODY_25 keypoints through the fit's camera and its  5 px,
   ``depth``             person point cloud (``observations``, when given;                   2 cm
                         :mod:`lemo_phys.physics.refine_observations`)
   ``contact``           enforced foot contacts: the simulated body's (heel/toe patch within   1 cm
                         ``sim_contact_height_m`` of the surface and slow, or LEMO's marker
                         rule) combined with the input's labels (``contacts``: either, both,
                         simulation only), OR refine_motion's patch rule on the input: the
                         lowest patch vertex on the surface; with ``contact_gap_max_s`` a
                         short gap of a planted patch closed (``refine_contacts``)
   ``slide``             those contacts in consecutive frames: horizontal patch velocity     5 cm/s
   ``penetration``       body vertices inside the scene SDF / below the floor (saturating)   5 mm
   ``accel``             joint accelerations (second differences)                            10 m/s^2
   ``dynamics``          the high-pass part of the tracked joints' trajectories (``x - G x``,  1 cm
                         ``G`` a Gaussian low-pass of ``highpass_sigma_s``) equal to the
                         simulated body's: the observations decide the slow path, MuJoCo's
                         dynamics its accelerations
   ``ghost``             joint accelerations at the frames where the previous round's        1 m/s^2
                         motion needs a ghost force (the ghost-force check's series,
                         spread +-3 frames; off by default, ``w_ghost`` 0)
   ``sole_slide``        where the skating check puts a foot on the surface (previous        5 cm/s
                         round's motion): horizontal speed of its slower sole patch
   ``flat_foot``         with ``flat_foot_speed_m_per_s``: a still foot with a patch         1 cm
                         enforced (or a closed contact gap) gets heel and toe enforced, and
                         both patches' lowest vertices held on the surface
                         (:mod:`lemo_phys.physics.refine_stance`)
   ``com_support``       with ``w_com_support``: in the previous round's quasi-static (or     2 cm
                         slow) frames, the centre of mass outside the hull of the enforced
                         patches (:mod:`lemo_phys.physics.refine_stance`)
   ``still_accel``       the update's joint accelerations (``still_accel_update``) where the    1 m/s^2
                         previous round's centre of mass is slow
                         (:mod:`lemo_phys.physics.refine_stance`; weight 30)
   ``still_anchor``      the head's and the arms' world positions held at the input's where     1 cm
                         the previous round's centre of mass is slow (weight 10)
   ====================  ================================================================  ======

   With ``float_lower_max_m`` the input is first lowered as a whole by its enforced foot patches'
   median hover (:mod:`lemo_phys.physics.refine_height`); the data terms then measure the distance
   to the lowered input.

3. **Judge** every round with MuJoCo: the kinematic checks (:func:`lemo_phys.physics.human.check_human_motion`:
   replay, inverse dynamics, contact QP) and the tracking of the new motion (its residual). The
   result is the round with the fewest failed checks (a fall in the MPC counted as one more, or
   with ``fall_counts_as_check`` False only as the next key), then the smallest mean residual
   (:func:`select_round`; the input, round 0, is a candidate: refinement never returns a motion the
   checks judge worse).

Outputs: :class:`SimRefineResult` (refined motion in the project's motion record, its simulated
counterpart, per-round residual / tracking error / check summaries, seconds);
:func:`write_refined` writes ``refined.npz`` and ``refined_simulated.npz`` (atomic writes).

Conventions: world z-up, metres, seconds, newtons; residual force in body weights (m g).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS
from lemo_phys.errors import ConfigError, InputFileError, OptionError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.physics.human import HumanWorld, PipelineConfig, check_human_motion
from lemo_phys.physics.qpos import motion_to_qpos, qpos_to_motion, qpos_to_params
from lemo_phys.physics.refine import RefineConfig, _contact_labels, _patches, refine_motion, scene_distance
from lemo_phys.physics.refine_contacts import fill_contact_gaps, flat_foot_frames, flat_patch_mask
from lemo_phys.physics.refine_height import float_offset_m, lower_motion
from lemo_phys.physics.refine_stance import balance_term, flat_foot_term, patch_lows_centroids, STILL_ANCHOR_JOINTS, still_accel_term, still_anchor_term
from lemo_phys.physics.tracking import TrackingControlConfig, TrackingResult, track_motion, write_simulated_npz
from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, track_motion_mpc

if TYPE_CHECKING:
    from lemo_phys.body.model import BodyModel, BodyOutput, BodyParams
    from lemo_phys.physics.checks import CheckResult
    from lemo_phys.physics.refine_observations import RecordingTerms
    from lemo_phys.priors.smoothness import SmoothnessPrior
    from lemo_phys.scene.mesh import SceneMesh

log = logging.getLogger(__name__)

#: trackers :func:`refine_against_simulation` can use
CONTROLLERS: tuple[str, ...] = ("mpc", "feedforward")
#: how :func:`select_round` breaks a tie in failed checks: the smaller mean residual; the earlier
#: round; the earlier round among rounds that pass every check, else the smaller residual
ROUND_TIE_BREAKS: tuple[str, ...] = ("residual", "earliest", "input-if-plausible")
#: the frames of the ``com_support`` term: the balance check's quasi-static frames, or those and the slow ones
COM_SUPPORT_FRAMES: tuple[str, ...] = ("quasi", "slow")
#: which foot contacts the fit enforces: the simulated body's, those it shares with the input's
#: labels, or either's
CONTACT_SOURCES: tuple[str, ...] = ("simulation", "both", "either")


def _fit_defaults() -> RefineConfig:
    """The kinematic fit's terms: today's refinement without its proxy dynamics (flight, COM
    balance), a smaller step and more iterations (Adam's intermediate iterates carry per-frame
    jitter that raises PSKL), the update confined to cubic B-splines with a knot every 3 frames (no
    10-15 Hz motion added) and the acceleration term at 3x (tuning suite, ``docs/physics_refine.md``
    round 3)."""
    return RefineConfig(w_flight=0.0, w_balance=0.0, iterations=100, lr=0.002, update_basis="bspline", update_knot_frames=3.0, w_accel=3.0)


@dataclass(frozen=True)
class SimRefineConfig:
    """Options of :func:`refine_against_simulation` (module doc; defaults chosen on the tuning
    recording of ``scripts/bench_refine.py``, see ``docs/physics_refine.md``).

    Attributes:
        controller: "mpc" (sampling MPC, dead-band root residual) or "feedforward".
        rounds: fit-and-track rounds after the first tracking (0: track only; the result is
            then the input and its simulation).
        fit: the kinematic fit's weights and optimiser (``RefineConfig``; ``floor_z`` is set
            from ``floor_z_m``).
        w_dynamics: weight of the ``dynamics`` term (dimensionless).
        dynamics_scale_m: its scale, m.
        highpass_sigma_s: standard deviation of the Gaussian low-pass whose residual is the
            high-pass part, s.
        dynamics_joints: body-model joint indices the ``dynamics`` term acts on (0 = pelvis);
            empty: all 22.
        contacts: the foot contacts the fit enforces (``contact`` and ``slide`` terms):
            "simulation" (the simulated body's), "both" (the simulated body's that the input's
            labels claim too) or "either" (the union).
        sim_contact_height_m: a simulated foot patch is in contact when its lowest vertex is
            closer than this to the surface (and slower than ``fit.contact_rule_speed``), or by
            LEMO's marker rule, m.
        w_ghost: weight of the ``ghost`` term (0, the default: off; the rule fixed before the
            tuning runs adopted no weight, and on the test suite 1 with a +-3-frame spread passed
            the ghost-force check at +20-52 % PSKL-J, ``docs/physics_refine.md``): joint accelerations at the frames where
            the previous round's motion needs a ghost force (the ghost-force check's unsmoothed
            series, MuJoCo inverse dynamics and the friction-cone QP), each frame weighted by
            ``max(0, (ghost - its median) / max_peak_ghost_force - ghost_onset)`` spread over
            +-``ghost_spread_frames``.
        ghost_accel_scale_m_per_s2: its scale, m/s^2.
        ghost_onset: ghost force, as a fraction of the check's peak limit, where the term starts.
        ghost_spread_frames: frames on either side of a marked frame that get its weight (a
            rolling maximum): the acceleration a jump needs is spread over that many frames
            instead of being pushed into the first unweighted neighbour.
        w_sole_slide: weight of the ``sole_slide`` term (0: off): at the frames where the skating
            check of the previous round's motion finds a foot on the surface (its
            ``foot_in_contact`` series, consecutive frames), the horizontal speed of that foot's
            slower sole patch (heel or toe centroid: the check's "slowest on-surface site").
        sole_slide_scale_m_per_s: its scale, m/s.
        contact_gap_max_s: contact-set continuity (:func:`lemo_phys.physics.refine_contacts.fill_contact_gaps`):
            a gap in a foot patch's enforced contacts (simulation and input labels) that lasts at
            most this long is closed when the input's patch neither travels nor rises during it,
            s (0: off).
        contact_gap_travel_m: the largest horizontal travel of the input's patch centroid over
            such a gap, m.
        contact_gap_rise_m: the largest rise of the input's patch (its lowest point) during the
            gap above the contact frames around it, m.
        flat_foot_speed_m_per_s: flat-foot stance
            (:func:`lemo_phys.physics.refine_contacts.flat_foot_contacts`): where a foot of the
            input is slower than this (the faster of its heel and toe centroids, smoothed over
            ``flat_foot_smooth_s``) and one of its patches is enforced, both are enforced and the
            ``flat_foot`` term holds both on the surface, m/s (0: off). The defaults of this and
            of the contact gaps, ``flat_foot_closed_gaps``, ``flat_foot_slow_com`` and
            ``com_support`` were chosen together (``docs/physics_refine.md``, round 5).
        flat_foot_smooth_s: the window of that speed, s.
        flat_foot_closed_gaps: the frames of a foot whose patch had a contact gap closed
            (``contact_gap_max_s``: the foot neither travelled nor rose) are flat-foot stance too
            (without ``flat_foot_slow_com`` this can put a rolling foot's heel down in a short toe
            gap of a walk).
        flat_foot_slow_com: flat-foot stance only in frames where the previous round's centre of
            mass is slower horizontally than the balance check's ``quasi_static_speed`` (standing,
            not walking).
        w_flat_foot: weight of the ``flat_foot`` term (:mod:`lemo_phys.physics.refine_stance`:
            squared height of those patches' lowest vertices above the contact clearance, scale
            1 cm), on top of the ``contact`` term the frames join.
        w_com_support: weight of the ``com_support`` term (:mod:`lemo_phys.physics.refine_stance`;
            0: off): in the previous round's quasi-static frames of the balance check, the centre
            of mass (the fit's vertex-mean proxy corrected to MuJoCo's on the previous round's
            motion) outside the hull of the enforced patches' centroids by more than
            ``com_support_margin_m``, squared, scale 2 cm.
        com_support_margin_m: that margin, m (default the balance check's ``balance_margin``,
            3 cm, on a hull of patch centroids that lies inside the check's hull of sole sites
            and contact points).
        com_support_frames: the frames of the ``com_support`` term: "quasi" (the balance check's
            quasi-static frames of the previous round's motion) or "slow" (those, and every frame
            where that motion's centre of mass is slower horizontally than the check's
            ``quasi_static_speed``: the check's acceleration limit misses a jittery input's
            standing frames, which the refined motion, smoother, turns quasi-static).
        w_still_accel: weight of the ``still_accel`` term (:mod:`lemo_phys.physics.refine_stance`;
            0: off): squared joint accelerations at the frames where the previous round's centre
            of mass is slower than the balance check's ``quasi_static_speed`` (the body stands).
            Default 30, with ``still_accel_update`` (chosen in round 6 of
            ``docs/physics_refine.md``).
        still_accel_scale_m_per_s2: its scale, m/s^2.
        still_accel_update: the ``still_accel`` term on the accelerations of the update (the
            difference to the data terms' input) instead of the motion's own: where the body
            stands the fit may move it only smoothly, and the input's own accelerations are left.
        w_still_anchor: weight of the ``still_anchor`` term (:mod:`lemo_phys.physics.refine_stance`;
            0: off; the default's choice: ``docs/physics_refine.md``): at the same standing frames
            as ``still_accel``, squared world displacement of the ``still_anchor_joints`` from the
            data terms' input, mean over those joints and frames, scale ``still_anchor_scale_m``:
            a hovering standing body is brought down by its legs and pelvis while the upper body
            stays where the input has it.
        still_anchor_joints: body-model joint names of that term (names the model lacks are
            skipped; default the head and the arms, ``refine_stance.STILL_ANCHOR_JOINTS``).
        still_anchor_scale_m: its scale, m.
        float_lower_max_m: a floating input lowered as a whole before the first fit
            (:mod:`lemo_phys.physics.refine_height`): the input -- the data terms' target and the
            fit's start -- is moved down by the median height of its enforced foot patches
            (round 1's contacts) above the contact clearance, at most this much, m (0: off).
        fall_counts_as_check: whether a round whose tracking fell in the MPC counts as one more
            failed check when the rounds are ranked (:func:`select_round`). True: a round must be
            both judged plausible by the report's checks and trackable; False: the report's checks
            alone decide, the fall only breaks ties (after the check count, before the residual).
        round_tie_break: among rounds with equally many failed checks (and falls): "residual"
            (the smallest mean residual force of its tracking), "earliest" (the round closest to
            the input) or "input-if-plausible" (the default: "earliest" among rounds that pass
            every check -- a motion the checks already pass is returned unchanged -- and
            "residual" among rounds that fail as many checks, e.g. one that trades floating for a
            marginal ghost force; compared in ``docs/physics_refine.md``, round 4).
        mpc: the MPC tracker's options (its floor height is set from ``floor_z_m``).
        feedforward: the feed-forward tracker's options (idem).
        floor_z_m: floor height, m.
    """

    controller: str = "mpc"
    rounds: int = 1
    fit: RefineConfig = field(default_factory=_fit_defaults)
    w_dynamics: float = 0.3
    dynamics_scale_m: float = 0.01
    highpass_sigma_s: float = 0.1
    dynamics_joints: tuple[int, ...] = ()
    contacts: str = "either"
    sim_contact_height_m: float = 0.03
    w_ghost: float = 0.0
    ghost_accel_scale_m_per_s2: float = 1.0
    ghost_onset: float = 0.5
    ghost_spread_frames: int = 3
    w_sole_slide: float = 1.0
    sole_slide_scale_m_per_s: float = 0.05
    contact_gap_max_s: float = 1.0
    contact_gap_travel_m: float = 0.2
    contact_gap_rise_m: float = 0.05
    flat_foot_speed_m_per_s: float = 0.15
    flat_foot_smooth_s: float = 0.3
    flat_foot_closed_gaps: bool = True
    flat_foot_slow_com: bool = True
    w_flat_foot: float = 10.0
    w_com_support: float = 1.0
    com_support_margin_m: float = 0.03
    com_support_frames: str = "slow"
    w_still_accel: float = 30.0
    still_accel_scale_m_per_s2: float = 1.0
    still_accel_update: bool = True
    w_still_anchor: float = 10.0
    still_anchor_joints: tuple[str, ...] = STILL_ANCHOR_JOINTS
    still_anchor_scale_m: float = 0.01
    float_lower_max_m: float = 0.0
    fall_counts_as_check: bool = True
    round_tie_break: str = "input-if-plausible"
    mpc: MpcTrackingConfig = field(default_factory=MpcTrackingConfig)
    feedforward: TrackingControlConfig = field(default_factory=lambda: TrackingControlConfig(root_tolerance_m=0.05, root_tolerance_rad=0.2))
    floor_z_m: float = 0.0

    def __post_init__(self) -> None:
        if self.contacts not in CONTACT_SOURCES:
            raise ConfigError(f"SimRefineConfig.contacts must be one of {', '.join(CONTACT_SOURCES)}, got {self.contacts!r}")
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"SimRefineConfig.controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if not (isinstance(self.rounds, int) and self.rounds >= 0):
            raise ConfigError(f"SimRefineConfig.rounds must be an integer >= 0, got {self.rounds!r}")
        for name in ("w_dynamics", "dynamics_scale_m", "highpass_sigma_s", "floor_z_m", "sim_contact_height_m", "w_ghost",
                     "ghost_accel_scale_m_per_s2", "ghost_onset", "w_sole_slide", "sole_slide_scale_m_per_s",
                     "contact_gap_max_s", "contact_gap_travel_m", "contact_gap_rise_m", "flat_foot_speed_m_per_s", "flat_foot_smooth_s",
                     "w_flat_foot", "w_com_support", "com_support_margin_m", "float_lower_max_m", "w_still_accel", "still_accel_scale_m_per_s2",
                     "w_still_anchor", "still_anchor_scale_m"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError(f"SimRefineConfig.{name} must be a finite number, got {v!r}")
        for name in ("w_dynamics", "dynamics_scale_m", "highpass_sigma_s", "w_ghost", "ghost_accel_scale_m_per_s2", "ghost_onset",
                     "w_sole_slide", "sole_slide_scale_m_per_s", "contact_gap_max_s", "contact_gap_travel_m", "contact_gap_rise_m",
                     "flat_foot_speed_m_per_s", "flat_foot_smooth_s", "w_flat_foot", "w_com_support", "com_support_margin_m",
                     "float_lower_max_m", "w_still_accel", "still_accel_scale_m_per_s2", "w_still_anchor", "still_anchor_scale_m"):  # fmt: skip
            if getattr(self, name) < 0 or (name in ("dynamics_scale_m", "highpass_sigma_s", "ghost_accel_scale_m_per_s2", "sole_slide_scale_m_per_s",
                                                    "flat_foot_smooth_s", "still_accel_scale_m_per_s2", "still_anchor_scale_m")
                                           and getattr(self, name) == 0):  # fmt: skip
                raise ConfigError(f"SimRefineConfig.{name} must be > 0 (weights and ghost_onset >= 0), got {getattr(self, name)!r}")
        if self.com_support_frames not in COM_SUPPORT_FRAMES:
            raise ConfigError(f"SimRefineConfig.com_support_frames must be one of {', '.join(COM_SUPPORT_FRAMES)}, got {self.com_support_frames!r}")
        if self.round_tie_break not in ROUND_TIE_BREAKS:
            raise ConfigError(f"SimRefineConfig.round_tie_break must be one of {', '.join(ROUND_TIE_BREAKS)}, got {self.round_tie_break!r}")
        for name in ("flat_foot_closed_gaps", "flat_foot_slow_com", "still_accel_update"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"SimRefineConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.fall_counts_as_check, bool):
            raise ConfigError(f"SimRefineConfig.fall_counts_as_check must be a bool, got {self.fall_counts_as_check!r}")
        if not (isinstance(self.ghost_spread_frames, int) and self.ghost_spread_frames >= 0):
            raise ConfigError(f"SimRefineConfig.ghost_spread_frames must be an integer >= 0, got {self.ghost_spread_frames!r}")
        if any(not (0 <= j < 22) for j in self.dynamics_joints):
            raise ConfigError(f"SimRefineConfig.dynamics_joints must be joint indices 0..21, got {self.dynamics_joints!r}")

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {k: getattr(self, k) for k in ("controller", "rounds", "w_dynamics", "dynamics_scale_m", "highpass_sigma_s",
                                                          "contacts", "sim_contact_height_m", "floor_z_m", "w_ghost",
                                                          "ghost_accel_scale_m_per_s2", "ghost_onset", "ghost_spread_frames",
                                                          "w_sole_slide", "sole_slide_scale_m_per_s", "contact_gap_max_s",
                                                          "contact_gap_travel_m", "contact_gap_rise_m", "flat_foot_speed_m_per_s",
                                                          "flat_foot_smooth_s", "flat_foot_closed_gaps", "flat_foot_slow_com", "w_flat_foot", "w_com_support",
                                                          "com_support_margin_m", "com_support_frames", "float_lower_max_m", "w_still_accel",
                                                          "still_accel_scale_m_per_s2", "still_accel_update", "w_still_anchor", "still_anchor_scale_m",
                                                          "fall_counts_as_check",
                                                          "round_tie_break")}  # fmt: skip
        d["dynamics_joints"] = list(self.dynamics_joints)
        d["still_anchor_joints"] = list(self.still_anchor_joints)
        d["fit"] = dataclasses.asdict(self.fit)
        d["tracker"] = self.mpc.to_json() if self.controller == "mpc" else self.feedforward.to_json()
        return d


def default_config() -> SimRefineConfig:
    """The defaults (see ``docs/physics_refine.md``)."""
    return SimRefineConfig()


@dataclass
class SimRefineResult:
    """Outcome of :func:`refine_against_simulation`.

    Attributes:
        motion: the refined motion (project motion record: parameters, joints, markers, the
            enforced foot contacts).
        simulated: the tracking of ``motion`` in MuJoCo (its ``qpos`` is the trajectory the
            simulated body performed; residual, torques, fall).
        rounds: per round (0 = the input): ``round``, ``tracking`` (the tracker's summary:
            mean joint error m, residual force m g, fall), ``checks_passed`` (per judged check),
            ``failed`` (names), ``headline``, ``fit`` (the fit's terms before/after; rounds >= 1),
            ``seconds``.
        chosen: the round returned.
        seconds: wall time, s.
        config: the options used.
        checks: the kinematic checks of ``motion`` (the chosen round's).
        round_motions: the motion of every round (index = round; 0 is the input).
    """

    motion: AmassMotion
    simulated: TrackingResult
    rounds: list[dict[str, Any]]
    chosen: int
    seconds: float
    config: SimRefineConfig
    checks: CheckResult | None = field(default=None, repr=False)
    round_motions: list[AmassMotion] = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the chosen round, per-round numbers, the simulation's summary, seconds."""
        return {
            "method": "sim",
            "chosen_round": self.chosen,
            "seconds": self.seconds,
            "rounds": list(self.rounds),
            "simulated": self.simulated.summary(),
            "config": self.config.to_json(),
        }


def lowpass_matrix(n_frames: int, sigma_frames: float) -> np.ndarray:
    """``(T, T)`` Gaussian low-pass ``G`` (rows sum to 1; renormalised at the ends, so a
    constant and, away from the ends, a line pass unchanged)."""
    t = np.arange(n_frames, dtype=np.float64)
    G = np.exp(-0.5 * ((t[:, None] - t[None, :]) / max(sigma_frames, 1e-6)) ** 2)
    return G / G.sum(axis=1, keepdims=True)


def highpass(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """``x - G x`` over the first axis (:func:`lowpass_matrix`)."""
    G = lowpass_matrix(x.shape[0], sigma_frames)
    return x - np.tensordot(G, x, axes=(1, 0))


def _track(world: HumanWorld, motion: AmassMotion, body: BodyModel, cfg: SimRefineConfig) -> TrackingResult:
    qpos = motion_to_qpos(world.humanoid, motion, body)
    if cfg.controller == "mpc":
        return track_motion_mpc(world.model, qpos, motion.fps, cfg.mpc.with_floor_z(cfg.floor_z_m))
    return track_motion(world.model, qpos, motion.fps, dataclasses.replace(cfg.feedforward, floor_z_m=cfg.floor_z_m))


def _simulated_joints_contacts(world: HumanWorld, sim: TrackingResult, body: BodyModel, scene, cfg: SimRefineConfig, fps: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Joints ``(n, 22, 3)`` of the simulated body (frames before a fall), its foot contacts
    ``(n, 4)`` (LEMO order; the refinement's patch rule or LEMO's marker rule on the simulated
    body) and ``n``."""
    n = sim.valid_frames()
    q = sim.qpos[:n, : world.humanoid.nq]
    m_sim = qpos_to_motion(world.humanoid, q, fps, body, floor_z=cfg.floor_z_m)
    params = qpos_to_params(world.humanoid, q, dtype=getattr(body, "dtype", torch.float32))
    fit = dataclasses.replace(cfg.fit, floor_z=cfg.floor_z_m, contact_rule_height=cfg.sim_contact_height_m)
    cent, low = _patch_stats(body, params, scene_distance(scene, fit).distance)
    labels = _contact_labels(m_sim, low, cent, fit)
    return np.asarray(m_sim.joints, np.float64), labels, n


def _patch_stats(body: BodyModel, params: BodyParams, dist: Callable[[torch.Tensor], torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and foot patch (LEMO order): the patch centroid ``(T, 4, 3)`` m and the
    distance of its lowest vertex to the surface ``(T, 4)`` m (``dist``: points -> signed
    distance, m), in the body model's dtype."""
    patches = _patches(body)
    with torch.no_grad():
        v = body(params, vertex_ids=np.concatenate(patches)).vertices
        low, cent = patch_lows_centroids(v, 0, [len(p) for p in patches], dist)
    return cent.numpy(), low.numpy()


def _input_patches(motion: AmassMotion, body: BodyModel, scene, cfg: SimRefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """The input motion's foot patches: centroids ``(T, 4, 3)`` and the distance of each patch's
    lowest vertex to the surface ``(T, 4)``, m (LEMO order)."""
    from lemo_phys.io.motion import motion_params

    dist = scene_distance(scene, dataclasses.replace(cfg.fit, floor_z=cfg.floor_z_m)).distance
    cent, low = _patch_stats(body, motion_params(motion, body), dist)
    return cent.astype(np.float64), low.astype(np.float64)


def _slow_frames(checks: CheckResult, pcfg: PipelineConfig, fps: float) -> np.ndarray | None:
    """``(T,)`` bool: frames where the checked motion's centre of mass (the balance check's
    ``com_m``) is slower horizontally than the check's ``quasi_static_speed`` (its Savitzky-Golay
    velocity over ``smooth_window_s``); None without that series."""
    from lemo_phys.physics.checks.replay import smooth_derivative

    com = checks.series.get("com_m")
    if com is None:
        return None
    vel = smooth_derivative(np.asarray(com, np.float64), fps, pcfg.checks.smooth_window_s, 1)
    return np.linalg.norm(vel[:, :2], axis=1) < pcfg.checks.quasi_static_speed


def _com_proxy(motion: AmassMotion, body: BodyModel, n_sample: int, stride: int) -> np.ndarray:
    """``(T, 3)`` the fit's centre-of-mass proxy of ``motion``: the mean of its sampled vertices
    (every ``stride``-th, as :func:`lemo_phys.physics.refine.refine_motion` samples them), m."""
    from lemo_phys.io.motion import motion_params

    with torch.no_grad():
        v = body(motion_params(motion, body), vertex_ids=np.arange(0, body.num_vertices, max(1, stride))[:n_sample]).vertices
    return v.mean(dim=1).double().numpy()


def _dynamics_term(target_hp: np.ndarray, valid: np.ndarray, cfg: SimRefineConfig, fps: float) -> Callable[[BodyOutput, int, int], dict[str, tuple[float, torch.Tensor]]]:
    """The ``dynamics`` term: high-pass joints of the chunk equal to the simulation's (``target_hp (T, J, 3)``, m)."""
    joints = list(cfg.dynamics_joints) or list(range(target_hp.shape[1]))
    sigma = cfg.highpass_sigma_s * fps

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        G = torch.as_tensor(lowpass_matrix(e - s, sigma), dtype=out.joints.dtype)
        x = out.joints[:, joints]
        hp = x - torch.einsum("ts,sjc->tjc", G, x)
        tgt = torch.as_tensor(highpass(target_hp[s:e], sigma)[:, joints], dtype=x.dtype)
        w = torch.as_tensor(valid[s:e], dtype=x.dtype)
        err = ((hp - tgt) ** 2).sum(-1).mean(-1)
        return {"dynamics": (cfg.w_dynamics, (w * err).sum() / w.sum().clamp_min(1.0) / cfg.dynamics_scale_m**2)}

    return term


def ghost_frame_weights(ghost_raw: np.ndarray, limit: float, onset: float, spread_frames: int = 1) -> np.ndarray:
    """``(T,)`` frame weights of the ``ghost`` term: ``max(0, (ghost - median ghost) / limit -
    onset)``, spread over +-``spread_frames`` by a rolling maximum (a central difference spans the
    neighbours). Bursts above the motion's own sustained level only: a motion that floats needs a
    ghost force in every frame, which the contact terms address, not smoother accelerations."""
    from scipy.ndimage import maximum_filter1d

    x = np.nan_to_num(np.asarray(ghost_raw, np.float64))
    g = np.clip((x - np.median(x)) / limit - onset, 0.0, None)
    return maximum_filter1d(g, size=2 * spread_frames + 1, mode="nearest") if spread_frames > 0 else g


def _ghost_term(weights: np.ndarray, cfg: SimRefineConfig, fps: float) -> Callable[[BodyOutput, int, int], dict[str, tuple[float, torch.Tensor]]]:
    """The ``ghost`` term: joint accelerations (second differences, m/s^2) at the frames
    ``weights (T,)`` marks, mean over joints, weighted sum over frames / sum of weights."""
    total = max(float(weights.sum()), 1e-9)

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        x = out.joints
        if e - s < 3:
            return {}
        acc2 = (((x[2:] - 2 * x[1:-1] + x[:-2]) * fps**2) ** 2).sum(-1).mean(-1)  # (T-2,) centred at s+1..e-2
        w = torch.as_tensor(weights[s + 1 : e - 1], dtype=x.dtype)
        return {"ghost": (cfg.w_ghost, (w * acc2).sum() / total / cfg.ghost_accel_scale_m_per_s2**2)}

    return term


def sole_contact_pairs(foot_in_contact: np.ndarray, feet: list[str]) -> np.ndarray:
    """``(T - 1, 2)`` bool, left/right foot: the skating check's foot on the surface in frames
    ``t`` and ``t + 1`` (``foot_in_contact (T, F)`` in the order of ``feet``; a foot the check
    does not name stays False)."""
    c = np.asarray(foot_in_contact, bool)
    out = np.zeros((c.shape[0] - 1, 2), bool)
    for j, side in enumerate(("left", "right")):
        if side in feet:
            f = feet.index(side)
            out[:, j] = c[1:, f] & c[:-1, f]
    return out


def _sole_term(pairs: np.ndarray, patch_sizes: list[int], n_after: int, cfg: SimRefineConfig, fps: float) -> Callable[[BodyOutput, int, int], dict[str, tuple[float, torch.Tensor]]]:
    """The ``sole_slide`` term: squared horizontal speed of each foot's slower sole patch (heel or
    toe centroid; patches in LEMO order L heel, R heel, L toe, R toe, evaluated as the vertices
    ``patch_sizes`` long that end ``n_after`` before the last) at the ``pairs (T - 1, 2)`` frames,
    summed over pairs / their count (whole motion), / scale^2."""
    total = max(int(pairs.sum()), 1)
    n_p = int(sum(patch_sizes))

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        if e - s < 2:
            return {}
        v = out.vertices[:, out.vertices.shape[1] - n_after - n_p : out.vertices.shape[1] - n_after]
        cents, off = [], 0
        for n in patch_sizes:
            cents.append(v[:, off : off + n].mean(dim=1))
            off += n
        c = torch.stack(cents, dim=1)  # (T, 4, 3)
        speed2 = (((c[1:, :, :2] - c[:-1, :, :2]) * fps) ** 2).sum(-1)  # (T-1, 4)
        foot = torch.stack([torch.minimum(speed2[:, 0], speed2[:, 2]), torch.minimum(speed2[:, 1], speed2[:, 3])], dim=1)
        m = torch.as_tensor(pairs[s : e - 1], dtype=foot.dtype)
        return {"sole_slide": (cfg.w_sole_slide, (m * foot).sum() / total / cfg.sole_slide_scale_m_per_s**2)}

    return term


def _combine(terms: list) -> Callable[[BodyOutput, int, int], dict[str, tuple[float, torch.Tensor]]] | None:
    """One extra-terms function from several (None entries skipped; None when none is left)."""
    live = [t for t in terms if t is not None]
    if not live:
        return None

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        d: dict[str, tuple[float, torch.Tensor]] = {}
        for t in live:
            d.update(t(out, s, e))
        return d

    return term


def _judge(motion: AmassMotion, scene_mesh, body, world: HumanWorld, checks: PipelineConfig, label: str) -> CheckResult:
    return check_human_motion(motion, scene_mesh, body=body, world=world, floor_z=world.floor_z, cfg=dataclasses.replace(checks, simulate=False), name=label)


def refine_against_simulation(
    motion: AmassMotion,
    body: BodyModel,
    world: HumanWorld,
    scene_mesh: SceneMesh | None = None,
    *,
    smoothness_prior: SmoothnessPrior | None = None,
    infilled: AmassMotion | None = None,
    keypoints: Callable[[BodyOutput], torch.Tensor] | None = None,
    observations: RecordingTerms | None = None,
    config: SimRefineConfig | None = None,
    checks: PipelineConfig | None = None,
    progress: bool = False,
) -> SimRefineResult:
    """Refine ``motion`` against the MuJoCo simulation (module doc).

    Args:
        motion: the fitted motion (e.g. Stage 3: its joints, markers and foot contacts are the
            data terms' targets and the input's claimed contacts).
        body: the body model it was fitted with.
        world: the compiled humanoid + scene world of the motion's body shape
            (:func:`lemo_phys.physics.human.build_human_world`).
        scene_mesh: the scene mesh (SDF of the fit's penetration/contact terms; None: floor only).
        smoothness_prior: the smoothness prior (None: the shipped one).
        infilled: optional infilled motion (same frames) whose joints are a further target.
        keypoints: optional 2-D keypoint term on chunk frames (``refine_motion``'s ``keypoints``).
        observations: the recording's 2-D keypoint (and depth) terms
            (:func:`lemo_phys.physics.refine_observations.recording_terms`), added to the fit
            of every round.
        config: options; None = :func:`default_config` with ``floor_z_m`` = the world's.
        checks: the checks that judge each round (None: the default ``PipelineConfig``).
        progress: tqdm bars of the fit.

    Returns:
        :class:`SimRefineResult`.

    Raises:
        InputFileError: a motion shorter than 3 frames; OptionError: a bad ``infilled``.
    """
    t0 = time.perf_counter()
    cfg = config if config is not None else dataclasses.replace(default_config(), floor_z_m=world.floor_z)
    pcfg = checks if checks is not None else PipelineConfig()
    if motion.n_frames < 3:
        raise InputFileError(f"refinement needs at least 3 frames, got {motion.n_frames}")
    if body.name != world.humanoid.body_model:
        raise OptionError(f"the motion's body model {body.name!r} is not the world's {world.humanoid.body_model!r}")
    if smoothness_prior is None and cfg.fit.w_smooth > 0:
        from lemo_phys.priors.smoothness import SmoothnessPrior

        smoothness_prior = SmoothnessPrior.load()
    fit = dataclasses.replace(cfg.fit, floor_z=cfg.floor_z_m)
    fps = float(motion.fps)
    T = motion.n_frames

    def evaluate(m: AmassMotion, r: int, sim: TrackingResult, t_round: float, fit_info: dict | None) -> dict[str, Any]:
        res = _judge(m, scene_mesh, body, world, pcfg, f"round{r}")
        tracked = sim.summary()
        row = {
            "round": r,
            "tracking": {k: tracked[k] for k in ("fell", "time_to_fall_s", "mean_joint_error_m", "median_residual_force_m_g",
                                                       "mean_residual_force_m_g", "p95_residual_force_m_g", "seconds")},  # fmt: skip
            "checks_passed": dict(res.passed),
            "failed": sorted(k for k, ok in res.passed.items() if not ok),
            "headline": res.headline(),
            "seconds": time.perf_counter() - t_round,
        }
        if fit_info is not None:
            row["fit"] = {"terms_before": fit_info["terms_before"], "terms_after": fit_info["terms_after"],
                          "mean_joint_displacement_m": fit_info["mean_joint_displacement_m"]}  # fmt: skip
        return row | {"_checks": res}

    t_round = time.perf_counter()
    sim = _track(world, motion, body, cfg)
    rows = [evaluate(motion, 0, sim, t_round, None)]
    candidates: list[tuple[AmassMotion, TrackingResult]] = [(motion, sim)]
    current = motion
    flat_on = cfg.flat_foot_speed_m_per_s > 0 or cfg.flat_foot_closed_gaps
    need_patches = cfg.contact_gap_max_s > 0 or flat_on or cfg.float_lower_max_m > 0
    in_patches = _input_patches(motion, body, scene_mesh, cfg) if need_patches and cfg.rounds > 0 else None
    data = motion  # the data terms' target: the input, or the input lowered as a whole (float_lower_max_m)
    offset_m = 0.0
    n_sample = len(range(0, body.num_vertices, max(1, fit.vertex_stride)))
    patch_sizes = [len(p) for p in _patches(body)]
    dist_fn = scene_distance(scene_mesh, fit).distance if flat_on and cfg.w_flat_foot > 0 else None
    for r in range(1, cfg.rounds + 1):
        t_round = time.perf_counter()
        sim_j, sim_c, n = _simulated_joints_contacts(world, sim, body, scene_mesh, cfg, fps)
        target = np.zeros((T, sim_j.shape[1], 3))
        target[:n] = sim_j
        target[n:] = sim_j[-1]  # after a fall: not used (weight 0)
        valid = np.zeros(T)
        valid[:n] = 1.0
        c = np.zeros((T, 4), dtype=bool)
        c[:n] = sim_c
        names = tuple(motion.contact_names or ())
        if cfg.contacts != "simulation" and motion.contacts is not None and set(FOOT_CONTACT_MARKERS) <= set(names):
            c_in = np.stack([np.asarray(motion.contacts[:, names.index(k)], bool) for k in FOOT_CONTACT_MARKERS], axis=1)
            c = (c & c_in) if cfg.contacts == "both" else (c | c_in)
        closed = np.zeros_like(c)
        if in_patches is not None and cfg.contact_gap_max_s > 0:
            c_gap = fill_contact_gaps(c, in_patches[0], in_patches[1], fps, max_gap_s=cfg.contact_gap_max_s,
                                      max_travel_m=cfg.contact_gap_travel_m, max_rise_m=cfg.contact_gap_rise_m)  # fmt: skip
            closed, c = c_gap & ~c, c_gap
        prev = rows[-1]["_checks"]  # the previous round's checks
        need_slow = (flat_on and cfg.flat_foot_slow_com) or (cfg.w_com_support > 0 and cfg.com_support_frames == "slow") or cfg.w_still_accel > 0 or cfg.w_still_anchor > 0
        slow = _slow_frames(prev, pcfg, fps) if need_slow else None
        flat_term = None
        if in_patches is not None and flat_on:
            feet = np.zeros((T, 2), dtype=bool)
            if cfg.flat_foot_speed_m_per_s > 0:
                feet = flat_foot_frames(c, in_patches[0], fps, max_speed_m_per_s=cfg.flat_foot_speed_m_per_s, smooth_s=cfg.flat_foot_smooth_s)
            if cfg.flat_foot_closed_gaps:
                feet |= closed[:, :2] | closed[:, 2:]  # a closed gap is a planted foot (it neither travelled nor rose)
            if cfg.flat_foot_slow_com:
                feet &= (slow if slow is not None else np.zeros(T, bool))[:, None]
            flat = flat_patch_mask(feet)
            c = c | flat
            if cfg.w_flat_foot > 0 and dist_fn is not None:
                flat_term = flat_foot_term(flat, cfg.w_flat_foot, n_sample, patch_sizes, dist_fn, fit.contact_clearance)
        support_term = None
        if cfg.w_com_support > 0:
            quasi, com_mj = prev.series.get("quasi_static"), prev.series.get("com_m")
            if quasi is not None and com_mj is not None and len(quasi) == T:
                com_mj = np.asarray(com_mj, np.float64)
                frames = np.asarray(quasi, bool)
                if cfg.com_support_frames == "slow" and slow is not None:
                    frames = frames | slow
                offset = com_mj - _com_proxy(current, body, n_sample, fit.vertex_stride)
                support_term = balance_term(frames, c, offset, cfg.w_com_support, n_sample, patch_sizes, cfg.com_support_margin_m)
        if r == 1 and cfg.float_lower_max_m > 0 and in_patches is not None:
            offset_m = float_offset_m(in_patches[1], c, fit.contact_clearance, cfg.float_lower_max_m)
            data, current = lower_motion(motion, offset_m), lower_motion(current, offset_m)
            if offset_m > 0:
                log.info("refinement: the input is lowered by %.1f cm (its enforced foot patches' median height)", 100 * offset_m)
        still = None
        if cfg.w_still_accel > 0 and slow is not None:
            ref_j = np.asarray(data.joints, np.float64) if cfg.still_accel_update else None
            still = still_accel_term(slow, cfg.w_still_accel, fps, cfg.still_accel_scale_m_per_s2, ref_j)
        anchor = None
        if cfg.w_still_anchor > 0 and slow is not None and slow.any():
            names_j = tuple(getattr(body, "joint_names", ()))
            ids = [names_j.index(n) + 1 for n in cfg.still_anchor_joints if n in names_j]  # body output joints: pelvis first
            if ids:
                anchor = still_anchor_term(slow, cfg.w_still_anchor, ids, np.asarray(data.joints, np.float64), cfg.still_anchor_scale_m)
        fit_input = dataclasses.replace(data, contacts=c, contact_names=tuple(FOOT_CONTACT_MARKERS))
        ghost = None
        if cfg.w_ghost > 0:
            series = prev.series.get("ghost_force_raw")
            if series is not None and len(series) == T:
                gw = ghost_frame_weights(series, pcfg.checks.max_peak_ghost_force, cfg.ghost_onset, cfg.ghost_spread_frames)
                ghost = _ghost_term(gw, cfg, fps) if gw.sum() > 0 else None
        sole, extra_ids = None, [] if observations is None else [np.asarray(observations.vertex_ids, np.int64).reshape(-1)]
        if cfg.w_sole_slide > 0:
            fic = prev.series.get("foot_in_contact")
            if fic is not None and len(fic) == T:
                pairs = sole_contact_pairs(fic, list(prev.details.get("feet") or []))
                if pairs.any():
                    patches = _patches(body)
                    sole = _sole_term(pairs, [len(p) for p in patches], sum(len(x) for x in extra_ids), cfg, fps)
                    extra_ids = [np.concatenate(patches)] + extra_ids  # observations read the last vertices
        extra = _combine([_dynamics_term(target, valid, cfg, fps) if cfg.w_dynamics > 0 else None, ghost, sole, flat_term, support_term, still, anchor, observations])
        refined, info = refine_motion(fit_input, body, scene_mesh, smoothness_prior=smoothness_prior if fit.w_smooth > 0 else False,
                                      infilled=infilled, keypoints=keypoints, cfg=fit, progress=progress, init=current,
                                      extra_terms=extra, extra_vertex_ids=np.concatenate(extra_ids) if extra_ids else None)  # fmt: skip
        keep = {k: v for k, v in (motion.extras or {}).items() if k == "frame_names"}  # which recording frames
        refined = dataclasses.replace(refined, extras=keep, source=motion.source)
        sim = _track(world, refined, body, cfg)
        rows.append(evaluate(refined, r, sim, t_round, info))
        if cfg.float_lower_max_m > 0:
            rows[-1]["float_offset_m"] = offset_m
        candidates.append((refined, sim))
        current = refined
        log.info("refinement round %d: %s; tracking %.1f cm, mean residual %.3f m g", r, rows[-1]["headline"],
                 100 * (rows[-1]["tracking"]["mean_joint_error_m"] or float("nan")), rows[-1]["tracking"]["mean_residual_force_m_g"] or float("nan"))  # fmt: skip

    chosen = select_round(rows, fall_counts_as_check=cfg.fall_counts_as_check, tie_break=cfg.round_tie_break)
    checks_chosen = rows[chosen]["_checks"]
    for row in rows:
        row.pop("_checks")
    m_out, sim_out = candidates[chosen]
    return SimRefineResult(m_out, sim_out, rows, chosen, time.perf_counter() - t0, cfg, checks_chosen, [m for m, _ in candidates])


def select_round(rows: list[dict[str, Any]], *, fall_counts_as_check: bool = True, tie_break: str = "residual") -> int:
    """Index of the round to return: the fewest failed report checks (``row["failed"]``), with a
    tracking fall (``row["tracking"]["fell"]``) counted as one more failed check when
    ``fall_counts_as_check``, else used as the next key; then (``tie_break`` "residual", or
    "input-if-plausible" among rounds that fail a check or fell) the smallest mean residual force
    (``row["tracking"]["mean_residual_force_m_g"]``; None ranks last); then the earliest round."""
    if tie_break not in ROUND_TIE_BREAKS:
        raise ValueError(f"tie_break must be one of {ROUND_TIE_BREAKS}, got {tie_break!r}")

    def rank(i: int) -> tuple[float, float, float]:
        tr = rows[i]["tracking"]
        fell = 1.0 if tr.get("fell") else 0.0
        resid = tr.get("mean_residual_force_m_g")
        n_failed = float(len(rows[i]["failed"]))
        key = (n_failed + fell, 0.0) if fall_counts_as_check else (n_failed, fell)
        if tie_break == "earliest" or (tie_break == "input-if-plausible" and key == (0.0, 0.0)):
            return (*key, 0.0)
        return (*key, float("inf") if resid is None else float(resid))

    return min(range(len(rows)), key=rank)


def write_refined(out_dir: str | Path, result: SimRefineResult, world: HumanWorld, body: BodyModel | None = None) -> tuple[Path, Path]:
    """Write ``refined.npz`` (the refined motion) and ``refined_simulated.npz`` (its simulated
    counterpart, :func:`lemo_phys.physics.tracking.write_simulated_npz`) into ``out_dir``; atomic."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    a = write_motion_npz(out / "refined.npz", result.motion)
    b = write_simulated_npz(out / "refined_simulated.npz", world.humanoid, result.simulated, body, floor_z=world.floor_z)
    return a, b
