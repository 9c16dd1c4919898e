"""Penetration: does the body pass into the scene?

Every body-environment contact with negative distance in the replay (``mj_fwdPosition``)
is a penetration of depth ``-dist``; per frame the deepest one counts. Judged on the mean of
that depth over the frames in contact with the scene (sustained sinking, e.g. feet under the
floor; a run's flight frames do not dilute it) and on its maximum (passing through furniture). The depth is MuJoCo's distance between the
humanoid's primitives and the scene's convex hulls, so it depends on those shapes.
"""

from __future__ import annotations

import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.replay import Replay
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict


def evaluate(replay: Replay, cfg: CheckConfig) -> CheckOutput:
    """The penetration verdict, series and summary of ``replay``."""
    pen = replay.pen_max_m
    T = replay.n_frames
    touching = (replay.n_active > 0) | (pen > 0)
    mean_contact = float(pen[touching].mean()) if touching.any() else 0.0
    mean_mm, max_mm = 1000.0 * mean_contact, 1000.0 * float(pen.max())
    frames_pen = float((pen > 0.001).mean())
    criteria = (
        Criterion("mean of the per-frame deepest penetration over frames in contact", mean_mm, 1000.0 * cfg.max_mean_penetration, "mm"),
        Criterion("deepest penetration", max_mm, 1000.0 * cfg.max_penetration, "mm"),
    )
    worst_obj = max(replay.obj_pen.items(), key=lambda kv: kv[1][1])[0] if replay.obj_pen else "the scene"
    worst_part = max(replay.part_pen.items(), key=lambda kv: kv[1][1])[0] if replay.part_pen else "the body"
    t_worst = int(np.argmax(pen))
    if not criteria[0].passed:
        reason = f"the body is {mean_mm:.0f} mm deep in the scene on average while touching it ({100 * frames_pen:.0f} % of frames deeper than 1 mm)"
    elif not criteria[1].passed:
        reason = f"{worst_part} passes {max_mm:.0f} mm into {worst_obj} (frame {t_worst}, t = {t_worst / replay.fps:.2f} s)"
    else:
        reason = f"at most {max_mm:.0f} mm deep, {mean_mm:.1f} mm on average"
    fail_reason = reason
    verdict = Verdict.judge("penetration", criteria, fail_reason, reason)
    series = {
        "penetration_max_m": pen,
        "penetration_mean_m": replay.pen_mean_m,
        "n_penetrating": replay.n_penetrating,
    }
    summary: dict[str, float | int | bool | None] = {
        "mean_penetration_m": float(pen.mean()),
        "mean_contact_penetration_m": mean_contact,
        "max_penetration_m": float(pen.max()),
        "penetrating_frames_ratio": float((replay.n_penetrating > 0).sum()) / T,
    }
    details = {
        "penetration_by_part": {k: {"frames": int(v[0]), "max_depth_m": float(v[1])} for k, v in sorted(replay.part_pen.items())},
        "penetration_by_scene_geom": {k: {"frames": int(v[0]), "max_depth_m": float(v[1])} for k, v in sorted(replay.obj_pen.items())},
    }
    if cfg.self_penetration:
        series["self_penetration_max_m"] = replay.self_pen_max_m
        summary["max_self_penetration_m"] = float(replay.self_pen_max_m.max())
    return CheckOutput(verdict, series, summary, details)
