"""Shared helpers of the retarget tests."""

from __future__ import annotations

import mujoco
import numpy as np


def site_positions(model: mujoco.MjModel, qpos: np.ndarray, names: list[str]) -> np.ndarray:
    """``(T, len(names), 3)`` world positions of the named sites for each frame of ``qpos (T, nq)``, m."""
    data = mujoco.MjData(model)
    out = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out.append([data.site(n).xpos.copy() for n in names])
    return np.array(out)
