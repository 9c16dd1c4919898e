"""A humanoid of Anny's mean shape on a floor plane at z = 0, and motions of it standing.

World z-up, metres, seconds; qpos root quaternion wxyz.
"""

from __future__ import annotations

import mujoco
import numpy as np

from lemo_phys.physics.qpos import params_to_qpos

CONTACT_SITES = ("contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe")


def standing_qpos(hum, model: mujoco.MjModel, T: int, lift: float = 0.0, vx: float = 0.0) -> np.ndarray:
    """Rest pose with the soles on the floor (plus ``lift`` m), drifting along x at ``vx`` m/s
    (30 fps), ``T`` frames."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    sole = min(data.site_xpos[model.site(s).id][2] for s in CONTACT_SITES)
    transl = np.tile([0.0, 0.0, lift - sole], (T, 1))
    transl[:, 0] += vx * np.arange(T) / 30.0
    return params_to_qpos(hum, np.zeros((T, 3)), transl, np.zeros((T, 21, 3)))
