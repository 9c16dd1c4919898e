"""Contact-set continuity of the refinement (:mod:`lemo_phys.physics.refine_contacts`), on constructed cases."""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.physics.refine_contacts import contact_gaps, fill_contact_gaps, flat_foot_contacts, flat_foot_frames, flat_patch_mask, foot_speed

FPS = 30.0


def _planted(T: int, P: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Patch centroids standing still at distinct places, lowest points on the surface."""
    cent = np.zeros((T, P, 3))
    cent[:, :, 0] = np.arange(P)[None, :] * 0.2
    return cent, np.zeros((T, P))


def test_contact_gaps_are_interior_runs_only():
    c = np.array([[0, 1], [1, 1], [0, 0], [0, 0], [1, 1], [1, 0], [0, 0]], bool)
    assert contact_gaps(c) == [(0, 2, 4), (1, 2, 4)]  # the leading and trailing runs of False are not gaps
    assert contact_gaps(np.ones((5, 1), bool)) == [] and contact_gaps(np.zeros((5, 1), bool)) == []
    with pytest.raises(ValueError):
        contact_gaps(np.ones(5, bool))


def test_a_planted_foot_with_a_short_gap_is_closed_and_the_input_is_kept():
    T = 40
    cent, low = _planted(T)
    c = np.ones((T, 2), bool)
    c[10:25, 0] = False  # 0.5 s without a contact label, foot still
    c[5:8, 1] = False
    low[10:25, 0] = 0.03  # hovering 3 cm in the input
    out = fill_contact_gaps(c, cent, low, FPS, max_gap_s=1.0, max_travel_m=0.2, max_rise_m=0.05)
    assert out.all()
    assert not c[10:25, 0].any()  # a new array


def test_a_swing_a_lifted_foot_a_long_gap_and_the_clip_ends_stay_open():
    T = 60
    cent, low = _planted(T, P=4)
    c = np.ones((T, 4), bool)
    c[10:25, 0] = False  # a step: the patch travels 0.6 m over the gap
    cent[10:25, 0, 0] = np.linspace(0.0, 0.6, 15)
    cent[25:, 0, 0] = 0.6
    c[10:25, 1] = False  # lifted in place by 10 cm
    low[10:25, 1] = 0.10
    c[10:50, 2] = False  # 40 frames = 1.33 s: longer than the limit
    c[:5, 3] = False  # a run at the start of the clip
    c[55:, 3] = False  # and at its end
    out = fill_contact_gaps(c, cent, low, FPS, max_gap_s=1.0, max_travel_m=0.2, max_rise_m=0.05)
    np.testing.assert_array_equal(out, c)
    # the limits are inclusive and read in their units: a 0.19 m slide is closed, 0.21 m is not
    for travel, closed in ((0.19, True), (0.21, False)):
        cent2, low2 = _planted(T, P=1)
        c2 = np.ones((T, 1), bool)
        c2[10:20, 0] = False
        cent2[10:20, 0, 1] = travel
        out2 = fill_contact_gaps(c2, cent2, low2, FPS, max_gap_s=1.0, max_travel_m=0.2, max_rise_m=0.05)
        assert bool(out2[10:20, 0].all()) is closed
        assert not out2[10:20, 0].any() or closed


def test_fill_contact_gaps_checks_shapes():
    c = np.ones((10, 2), bool)
    with pytest.raises(ValueError, match="centroid_m"):
        fill_contact_gaps(c, np.zeros((10, 3, 3)), np.zeros((10, 2)), FPS, max_gap_s=1.0, max_travel_m=0.2, max_rise_m=0.05)


def _feet(T: int, speed_m_per_s: float = 0.0) -> np.ndarray:
    """Four patch centroids (L heel, R heel, L toe, R toe), the left foot moving forward at
    ``speed_m_per_s``, the right foot still."""
    cent = np.zeros((T, 4, 3))
    cent[:, [0, 1, 2, 3], 1] = [-0.15, -0.15, 0.05, 0.05]  # heels behind the toes
    cent[:, [0, 2], 0] = -0.1
    cent[:, [1, 3], 0] = 0.1
    cent[:, [0, 2], 1] += speed_m_per_s * np.arange(T)[:, None] / FPS
    return cent


def test_flat_foot_stance_enforces_the_heel_where_the_toe_is_enforced_and_the_foot_is_still():
    T = 30
    c = np.zeros((T, 4), bool)
    c[:, 2] = c[:, 3] = True  # both toes enforced, heels not
    out = flat_foot_contacts(c, _feet(T, speed_m_per_s=0.5), FPS, max_speed_m_per_s=0.1)
    assert out[:, 1].all() and out[:, 3].all()  # the still right foot: heel joins its toe
    assert not out[:, 0].any() and out[:, 2].all()  # the moving left foot keeps its toe only
    assert not c[:, 1].any()  # a new array
    # a still foot with no enforced patch gets none; a heel-only contact brings its toe
    c2 = np.zeros((T, 4), bool)
    c2[5:10, 1] = True
    out2 = flat_foot_contacts(c2, _feet(T), FPS, max_speed_m_per_s=0.1)
    assert out2[5:10, 3].all() and not out2[:5].any() and not out2[10:].any()


def test_a_heel_rising_about_a_still_toe_counts_as_a_moving_foot():
    T = 30
    cent = _feet(T)
    cent[10:, 1, 1] += 0.3 * (np.arange(T - 10) / FPS)  # right heel moves forward 0.3 m/s (rolling onto the toe)
    speed = foot_speed(cent, FPS, 0.3)
    assert speed[:8, 1].max() < 0.05 and speed[15:, 1].min() > 0.25
    c = np.zeros((T, 4), bool)
    c[:, 3] = True
    out = flat_foot_contacts(c, cent, FPS, max_speed_m_per_s=0.1)
    assert out[:8, 1].all() and not out[15:, 1].any()
    assert flat_patch_mask(flat_foot_frames(c, cent, FPS, max_speed_m_per_s=0.1))[:8, [1, 3]].all()
    with pytest.raises(ValueError):
        flat_foot_contacts(np.zeros((T, 3), bool), cent, FPS, max_speed_m_per_s=0.1)
