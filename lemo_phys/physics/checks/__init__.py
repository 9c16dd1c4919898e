"""Physical-plausibility checks of a motion, generic over any MuJoCo model with a free root.

:func:`check_motion` takes a compiled ``mujoco.MjModel`` (a humanoid from
:mod:`lemo_phys.physics.humanoid`, a Unitree G1, ... plus a static scene) and a joint
trajectory ``qpos (T, nq)`` (MuJoCo layout: free root xyz metres + root quaternion
**wxyz**, then the joints), replays it kinematically (:mod:`.replay`) and runs one module
per check, each returning a :class:`Verdict` (pass / fail / not judged, the measured values
beside their thresholds, and one line saying why):

* :mod:`.penetration` — the body inside the scene;
* :mod:`.ghost_force` — root forces no friction-cone contact force explains;
* :mod:`.skating` — feet sliding while on the surface;
* :mod:`.floating` — weight-bearing feet above the surface, unsupported frames;
* :mod:`.balance` — the centre of mass outside the support in quasi-static frames;
* :mod:`.tracking` — tracking in simulation with a residual root force (optional; judged when ``judge_tracking``).

A new check is a new module with an ``evaluate`` that returns a :class:`CheckOutput`.
World frame z-up, metres, seconds, newtons. Thresholds: :class:`CheckConfig`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from lemo_phys.physics.checks import balance, floating, ghost_force, penetration, skating
from lemo_phys.physics.checks.balance import support_distance
from lemo_phys.physics.checks.config import CHECK_NAMES, CONVENTIONS, CheckConfig
from lemo_phys.physics.checks.replay import analyse_model, finite_difference_qvel_qacc, odd_window, prune_contacts, replay_motion
from lemo_phys.physics.checks.result import SERIES_DOC, CheckOutput, CheckResult, Criterion, Verdict, jsonable
from lemo_phys.physics.simulate import TrackingConfig

if TYPE_CHECKING:
    from lemo_phys.physics.tracking import TrackingResult

log = logging.getLogger(__name__)


def check_motion(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    fps: float,
    cfg: CheckConfig = CheckConfig(),
    *,
    contact_sites: Sequence[str] = (),
    claimed_contacts: np.ndarray | None = None,
    scene_geom_prefix: str = "scene/",
    floor_geom: str = "floor",
    name: str = "motion",
    simulate: bool = False,
    tracking_config: TrackingConfig | None = None,
    tracking_result: TrackingResult | None = None,
    progress: bool = False,
) -> CheckResult:
    """Run every check on ``qpos`` in ``model``.

    Args:
        model: compiled MuJoCo model with a free root as its first joint.
        qpos: (T, nq) trajectory, root quaternion wxyz; T >= 3.
        fps: frames per second.
        cfg: thresholds and options.
        contact_sites: names of the foot contact sites (K), e.g. ``contact/l_heel``; sites
            whose names say left/right are grouped into feet.
        claimed_contacts: (T, K) bool contact labels of the motion for those sites, or None.
        scene_geom_prefix, floor_geom: names marking environment geoms (static colliding
            geoms count as environment anyway).
        name: label stored in the result.
        simulate: also run the PD-tracking simulation (reported, not judged).
        tracking_config: options of that simulation.
        tracking_result: a tracking of ``qpos`` already run, judged instead of simulating again.
        progress: show a bar over frames.

    Returns:
        :class:`CheckResult`.
    """
    t0 = time.perf_counter()
    rp = replay_motion(model, qpos, fps, cfg, contact_sites=contact_sites, claimed_contacts=claimed_contacts,
                       scene_geom_prefix=scene_geom_prefix, floor_geom=floor_geom, progress=progress, name=name)  # fmt: skip
    t_replay = time.perf_counter() - t0
    outputs: list[CheckOutput] = [penetration.evaluate(rp, cfg), ghost_force.evaluate(rp, cfg, model), skating.evaluate(rp, cfg),
                                  floating.evaluate(rp, cfg), balance.evaluate(rp, cfg)]  # fmt: skip
    if simulate:
        from lemo_phys.physics.checks import tracking

        outputs.append(tracking.evaluate(model, rp.qpos, fps, cfg, tracking_config, result=tracking_result))
    T = rp.n_frames
    series: dict[str, np.ndarray] = {"time_s": np.arange(T) / float(fps), "n_active_contacts": rp.n_active}
    summary: dict[str, float | int | bool | None] = {"n_frames": T, "duration_s": T / float(fps), "mass_kg": rp.info.mass_kg}
    details: dict = {"contact_sites": list(rp.info.site_names), "feet": {k: [rp.info.site_names[i] for i in v] for k, v in rp.feet.items()},
                     "smoothing": {"method": "savitzky-golay", "order": 2, "window_frames": odd_window(cfg.smooth_window_s, fps, T)}}  # fmt: skip
    contacts: list[dict[str, np.ndarray]] = []
    verdicts: dict[str, Verdict] = {}
    simulation = None
    for out in outputs:
        series.update(out.series)
        summary.update(out.summary)
        extra = dict(out.details)
        contacts = extra.pop("_contacts", contacts)  # type: ignore[assignment]
        simulation = extra.pop("_simulation", simulation)
        details.update(extra)
        verdicts[out.verdict.check] = out.verdict
    passed = {k: bool(v.passed) for k, v in verdicts.items() if v.passed is not None}
    summary["seconds_kinematics"] = t_replay
    summary["seconds_total"] = time.perf_counter() - t0
    result = CheckResult(name, float(fps), series, summary, passed, cfg.thresholds(), details, verdicts, contacts, model, rp.qpos, simulation)
    log.info("%s (%d frames, %.2f s)", result.headline(), T, summary["seconds_total"])
    return result


__all__ = [
    "CHECK_NAMES",
    "CONVENTIONS",
    "SERIES_DOC",
    "CheckConfig",
    "CheckOutput",
    "CheckResult",
    "Criterion",
    "Verdict",
    "analyse_model",
    "check_motion",
    "finite_difference_qvel_qacc",
    "jsonable",
    "prune_contacts",
    "replay_motion",
    "support_distance",
]
