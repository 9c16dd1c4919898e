"""Floating: is the body held up by something it touches?

Two criteria:

* a foot that should bear weight hovers: a foot claimed in contact by the motion's labels
  (any of its sites claimed), or, without labels, standing still (its slowest site slower
  than ``stance_speed`` for ``min_contact_s``), whose lowest site is higher than
  ``float_height`` above the environment;
* an unsupported frame: no body-environment contact within ``contact_margin`` and no
  contact site on the surface, in a run of such frames through which the centre of mass
  does not follow a free-fall parabola (:func:`lemo_phys.physics.checks.replay.support_phases`);
  the flight phases of a run or a jump are ballistic and fine.
"""

from __future__ import annotations

import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.replay import Replay, contact_runs, support_phases
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict


def evaluate(replay: Replay, cfg: CheckConfig) -> CheckOutput:
    """The floating verdict, series and summary of ``replay``."""
    T = replay.n_frames
    names = list(replay.feet)
    F = len(names)
    height = replay.foot_min(replay.site_height_m)
    min_frames = max(2, int(round(cfg.min_contact_s * replay.fps)))
    claimed = np.zeros((T, F), bool)
    for f, idx in enumerate(replay.feet.values()):
        if replay.claimed is not None:
            claimed[:, f] = replay.claimed[:, idx].any(axis=1)
        else:
            still = replay.site_speed_m_per_s[:, idx].min(axis=1) < cfg.stance_speed
            claimed[:, f] = contact_runs(still[:, None], min_frames, trim=0)[:, 0]
    floating = claimed & (height > cfg.float_height)
    n_claimed = int(claimed.sum())
    float_ratio = float(floating.sum()) / n_claimed if n_claimed else 0.0
    supported, ballistic = support_phases(replay, cfg)
    unsupported = ~supported & ~ballistic
    unsup_ratio = float(unsupported.mean())
    gap = height[floating]
    source = "claimed in contact" if replay.claimed is not None else "standing still"
    criteria = (
        Criterion(f"foot-frames {source} above {100 * cfg.float_height:.0f} cm", 100.0 * float_ratio, 100.0 * cfg.max_floating_ratio, "%"),
        Criterion("frames with no support that are not a free fall", 100.0 * unsup_ratio, 100.0 * cfg.max_unsupported_ratio, "%"),
    )
    if not criteria[0].passed:
        fail = (f"feet {source} hover {100 * float(np.median(gap)):.1f} cm above the surface (median) "
                f"in {100 * float_ratio:.0f} % of their frames")  # fmt: skip
    else:
        fail = f"nothing touches the body in {100 * unsup_ratio:.0f} % of frames and it does not fall freely there: it hangs in the air"
    ok = f"supported: {100 * float_ratio:.0f} % of {source} foot-frames hover, {100 * unsup_ratio:.0f} % of frames unsupported"
    series = {"foot_height_m": height, "foot_claimed": claimed, "floating": floating, "unsupported": unsupported, "ballistic": ~supported & ballistic}
    summary: dict[str, float | int | bool | None] = {
        "floating_ratio": float_ratio,
        "median_floating_gap_m": float(np.median(gap)) if gap.size else 0.0,
        "unsupported_ratio": unsup_ratio,
        "flight_ratio": float((~supported & ballistic).mean()),
    }
    return CheckOutput(Verdict.judge("floating", criteria, fail, ok), series, summary, {"claims": source})
