"""Thresholds and options of the physics checks, one documented field each.

Every field says which check reads it and its unit. The defaults were chosen on the
validation split of the check benchmark (``scripts/bench_checks.py``, clean and corrupted
clips; ``docs/physics_checks.md`` gives the table and the reasons) and reported on the test
split, which no setting was chosen on.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

#: the checks, in report order (``tracking`` is judged only with ``CheckConfig.judge_tracking``)
CHECK_NAMES: tuple[str, ...] = ("penetration", "ghost_force", "skating", "floating", "balance", "tracking")

#: conventions written into every result
CONVENTIONS: dict[str, str] = {
    "up": "z",
    "units": "metres, seconds, newtons",
    "quaternion_order": "wxyz",
    "qpos_layout": "MuJoCo: free root xyz (m) + root quaternion wxyz, then joints",
    "ghost_force": "root force residual / (m g), dimensionless",
}


#: fields whose ``inf`` means "not a criterion"
_MAY_BE_INF = ("max_tracking_support_sink", "max_tracking_support_slip", "max_tracking_root_error", "max_tracking_root_jump",
               "max_tracking_contact_drift", "max_tracking_residual_peak", "max_tracking_stance_gap",
               "max_tracking_stance_glide")


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds and options of :func:`lemo_phys.physics.checks.check_motion`."""

    # --- shared replay
    #: friction coefficient of the contact cones (ghost force), dimensionless
    mu: float = 0.8
    #: friction-pyramid edges (ghost force)
    cone_facets: int = 4
    #: body-environment pairs closer than this are active contacts (ghost force QP, support), m
    contact_margin: float = 0.02
    #: Savitzky-Golay window for velocity/acceleration, s (odd frame count, >= 5)
    smooth_window_s: float = 0.2
    #: CasADi conic plugin for the per-frame contact QP ("daqp", "osqp", "proxqp", "qrqp")
    qp_solver: str = "daqp"
    #: at most this many contacts per (body part, scene geom) pair enter the QP
    max_contacts_per_pair: int = 4
    #: ... and at most this many in all per frame (the closest; the QP stays small)
    max_contacts_qp: int = 24
    #: Tikhonov weight on contact forces (body-weight units)
    qp_reg: float = 1e-4
    #: ray start above each contact site for its height query, m
    ray_lift: float = 0.1
    # --- penetration
    #: pass: mean over frames in contact of the per-frame deepest penetration <=, m
    max_mean_penetration: float = 0.02
    #: pass: deepest penetration over all frames <=, m
    max_penetration: float = 0.05
    #: also report robot-robot contacts the model allows as self-penetration
    self_penetration: bool = False
    # --- ghost force
    #: pass: median ghost force (root force residual / m g) <=
    max_median_ghost_force: float = 0.15
    #: pass: median ghost torque / (m g) <=, m
    max_median_ghost_torque: float = 0.05
    #: pass: the ghost force held for ``peak_window_s`` (rolling minimum) stays <=, / (m g)
    max_peak_ghost_force: float = 0.15
    #: window of the sustained peak ghost force, s
    peak_window_s: float = 0.067
    # --- skating
    #: a contact site is on the surface when its height above the environment is <, m
    contact_height: float = 0.02
    #: contact runs shorter than this are not judged: a swinging foot passing the floor, or a
    #: running foot's touch-down (6-7 frames at 30 fps, dominated by the landing transient), s
    min_contact_s: float = 0.25
    #: a foot near the surface whose slowest site moves faster than this is swinging past it, m/s
    max_contact_speed: float = 2.0
    #: pass: median slide speed of the feet in contact <=, m/s
    max_median_slide: float = 0.14
    #: a foot in contact skates when its slowest on-surface site moves faster than this, m/s
    skate_speed: float = 0.3
    #: pass: skating foot-frames / foot-frames in contact <=
    max_skating_ratio: float = 0.2
    #: window of the reported slip (the distance a foot in contact slides; not judged: clean mocap
    #: slips 20-40 cm at some touch-downs, so no limit separates it from a slide), s
    slip_window_s: float = 0.3
    # --- floating
    #: a foot claimed in contact (or standing still) floats when its lowest site is higher, m
    float_height: float = 0.02
    #: without claimed contacts, a foot stands when its slowest site moves slower than this, m/s
    stance_speed: float = 0.1
    #: pass: floating foot-frames / claimed (or standing) foot-frames <=
    max_floating_ratio: float = 0.2
    #: a run of unsupported frames is a flight phase (fine) when the COM follows a free-fall
    #: parabola through it within this RMS, m
    ballistic_tolerance_m: float = 0.02
    #: ... and lasts at most this long, s
    max_flight_s: float = 1.0
    #: pass: unsupported frames / frames <=
    max_unsupported_ratio: float = 0.1
    # --- balance
    #: quasi-static frames: |COM acceleration| <, m/s^2 ...
    quasi_static_acc: float = 1.0
    #: ... and horizontal COM speed <, m/s (a walking body falls into its next step by design)
    quasi_static_speed: float = 0.2
    #: COM further than this outside the support polygon is unbalanced, m
    balance_margin: float = 0.03
    #: pass: unbalanced quasi-static frames / quasi-static frames <=
    max_unbalanced_ratio: float = 0.25
    # --- tracking (simulation, :mod:`lemo_phys.physics.tracking`; judged when ``judge_tracking``)
    #: pass: mean joint position error of the simulated body to the motion <=, m
    max_tracking_error: float = 0.1
    #: pass: the residual root force the simulated body needed (no contact supplies it), its
    #: ``tracking_residual_statistic`` over the frames, <=, / (m g)
    max_median_residual_force: float = 0.35
    #: statistic of the per-frame residual force judged: "median", "mean" or "p90" (90th percentile)
    tracking_residual_statistic: str = "median"
    #: judge the tracking check (pass: tracked to the end without a fall and both limits met);
    #: False: reported, not judged
    judge_tracking: bool = False
    #: tracking controller: "feedforward" (:mod:`lemo_phys.physics.tracking`) or "mpc"
    #: (sampling-based MPC, :mod:`lemo_phys.physics.tracking_mpc`; docs/tracking.md)
    tracking_controller: str = "feedforward"
    # The three support criteria below default to inf (not criteria): on the tuning set of
    # ``scripts/bench_tracking.py`` (8 windows, ``scripts/tracking_rule_search.py --search``) no rule
    # over them and the residual passes >= 90 % of clean windows (docs/tracking.md, "Round 3");
    # with the 64-sample MPC the tuning rules pass every clean test window but flag 16-44 % of the
    # corrupted ones (teleports 0 %, slides 0-38 %; docs/tracking.md, "Round 4"). Round 5 adds the
    # root jump, contact drift and residual peak; its tuned rule
    # (:data:`lemo_phys.physics.checks.tracking_rule.MPC_RULE_LIMITS`) flags floats and teleports
    # but not slides, so these limits stay inf by default (docs/tracking.md, "Round 5"). Round 6 adds
    # the stance gap (``max_tracking_stance_gap`` and its allowance, in ``MPC_RULE_LIMITS``), which
    # flags slides where the simulated feet hold (docs/tracking.md, "Round 6").
    #: pass (judged tracking): the simulated support foot stands at most this far below the
    #: motion's, mean over the frames (a hovering reference: the simulated body stands on the
    #: floor), m; ``inf``: not a criterion (:mod:`lemo_phys.physics.checks.tracking_rule`)
    max_tracking_support_sink: float = math.inf
    #: pass: the motion's support foot moves away from the planted simulated one at most this
    #: fast, median over the frames (a sliding reference), m/s; ``inf``: not a criterion
    max_tracking_support_slip: float = math.inf
    #: pass: the simulated root is never further than this from the motion's (a jump), m;
    #: ``inf``: not a criterion
    max_tracking_root_error: float = math.inf
    #: pass: the root error changes by at most this much from one frame to the next (the motion's
    #: root moves in a frame where the simulated body cannot follow: a teleport), m; ``inf``: not
    #: a criterion
    max_tracking_root_jump: float = math.inf
    #: pass: the simulated body's contact points slide at most this fast, sustained (median over
    #: 1 s windows of the normal-force-weighted mean slip velocity's speed: the body is dragged
    #: along a sliding motion), m/s; ``inf``: not a criterion
    max_tracking_contact_drift: float = math.inf
    #: pass: the residual root force averaged over any 0.3 s stays at most this, / (m g) (a short
    #: stretch that needs a force the median misses); ``inf``: not a criterion
    max_tracking_residual_peak: float = math.inf
    #: pass: the motion's planted soles move away from the simulated planted ones at most this
    #: fast over the stances (duration-weighted mean of the stance-gap rates,
    #: :meth:`lemo_phys.physics.tracking.TrackingResult.stance_gap_rate_m_per_s`: a stance foot
    #: that slides where the simulated one holds), plus ``tracking_stance_gap_allowance_m`` over the
    #: stance time, m/s; ``inf``: not a criterion (a window without a stance has none either)
    max_tracking_stance_gap: float = math.inf
    #: the gap the stances may build up in all whatever their duration, m: the limit of the
    #: stance-gap rate is ``max_tracking_stance_gap + allowance / stance_seconds`` (the summary's
    #: planted time summed over the sole points), so the few short stances of a simulated walk,
    #: whose feet chatter, are not judged as strictly as an idle's long ones
    tracking_stance_gap_allowance_m: float = 0.0
    #: pass: the motion's planted soles glide, in one direction, over the simulated planted ones
    #: at most this fast (the length of the stances' summed gap changes over their summed
    #: duration, :meth:`lemo_phys.physics.tracking.TrackingResult.stance_glide_m_per_s`: gap
    #: changes of the chattering simulated feet that point different ways cancel, a sliding
    #: reference's add up), plus ``tracking_stance_glide_allowance_m`` over the stance time, m/s;
    #: ``inf``: not a criterion (a window without a stance has none either)
    max_tracking_stance_glide: float = math.inf
    #: the summed gap change the stances may build up whatever their duration, m: the limit of
    #: the stance glide is ``max_tracking_stance_glide + allowance / stance_seconds``
    tracking_stance_glide_allowance_m: float = 0.0
    #: the MPC tracker's runs per motion (sampling seeds ``seed``, ``seed + 1``, ...; each costs
    #: one tracking): each tracking criterion is judged on its median run (ranked by the value's
    #: excess over its limit; an even count takes the lower of the two middle runs), so a verdict
    #: does not rest on one draw of the MPC's sampling noise (:mod:`lemo_phys.physics.checks.tracking_rule`,
    #: ``docs/tracking.md`` "Round 7"); 1: one run
    tracking_seeds: int = 1

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or isinstance(v, str):
                continue
            if f.name in _MAY_BE_INF and isinstance(v, (int, float)) and v == math.inf:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                what = "a number >= 0 or inf" if f.name in _MAY_BE_INF else "a finite number >= 0"
                raise ValueError(f"CheckConfig.{f.name} must be {what}, got {v!r}")
        if self.cone_facets < 3:
            raise ValueError(f"CheckConfig.cone_facets must be >= 3, got {self.cone_facets}")
        if self.tracking_controller not in ("feedforward", "mpc"):
            raise ValueError(f"CheckConfig.tracking_controller must be 'feedforward' or 'mpc', got {self.tracking_controller!r}")
        if not (isinstance(self.tracking_seeds, int) and self.tracking_seeds >= 1):
            raise ValueError(f"CheckConfig.tracking_seeds must be an integer >= 1, got {self.tracking_seeds!r}")
        if self.tracking_residual_statistic not in ("median", "mean", "p90"):
            raise ValueError(f"CheckConfig.tracking_residual_statistic must be 'median', 'mean' or 'p90', got {self.tracking_residual_statistic!r}")

    def thresholds(self) -> dict[str, float | int | bool | str | None]:
        """Every field as a JSON-ready dict (``inf``: None)."""
        return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in asdict(self).items()}
