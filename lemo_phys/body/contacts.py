"""Foot-contact labels from marker trajectories (LEMO's rule).

A foot marker is in contact in frame ``t`` when its speed is below ``speed_m_per_s``
(0.22 m/s) and its height is below ``floor_z + height_m`` (0.10 m). Speeds are central
differences in metres per second (one-sided at the ends).
"""

from __future__ import annotations

import numpy as np


CONTACT_SPEED_M_PER_S = 0.22
CONTACT_HEIGHT_M = 0.10


def marker_speeds(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(T, M)`` m/s: speed of each marker of ``positions (T, M, 3)`` metres."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[-1] != 3:
        raise ValueError(f"positions must be (T, M, 3), got {positions.shape}")
    if positions.shape[0] < 2:
        return np.zeros(positions.shape[:2])
    vel = np.gradient(positions, axis=0) * fps
    return np.linalg.norm(vel, axis=-1)


def foot_contact_labels(
    foot_markers: np.ndarray,
    fps: float,
    floor_z: float = 0.0,
    speed_m_per_s: float = CONTACT_SPEED_M_PER_S,
    height_m: float = CONTACT_HEIGHT_M,
) -> np.ndarray:
    """``(T, M)`` bool contact labels of ``foot_markers (T, M, 3)`` metres, z-up.

    Use the markers in :data:`lemo_phys.body.markers.FOOT_CONTACT_MARKERS` order
    (L heel, R heel, L toe, R toe) to get LEMO's four contact labels.
    """
    speed = marker_speeds(foot_markers, fps)
    height = np.asarray(foot_markers)[..., 2] - floor_z
    return (speed < speed_m_per_s) & (height < height_m)
