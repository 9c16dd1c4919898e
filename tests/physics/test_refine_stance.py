"""Stance terms of the refinement (``lemo_phys.physics.refine_stance``) on constructed inputs.

World z-up, metres; patches in LEMO order (L heel, R heel, L toe, R toe).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS
from lemo_phys.io.motion import body_motion, motion_params
from lemo_phys.mocap.grounding import ground_params
from lemo_phys.physics.refine import RefineConfig, _patches, refine_motion, scene_distance
from lemo_phys.physics.refine_sim import _patch_stats
from lemo_phys.physics.refine_stance import balance_term, flat_foot_term, hull_distance

FPS = 30.0
SQUARE = torch.tensor([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2], [0.2, 0.2]])  # four patch centroids, 20 cm square


def test_hull_distance_is_zero_inside_and_the_distance_outside():
    com = torch.tensor([[0.1, 0.1], [0.1, 0.25], [0.3, 0.3], [0.1, 0.1], [0.5, 0.1]])
    pts = SQUARE.expand(5, 4, 2).clone()
    active = torch.ones(5, 4, dtype=torch.bool)
    active[3] = torch.tensor([True, False, False, False])  # one point: distance to it
    active[4] = torch.tensor([True, True, False, False])  # a segment from (0, 0) to (0.2, 0)
    d = hull_distance(com, pts, active).numpy()
    assert d[0] == 0.0
    np.testing.assert_allclose(d[1:], [0.05, np.hypot(0.1, 0.1), np.hypot(0.1, 0.1), np.hypot(0.3, 0.1)], atol=1e-6)


def _out(com_xy: list[list[float]]) -> SimpleNamespace:
    """A fake BodyOutput: 2 sampled vertices whose mean is ``com_xy``, then 4 one-vertex patches
    at the corners of SQUARE."""
    T = len(com_xy)
    v = torch.zeros(T, 6, 3)
    c = torch.tensor(com_xy)
    v[:, 0, :2] = c - 0.01
    v[:, 1, :2] = c + 0.01
    v[:, 2:, :2] = SQUARE
    return SimpleNamespace(vertices=v.requires_grad_(True))


def test_the_com_support_term_is_zero_inside_the_support_and_grows_outside():
    T = 4
    frames, enforced, off = np.ones(T, bool), np.ones((T, 4), bool), np.zeros((T, 3))
    term = balance_term(frames, enforced, off, 1.0, 2, [1, 1, 1, 1], margin_m=0.03)
    vals = []
    for x in (0.1, 0.22, 0.26, 0.33):  # inside, 2 cm out (within the margin), 6 cm, 13 cm out
        w, v = term(_out([[x, 0.1]] * T), 0, T)["com_support"]
        vals.append(float(v.detach()))
    assert vals[0] == 0.0 and vals[1] == 0.0
    assert 0 < vals[2] < vals[3]
    np.testing.assert_allclose(vals[2], (0.06 - 0.03) ** 2 / 0.02**2, rtol=1e-4)
    # it pulls the centre of mass back towards the support
    out = _out([[0.33, 0.1]] * T)
    term(out, 0, T)["com_support"][1].backward()
    assert float(out.vertices.grad[:, :2, 0].sum()) > 0  # increasing x increases the term
    # the offset to MuJoCo's centre of mass counts: a proxy inside, the corrected one 13 cm out
    off[:, 0] = 0.23
    _, v = balance_term(frames, enforced, off, 1.0, 2, [1, 1, 1, 1], margin_m=0.03)(_out([[0.1, 0.1]] * T), 0, T)["com_support"]
    assert float(v.detach()) > 0
    # frames not judged, or without support, add nothing
    _, v = balance_term(np.zeros(T, bool), enforced, off, 1.0, 2, [1, 1, 1, 1], margin_m=0.03)(_out([[0.5, 0.1]] * T), 0, T)["com_support"]
    assert float(v.detach()) == 0.0


def _on_toes(body, T: int, angle_rad: float):
    """A standing body with both ankles plantar-flexed by ``angle_rad``, lowered so that its toes
    touch the floor (z = 0); returns the motion and its patch lows (T, 4)."""
    p = body.empty_params(T)
    ground_params(body, p, FPS)
    names = list(body.joint_names)
    for j in ("left_ankle", "right_ankle"):
        p.body_pose[:, names.index(j), 0] = angle_rad  # about the body's lateral axis
    dist = scene_distance(None, RefineConfig(floor_z=0.0)).distance
    _, low = _patch_stats(body, p, dist)
    p.transl[:, 2] -= float(low[:, 2:].min())
    _, low = _patch_stats(body, p, dist)
    return body_motion(body, p, FPS), low


def test_a_body_standing_on_its_toes_gets_its_heels_down_with_the_flat_foot_term(anny_model):
    T = 8
    motion, low = None, None
    for a in (0.4, -0.4):  # the sign that lifts the heels
        motion, low = _on_toes(anny_model, T, a)
        if low[:, :2].min() > 0.03:
            break
    assert low[:, :2].min() > 0.03 and abs(low[:, 2:].min()) < 1e-4, low[0]
    c = np.zeros((T, 4), bool)
    c[:, 2:] = True  # the toes are enforced (refine_motion's patch rule adds the heels, 6 cm up: the contact term alone)
    motion = dataclasses.replace(motion, contacts=c, contact_names=tuple(FOOT_CONTACT_MARKERS))
    cfg = RefineConfig(iterations=60, lr=0.01, vertex_stride=25, w_flight=0.0, w_balance=0.0, floor_z=0.0)
    n_sample = len(range(0, anny_model.num_vertices, cfg.vertex_stride))
    sizes = [len(p) for p in _patches(anny_model)]
    dist = scene_distance(None, cfg).distance
    flat = np.ones((T, 4), bool)
    heels = {}
    for label, extra in (("toes only", None), ("flat foot", flat_foot_term(flat, 20.0, n_sample, sizes, dist, cfg.contact_clearance))):
        m, _ = refine_motion(motion, anny_model, None, smoothness_prior=False, cfg=cfg, progress=False, extra_terms=extra)
        _, lo = _patch_stats(anny_model, motion_params(m, anny_model), dist)
        heels[label] = float(np.median(lo[:, :2]))
    assert heels["flat foot"] < 0.6 * heels["toes only"], heels  # measured 1.0 vs 2.6 cm
    assert heels["flat foot"] < 0.015, heels  # within the checks' contact height (2 cm)


def test_the_stance_options_are_validated_and_recorded():
    import pytest

    from lemo_phys.errors import ConfigError
    from lemo_phys.physics.refine_sim import SimRefineConfig

    d = SimRefineConfig(flat_foot_speed_m_per_s=0.15, w_com_support=1.0).to_json()
    assert d["flat_foot_speed_m_per_s"] == 0.15 and d["w_com_support"] == 1.0 and d["com_support_frames"] == "slow"
    for bad in ({"com_support_frames": "all"}, {"w_flat_foot": -1.0}, {"flat_foot_smooth_s": 0.0}, {"com_support_margin_m": float("nan")}, {"flat_foot_slow_com": 1}):
        with pytest.raises(ConfigError):
            SimRefineConfig(**bad)


def test_the_still_accel_term_counts_accelerations_at_the_standing_frames_only():
    from lemo_phys.physics.refine_stance import still_accel_term

    T = 7
    x = torch.zeros(T, 2, 3)
    x[3, :, 2] = 0.01  # a 1 cm bump at frame 3: accelerations centred at frames 2, 3, 4
    frames = np.zeros(T, bool)
    frames[3] = True
    out = SimpleNamespace(joints=x.clone().requires_grad_(True))
    w, v = still_accel_term(frames, 2.0, FPS)(out, 0, T)["still_accel"]
    assert w == 2.0
    np.testing.assert_allclose(float(v.detach()), (2 * 0.01 * FPS**2) ** 2, rtol=1e-5)  # frame 3 only: -2 x bump
    v.backward()
    assert float(out.joints.grad[3, :, 2].sum()) > 0  # raising the bump raises the term
    frames[:] = False
    frames[[0, 6]] = True  # the ends have no centred acceleration
    assert float(still_accel_term(frames, 1.0, FPS)(SimpleNamespace(joints=x), 0, T)["still_accel"][1]) == 0.0
    frames[:] = False
    frames[5] = True  # a standing frame away from the bump
    assert float(still_accel_term(frames, 1.0, FPS)(SimpleNamespace(joints=x), 0, T)["still_accel"][1]) == 0.0


def test_the_still_accel_term_on_the_update_leaves_the_inputs_own_accelerations():
    from lemo_phys.physics.refine_stance import still_accel_term

    T = 7
    x_in = torch.zeros(T, 2, 3)
    x_in[3, :, 2] = 0.01  # the input's own bump
    frames = np.ones(T, bool)
    ref = x_in.numpy().astype(np.float64)
    _, v = still_accel_term(frames, 1.0, FPS, reference_joints=ref)(SimpleNamespace(joints=x_in.clone()), 0, T)["still_accel"]
    assert float(v) == 0.0  # the input itself: no update, nothing to penalise
    x = x_in.clone()
    x[:, :, 2] += 0.02  # a constant offset: no acceleration either
    _, v = still_accel_term(frames, 1.0, FPS, reference_joints=ref)(SimpleNamespace(joints=x), 0, T)["still_accel"]
    assert abs(float(v)) < 1e-6
    x[4, :, 0] += 0.01  # a jerky update is penalised
    _, v = still_accel_term(frames, 1.0, FPS, reference_joints=ref)(SimpleNamespace(joints=x), 0, T)["still_accel"]
    assert float(v) > 1.0
    # against zero (no reference) the input's bump counts
    _, v0 = still_accel_term(frames, 1.0, FPS)(SimpleNamespace(joints=x_in), 0, T)["still_accel"]
    assert float(v0) > 1.0


def test_the_still_anchor_term_counts_the_named_joints_at_the_standing_frames_only():
    import pytest

    from lemo_phys.physics.refine_stance import still_anchor_term

    T = 5
    ref = np.zeros((T, 3, 3))
    x = torch.zeros(T, 3, 3)
    x[:, 0, 2] = -0.05  # joint 0 (the pelvis) 5 cm down in every frame
    x[1, 2, 2] = -0.02  # joint 2 2 cm down at frame 1
    frames = np.zeros(T, bool)
    frames[[1, 3]] = True
    _, v = still_anchor_term(frames, 3.0, [2], ref)(SimpleNamespace(joints=x), 0, T)["still_anchor"]
    np.testing.assert_allclose(float(v), 2.0**2 / 2, rtol=1e-5)  # (2 cm)^2 at one of the two frames, joint 2 only
    w, v = still_anchor_term(frames, 3.0, [0, 2], ref)(SimpleNamespace(joints=x), 0, T)["still_anchor"]
    np.testing.assert_allclose(float(v), (5.0**2 * 2 + 2.0**2) / 2 / 2, rtol=1e-5)  # mean over 2 joints and 2 frames
    assert w == 3.0
    frames[:] = False
    assert float(still_anchor_term(frames, 1.0, [0], ref)(SimpleNamespace(joints=x), 0, T)["still_anchor"][1]) == 0.0
    # a chunk sees its own frames: frames 2..4 hold one standing frame (3), where joint 2 did not move
    frames[[1, 3]] = True
    _, v = still_anchor_term(frames, 1.0, [2], ref)(SimpleNamespace(joints=x[2:]), 2, T)["still_anchor"]
    assert float(v) == 0.0
    with pytest.raises(ValueError):
        still_anchor_term(frames, 1.0, [3], ref)
    with pytest.raises(ValueError):
        still_anchor_term(frames[:4], 1.0, [0], ref)


def test_the_still_anchor_option_is_validated_and_recorded():
    import pytest

    from lemo_phys.errors import ConfigError
    from lemo_phys.physics.refine_sim import SimRefineConfig

    d = SimRefineConfig(w_still_anchor=2.0).to_json()
    assert d["w_still_anchor"] == 2.0 and d["still_anchor_scale_m"] == 0.01 and "head" in d["still_anchor_joints"] and "spine1" not in d["still_anchor_joints"]
    for bad in ({"w_still_anchor": -1.0}, {"still_anchor_scale_m": 0.0}, {"w_still_anchor": float("inf")}):
        with pytest.raises(ConfigError):
            SimRefineConfig(**bad)


def test_the_root_step_scale_sets_how_far_the_root_translation_moves(anny_model):
    """``transl_lr_scale`` scales Adam's step of the root translation only: at 0 the root stays
    where the input has it and the hovering feet come down by the legs alone; at 1 the root comes
    down too."""
    T = 6
    p = anny_model.empty_params(T)
    ground_params(anny_model, p, FPS)
    p.transl[:, 2] += 0.04
    motion = body_motion(anny_model, p, FPS)
    motion = dataclasses.replace(motion, contacts=np.ones((T, 4), bool), contact_names=tuple(FOOT_CONTACT_MARKERS))
    drop = {}
    for scale in (0.0, 1.0):
        cfg = RefineConfig(iterations=30, lr=0.01, vertex_stride=25, w_flight=0.0, w_balance=0.0, floor_z=0.0, transl_lr_scale=scale)
        m, _ = refine_motion(motion, anny_model, None, smoothness_prior=False, cfg=cfg, progress=False)
        drop[scale] = (float(np.abs(np.asarray(m.trans) - np.asarray(motion.trans)).max()), float(np.mean(np.asarray(motion.joints)[:, 0, 2] - np.asarray(m.joints)[:, 0, 2])))
    assert drop[0.0][0] < 1e-6, drop  # the root translation did not move
    assert drop[1.0][1] > 0.01, drop  # the pelvis came down with the root
