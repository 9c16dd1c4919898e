"""Stage 3's window visibility rule and its settings."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lemo_phys.errors import ConfigError
from lemo_phys.fit.stage3 import Stage3InfillConfig, window_unobserved


@settings(max_examples=60, deadline=None)
@given(occ=arrays(bool, st.tuples(st.integers(1, 30), st.integers(1, 8))), fraction=st.floats(0.0, 0.99))
def test_window_unobserved_hides_whole_columns_above_the_fraction(occ, fraction):
    out = window_unobserved(occ, fraction)
    assert out.shape == occ.shape and (out >= occ).all()  # never un-hides
    hidden_share = occ.mean(0)
    for m in range(occ.shape[1]):
        if hidden_share[m] > fraction:
            assert out[:, m].all()
        else:
            assert np.array_equal(out[:, m], occ[:, m])


def test_window_unobserved_examples_and_bad_settings():
    occ = np.zeros((10, 3), bool)
    occ[:2, 0] = True  # 20 % of the window
    occ[:1, 1] = True  # 10 %
    out = window_unobserved(occ, 0.1)
    assert out[:, 0].all() and np.array_equal(out[:, 1], occ[:, 1]) and not out[:, 2].any()
    assert np.array_equal(window_unobserved(occ, None), occ)
    with pytest.raises(ValueError, match="window_hidden_fraction"):
        window_unobserved(occ, 1.0)
    with pytest.raises(ConfigError, match="window_hidden_fraction"):
        Stage3InfillConfig(window_hidden_fraction=-0.1)
    with pytest.raises(ConfigError, match="hold_distance_m"):
        Stage3InfillConfig(hold_distance_m=0.0)


# ---------------------------------------------------------------- the infiller's reliability probe

from types import SimpleNamespace  # noqa: E402

import torch  # noqa: E402

from lemo_phys.body.markers import SSM2_67  # noqa: E402
from lemo_phys.fit.problem import InfillTargets  # noqa: E402
from lemo_phys.fit.stage3 import infill_reliability, reliability_weight  # noqa: E402
from lemo_phys.fit.terms.infill import Infill  # noqa: E402
from lemo_phys.priors.infill import LOWER_BODY_MARKERS  # noqa: E402

_LOWER = np.isin(np.array(SSM2_67), LOWER_BODY_MARKERS)


class _OffsetInfiller:
    """A stand-in infiller: returns the input markers, shifted by ``offset_m`` along x where hidden."""

    def __init__(self, offset_m: float):
        self.offset_m, self.calls = offset_m, []

    def infill(self, markers67, visible, finetune_steps=0):
        self.calls.append(np.asarray(visible).copy())
        out = np.array(markers67, np.float32)
        out[~np.asarray(visible)] += np.array([self.offset_m, 0.0, 0.0], np.float32)
        return SimpleNamespace(markers=out)


def test_infill_reliability_is_the_error_on_the_visible_lower_body_markers():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(20, 67, 3)).astype(np.float32)
    unobs = np.zeros((20, 67), bool)
    foot = SSM2_67.index("RHEE")
    unobs[12:, foot] = True  # the truly hidden entries: not part of the probe
    inf = _OffsetInfiller(0.07)
    assert infill_reliability(inf, m, unobs) == pytest.approx(0.07, abs=1e-6)
    shown = inf.calls[-1]
    assert not shown[:, _LOWER].any() and shown[:, ~_LOWER].all()  # the probe hides every lower-body entry
    assert infill_reliability(_OffsetInfiller(0.0), m, unobs) == pytest.approx(0.0, abs=1e-7)
    # nothing of the lower body visible: no probe
    assert infill_reliability(inf, m, np.broadcast_to(_LOWER, (20, 67)).copy()) is None


def test_reliability_weight():
    assert reliability_weight(None, 0.06) == 1.0 and reliability_weight(0.2, None) == 1.0
    assert reliability_weight(0.03, 0.06) == 1.0  # a reliable infiller keeps LEMO's weight
    assert reliability_weight(0.12, 0.06, 1.0) == pytest.approx(0.5)
    assert reliability_weight(0.12, 0.06, 2.0) == pytest.approx(0.25)
    with pytest.raises(ConfigError, match="reliability_scale_m"):
        Stage3InfillConfig(reliability_scale_m=0.0)
    with pytest.raises(ConfigError, match="reliability_power"):
        Stage3InfillConfig(reliability_power=0.0)


def test_infill_term_scales_with_the_window_marker_weight():
    rng = np.random.default_rng(1)
    body = torch.as_tensor(rng.normal(size=(6, 67, 3)), dtype=torch.float32)
    target = body + 0.1
    occ = torch.zeros(6, 67, dtype=torch.bool)
    occ[2:, :5] = True

    def value(weight: float) -> float:
        t = InfillTargets(markers67=target, occluded=occ, contacts=torch.zeros(6, 4, dtype=torch.bool), marker_weight=weight)
        return float(Infill().value(SimpleNamespace(markers67=body, infill=t)))

    assert value(1.0) == pytest.approx(0.3, rel=1e-5)  # 0.1 m on each of x, y, z
    assert value(0.25) == pytest.approx(0.25 * value(1.0), rel=1e-6)
    assert value(0.0) == 0.0


# ---------------------------------------------------------------- swinging feet and their clearance

from lemo_phys.fit.stage3 import swing_frames  # noqa: E402
from lemo_phys.fit.terms.infill_clearance import FOOT_JOINTS, InfillClearance  # noqa: E402


def test_swing_frames_need_speed_along_the_floor_and_no_predicted_contact():
    T, fps = 10, 30.0
    feet = np.zeros((T, 2, 3))
    feet[:, 0, 0] = np.arange(T) * 0.02  # left foot: 0.6 m/s along x
    feet[:, 1, 2] = np.arange(T) * 0.02  # right foot: 0.6 m/s straight up (not along the floor)
    contacts = np.zeros((T, 4), bool)
    contacts[:3, 2] = True  # left toe in contact in frames 0-2
    sw = swing_frames(feet, contacts, fps, 0.25)
    assert np.array_equal(sw[:, 0], np.arange(T) >= 3) and not sw[:, 1].any()
    assert not swing_frames(feet, contacts, fps, 1.0).any()  # slower than the threshold
    assert swing_frames(feet[:1], contacts[:1], fps, 0.25).shape == (1, 2)


class _Floor:
    def distance(self, points):
        return points[..., 2]


def test_clearance_term_pushes_only_low_swinging_feet():
    T = 4
    joints = torch.zeros(T, 22, 3)
    joints[:, FOOT_JOINTS[0], 2] = torch.tensor([0.01, 0.03, 0.08, 0.0])
    joints[:, FOOT_JOINTS[1], 2] = 0.0
    swing = torch.zeros(T, 2, dtype=torch.bool)
    swing[:3, 0] = True  # the left foot swings in frames 0-2; the right foot stands (height 0: no cost)

    def ctx(j, sw, clearance=0.05):
        t = InfillTargets(markers67=torch.zeros(T, 67, 3), occluded=torch.zeros(T, 67, dtype=torch.bool),
                          contacts=torch.zeros(T, 4, dtype=torch.bool), swing=sw, clearance_m=clearance)
        return SimpleNamespace(out=SimpleNamespace(joints=j), problem=SimpleNamespace(scene=_Floor()), infill=t)

    term = InfillClearance()
    assert float(term.value(ctx(joints, swing))) == pytest.approx((0.04**2 + 0.02**2 + 0.0) / 3, rel=1e-5)
    high = joints.clone()
    high[:, FOOT_JOINTS[0], 2] = 0.06
    assert float(term.value(ctx(high, swing))) == 0.0
    assert not term.applies(ctx(joints, None)) and term.applies(ctx(joints, swing))
    j = joints.clone().requires_grad_(True)
    term.value(ctx(j, swing)).backward()
    assert (j.grad[:3, FOOT_JOINTS[0], 2] <= 0).all() and j.grad[0, FOOT_JOINTS[0], 2] < 0  # descent lifts the foot
    assert j.grad[:, FOOT_JOINTS[1]].abs().sum() == 0
    with pytest.raises(ConfigError, match="clearance_m"):
        Stage3InfillConfig(clearance_m=-0.01)


from lemo_phys.fit.stage3 import END_STRETCH_MODES, end_stretches, end_treatment, infiller_inputs  # noqa: E402


def test_end_stretches_are_the_hidden_runs_touching_a_window_end():
    occ = np.zeros((10, 5), bool)
    occ[7:, 0] = True  # reaches the end
    occ[:3, 1] = True  # reaches the start
    occ[4:6, 2] = True  # interior
    occ[:, 3] = True  # hidden throughout: no end stretch
    occ[:2, 4] = occ[6:, 4] = occ[3, 4] = True  # both ends and an interior frame
    ends = end_stretches(occ)
    assert ends[:, 0].tolist() == [False] * 7 + [True] * 3
    assert ends[:, 1].tolist() == [True] * 3 + [False] * 7
    assert not ends[:, 2].any() and not ends[:, 3].any()
    assert np.flatnonzero(ends[:, 4]).tolist() == [0, 1, 6, 7, 8, 9]
    assert not (ends & ~occ).any()


def test_end_treatment_exempts_end_stretches_from_the_window_rule():
    occ = np.zeros((10, 4), bool)
    occ[8:, 0] = True  # 20 % at the end
    occ[4:6, 1] = True  # 20 % interior
    occ[:, 2] = True  # throughout
    occ[8:, 3] = occ[2:4, 3] = True  # end and interior, 40 %
    u0, e0 = end_treatment(occ, 0.1, None)
    np.testing.assert_array_equal(u0, window_unobserved(occ, 0.1))
    assert not e0.any()
    for mode in ("estimate", "observed"):
        u, e = end_treatment(occ, 0.1, mode)
        np.testing.assert_array_equal(u[:, 0], occ[:, 0])  # end stretch kept per frame
        assert e[:, 0].tolist() == [False] * 8 + [True] * 2
        assert u[:, 1].all() and not e[:, 1].any()  # the interior stretch alone passes 0.1: whole window
        assert u[:, 2].all() and not e[:, 2].any()
        assert u[:, 3].all() and not e[:, 3].any()  # its interior part alone passes 0.1: whole window, no end
    u, e = end_treatment(occ, None, "observed")  # per frame: nothing promoted, ends still marked
    np.testing.assert_array_equal(u, occ)
    assert e[:, 0].sum() == 2 and e[:, 3].sum() == 2
    with pytest.raises(ValueError):
        end_treatment(occ, 0.1, "hold")
    assert END_STRETCH_MODES[0] is None
    with pytest.raises(ConfigError):
        Stage3InfillConfig(end_stretch="hold")


def _walk_window(t=20, speed_m_per_frame=0.04):
    """(T, 67, 3) markers of a body walking along x; marker 0 hidden after frame 15, marker 1 interior 5-9."""
    m = np.zeros((t, 67, 3), np.float32)
    m[..., 0] = np.arange(t)[:, None] * speed_m_per_frame + np.linspace(0, 0.5, 67)[None]
    occ = np.zeros((t, 67), bool)
    occ[16:, 0] = True
    occ[5:10, 1] = True
    return m, occ


def test_end_stretches_travel_gate_follows_the_body():
    m, occ = _walk_window()
    # walking 0.04 m / frame: 4 frames after the last seen one the body is 0.16 m on
    assert end_stretches(occ, m, 0.1)[:, 0].sum() == 4
    assert not end_stretches(occ, m, 0.2)[:, 0].any()
    standing = np.repeat(m[:1], len(m), 0)
    assert not end_stretches(occ, standing, 0.01).any()
    assert end_stretches(occ, standing, None)[:, 0].sum() == 4


def test_infiller_inputs_per_end_mode():
    m, occ = _walk_window()
    base = Stage3InfillConfig(window_hidden_fraction=0.1)
    u, e, g = infiller_inputs(m, occ, base)
    assert u[:, 0].all() and u[:, 1].all() and not e.any() and g is None  # 20 % and 25 %: whole window
    u, e, g = infiller_inputs(m, occ, Stage3InfillConfig(window_hidden_fraction=0.1, end_stretch="estimate"))
    np.testing.assert_array_equal(u[:, 0], occ[:, 0])  # the end stretch stays per frame ...
    assert u[:, 1].all()  # ... the interior one does not
    np.testing.assert_array_equal(g[16:, 0], m[16:, 0])  # the infiller is fed the moving estimate there
    assert np.isnan(g[:16, 0]).all() and np.isnan(g[:, 1:]).all()
    u, e, g = infiller_inputs(m, occ, Stage3InfillConfig(window_hidden_fraction=0.1, end_stretch="observed"))
    assert not u[:, 0].any() and u[:, 1].all() and e[16:, 0].all() and g is None  # given as observed, out of E_infill
    u, e, g = infiller_inputs(m, occ, Stage3InfillConfig(window_hidden_fraction=0.1, end_stretch="observed", end_travel_m=1.0))
    assert u[:, 0].all() and not e.any()  # the body moved 0.16 m only: as without the option


# ---------------------------------------------------------------- leg completion of the infiller's input mask

from lemo_phys.fit.stage3 import complete_legs  # noqa: E402
from lemo_phys.priors.infill import LEG_MARKERS  # noqa: E402


def _cols(*names):
    return [SSM2_67.index(n) for n in names]


def test_complete_legs_hides_the_triggering_leg_or_both():
    u = np.zeros((12, 67), bool)
    u[:, _cols("LTOE", "LMT1")] = True  # a left foot hidden in every frame, its ankle and shin seen
    u[:4, _cols("RHEE")] = True  # the right heel only in a third of the frames: no trigger
    u[:, _cols("LOWR")] = True  # an arm marker: never completed
    np.testing.assert_array_equal(complete_legs(u, None), u)
    side = complete_legs(u, "side")
    assert side[:, LEG_MARKERS["L"]].all() and side[:, _cols("LOWR")].all()
    np.testing.assert_array_equal(side[:, LEG_MARKERS["R"]], u[:, LEG_MARKERS["R"]])  # right leg as it was
    assert not side[:, _cols("LRSTBEEF", "LTHI")].any()  # only the training masks' leg markers are added
    both = complete_legs(u, "both")
    assert both[:, LEG_MARKERS["L"]].all() and both[:, LEG_MARKERS["R"]].all()
    assert (both >= u).all() and (side >= u).all() and (both >= side).all()  # entries are only ever added
    extra = both & ~u
    assert np.isin(np.nonzero(extra.any(0))[0], np.concatenate([LEG_MARKERS["L"], LEG_MARKERS["R"]])).all()


def test_complete_legs_triggers_on_the_rstbeef_foot_marker_and_not_on_partial_legs():
    u = np.zeros((10, 67), bool)
    u[:, _cols("RRSTBEEF")] = True
    assert complete_legs(u, "side")[:, LEG_MARKERS["R"]].all()
    u = np.zeros((10, 67), bool)
    u[:9, LEG_MARKERS["L"]] = True  # hidden in 9 of 10 frames: not in every frame
    np.testing.assert_array_equal(complete_legs(u, "both"), u)
    with pytest.raises(ValueError, match="leg_completion"):
        complete_legs(u, "legs")
    with pytest.raises(ValueError, match=r"\(T, 67\)"):
        complete_legs(np.zeros((10, 5), bool), "side")
    with pytest.raises(ConfigError, match="leg_completion"):
        Stage3InfillConfig(leg_completion="all")


def test_infill_provider_feeds_the_completed_mask_and_keeps_the_l1_set(tiny_rec, anny_model, monkeypatch):
    import lemo_phys.fit.stage3 as s3
    from lemo_phys.body.markers import SSM2_81
    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.fit.windows import Window
    from lemo_phys.io.gt import load_gt

    obs = load_observations(tiny_rec)
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors())
    T = obs.num_frames
    trans = torch.as_tensor(load_gt(tiny_rec)["trans"], dtype=torch.float32)
    params = BodyParams(torch.zeros(T, 3), trans, torch.zeros(T, anny_model.num_joints, 3), torch.zeros(1, anny_model.num_betas))

    def occlusion(problem, points, frames=slice(None), margin_m=0.1):  # the left toe hidden in every frame
        occ = np.zeros(points.shape[:2], bool)
        occ[:, SSM2_81.index("LTOE")] = True
        return occ

    monkeypatch.setattr(s3, "marker_occlusion", occlusion)
    seen = []

    class _Recorder:
        def infill(self, markers67, visible, finetune_steps=0, finetune_lr=0.0, given=None):
            seen.append(np.asarray(visible).copy())
            return SimpleNamespace(markers=np.asarray(markers67, np.float32), contacts=np.zeros((len(markers67), 4), bool))

    results = {}
    for mode in (None, "both"):
        prov = s3.InfillProvider(problem, s3.Stage3InfillConfig(occluded_keypoint_weight=1.0, leg_completion=mode))
        prov.infiller = _Recorder()
        results[mode] = prov(Window(0, 0, T, 0), params)
    l1_set = np.zeros((T, 67), bool)
    l1_set[:, SSM2_67.index("LTOE")] = True
    for mode, out in results.items():
        np.testing.assert_array_equal(out.occluded.numpy(), l1_set)  # E_infill's L1 set is the depth test's
    np.testing.assert_array_equal(~seen[0], l1_set)
    assert (~seen[1])[:, np.concatenate([LEG_MARKERS["L"], LEG_MARKERS["R"]])].all()  # the infiller sees no leg
    assert (~seen[1]).sum() == T * 16


# ---------------------------------------------------------------- per-foot gate on E_infill (sixth round)

from lemo_phys.fit.stage3 import foot_gate_weights, walking_feet  # noqa: E402
from lemo_phys.priors.infill import FOOT_MARKERS  # noqa: E402


class _CopyInfiller:
    """An infiller that returns its input markers and no contacts (the fit's own estimate)."""

    def infill(self, markers67, visible, finetune_steps=0, finetune_lr=0.0, given=None):
        return SimpleNamespace(markers=np.asarray(markers67, np.float32), contacts=np.zeros((len(markers67), 4), bool))


def _feet_moving(left_m_per_s: float, right_m_per_s: float, t: int = 30, fps: float = 30.0) -> np.ndarray:
    m = np.zeros((t, 67, 3))
    m[..., 2] = 0.5
    time_s = np.arange(t) / fps
    m[:, FOOT_MARKERS["L"], 0] = (left_m_per_s * time_s)[:, None]
    m[:, FOOT_MARKERS["R"], 1] = (right_m_per_s * time_s)[:, None]
    m[:, FOOT_MARKERS["R"], 2] = 0.05 + 0.5 * time_s[:, None]  # vertical motion does not count
    return m


def test_walking_feet_is_the_net_floor_travel_of_the_foot_markers():
    m = _feet_moving(1.0, 0.0)
    np.testing.assert_array_equal(walking_feet(m, 30.0, 0.5), [True, False])
    np.testing.assert_array_equal(walking_feet(m, 30.0, 1.1), [False, False])
    np.testing.assert_array_equal(walking_feet(_feet_moving(0.3, 0.8), 30.0, 0.5), [False, True])
    np.testing.assert_array_equal(walking_feet(m[:1], 30.0, 0.0), [False, False])
    # a still foot that jitters fast (0.02 m back and forth every frame: 0.6 m/s mean speed) does not travel
    jit = np.zeros((30, 67, 3))
    jit[1::2, FOOT_MARKERS["L"], 0] = 0.02
    assert not walking_feet(jit, 30.0, 0.1)[0]
    # a foot that steps once (0.45 m in 10 of 30 frames, 29 frames = 0.967 s) travels 0.47 m/s net
    step = np.zeros((30, 67, 3))
    step[10:20, FOOT_MARKERS["L"], 0] = (np.linspace(0.05, 0.45, 10))[:, None]
    step[20:, FOOT_MARKERS["L"], 0] = 0.45
    assert walking_feet(step, 30.0, 0.4)[0] and not walking_feet(step, 30.0, 0.5)[0]


def test_foot_gate_weights_cover_the_walking_leg_only():
    assert foot_gate_weights(np.array([False, False]), 5, 0.0) is None
    w = foot_gate_weights(np.array([True, False]), 5, 0.2)
    assert w.shape == (5, 67)
    left = list(LEG_MARKERS["L"]) + [SSM2_67.index("LRSTBEEF")]
    np.testing.assert_allclose(w[:, left], 0.2)
    rest = np.setdiff1d(np.arange(67), left)
    np.testing.assert_allclose(w[:, rest], 1.0)
    assert (foot_gate_weights(np.array([True, True]), 5, 0.0) == 0).sum() == 5 * 18
    wf = foot_gate_weights(np.array([False, True]), 5, 0.0, "foot")
    gated = np.nonzero((wf == 0).all(0))[0]
    assert set(np.array(SSM2_67)[gated]) == {"RHEE", "RTOE", "RMT1", "RMT5", "RRSTBEEF", "RANK"} and (wf[:, ~np.isin(np.arange(67), gated)] == 1).all()
    with pytest.raises(ValueError):
        foot_gate_weights(np.array([True, True]), 5, 0.0, "knee")
    with pytest.raises(ConfigError):
        Stage3InfillConfig(foot_gate_markers="knee")
    with pytest.raises(ValueError):
        foot_gate_weights(np.array([True]), 5, 0.0)
    with pytest.raises(ConfigError):
        Stage3InfillConfig(foot_gate_weight=1.5)
    with pytest.raises(ConfigError):
        Stage3InfillConfig(foot_gate_speed_m_per_s=-0.1)


def test_infill_term_entry_weights_keep_the_mean_over_all_occluded_entries():
    rng = np.random.default_rng(2)
    body = torch.as_tensor(rng.normal(size=(6, 67, 3)), dtype=torch.float32)
    target = body + 0.1
    occ = torch.zeros(6, 67, dtype=torch.bool)
    occ[:, :4] = True

    def value(entry_weight) -> float:
        t = InfillTargets(markers67=target, occluded=occ, contacts=torch.zeros(6, 4, dtype=torch.bool), entry_weight=entry_weight)
        return float(Infill().value(SimpleNamespace(markers67=body, infill=t)))

    w = torch.ones(6, 67)
    w[:, :2] = 0.0  # half the occluded entries gated out
    assert value(None) == pytest.approx(0.3, rel=1e-5)
    assert value(torch.ones(6, 67)) == pytest.approx(value(None), rel=1e-6)
    assert value(w) == pytest.approx(0.15, rel=1e-5)  # not renormalised to 0.3


def test_infill_provider_gates_the_walking_leg(tiny_rec, anny_model, monkeypatch):
    import lemo_phys.fit.stage3 as s3
    from lemo_phys.body.markers import SSM2_81
    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.fit.windows import Window
    from lemo_phys.io.gt import load_gt

    obs = load_observations(tiny_rec)
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors())
    T = obs.num_frames
    trans = torch.as_tensor(load_gt(tiny_rec)["trans"], dtype=torch.float32)
    trans[:, 0] = torch.arange(T) / obs.fps * 1.0  # the body (both feet) moves at 1 m/s along x
    params = BodyParams(torch.zeros(T, 3), trans, torch.zeros(T, anny_model.num_joints, 3), torch.zeros(1, anny_model.num_betas))

    def occlusion(problem, points, frames=slice(None), margin_m=0.1):
        occ = np.zeros(points.shape[:2], bool)
        occ[:, SSM2_81.index("LTOE")] = True
        return occ

    monkeypatch.setattr(s3, "marker_occlusion", occlusion)

    outs = {}
    for speed in (None, 0.5, 2.0):
        prov = s3.InfillProvider(problem, s3.Stage3InfillConfig(occluded_keypoint_weight=1.0, foot_gate_speed_m_per_s=speed))
        prov.infiller = _CopyInfiller()
        outs[speed] = (prov(Window(0, 0, T, 0), params), prov.stats[-1]["gated_feet"])
    assert outs[None][0].entry_weight is None and outs[2.0][0].entry_weight is None
    w = outs[0.5][0].entry_weight.numpy()
    assert outs[0.5][1] == [True, True]
    assert (w[:, SSM2_67.index("LTOE")] == 0).all() and (w[:, SSM2_67.index("C7")] == 1).all()
    np.testing.assert_array_equal(outs[0.5][0].occluded.numpy(), outs[None][0].occluded.numpy())


from lemo_phys.fit.stage3 import depth_exclusion  # noqa: E402


def test_depth_exclusion_is_the_vertices_near_the_filled_markers_per_frame():
    T = 3
    markers = np.zeros((T, 67, 3))
    markers[:, :, 0] = np.arange(67)[None] * 10.0  # markers 10 m apart along x
    surface = np.array([[[0.05, 0, 0], [10.02, 0, 0], [5.0, 0, 0]]] * T)  # near marker 0, near marker 1, near none
    filled = np.zeros((T, 67), bool)
    filled[0, 0] = True  # frame 0 fills marker 0
    filled[1, 1] = True  # frame 1 fills marker 1; frame 2 fills nothing
    out = depth_exclusion(surface, markers, filled, 0.1)
    np.testing.assert_array_equal(out, [[True, False, False], [False, True, False], [False, False, False]])
    assert not depth_exclusion(surface, markers, filled, 0.01).any()  # both vertices farther than 1 cm
    with pytest.raises(ValueError):
        depth_exclusion(surface[:2], markers, filled, 0.1)
    with pytest.raises(ConfigError):
        Stage3InfillConfig(depth_exclude_radius_m=0.0)


def test_drop_visible_leaves_e_d_without_the_dropped_vertices(tiny_rec, anny_model):
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params

    obs = load_observations(tiny_rec)
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors())
    truth = motion_params(read_amass(tiny_rec / "gt.npz"), anny_model)
    sl = slice(2, 6)
    problem.refresh_visibility(_frames(truth, sl), sl)
    before = problem.visible.clone()
    assert before[sl].any()
    drop = torch.zeros(4, before.shape[1], dtype=torch.bool)
    seen = torch.nonzero(before[2]).flatten()
    drop[0, seen[: len(seen) // 2]] = True  # frame 2 loses half its visible vertices
    problem.drop_visible(drop, sl)
    assert problem.visible[2].sum() == before[2].sum() - len(seen) // 2
    assert torch.equal(problem.visible[3:6], before[3:6]) and torch.equal(problem.visible[:2], before[:2])
    # E_D's compact index holds exactly the remaining visible vertices
    kept = problem.vis_idx[2][problem.vis_valid[2]]
    assert set(kept.tolist()) == set(torch.nonzero(problem.visible[2]).flatten().tolist())


def _frames(p, sl):
    from lemo_phys.body.model import BodyParams

    return BodyParams(p.global_orient[sl], p.transl[sl], p.body_pose[sl], p.betas)


def test_infill_provider_excludes_the_filled_leg_from_e_d(tiny_rec, anny_model, monkeypatch):
    import lemo_phys.fit.stage3 as s3
    from lemo_phys.body.markers import SSM2_81
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.fit.windows import Window
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params

    obs = load_observations(tiny_rec)
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors())
    params = motion_params(read_amass(tiny_rec / "gt.npz"), anny_model)
    T = obs.num_frames

    def occlusion(problem, points, frames=slice(None), margin_m=0.1):
        occ = np.zeros(points.shape[:2], bool)
        if points.shape[1] == len(SSM2_81):
            occ[:, SSM2_81.index("LTOE")] = True
        return occ

    monkeypatch.setattr(s3, "marker_occlusion", occlusion)

    outs = {}
    for radius in (None, 0.08):
        prov = s3.InfillProvider(problem, s3.Stage3InfillConfig(occluded_keypoint_weight=1.0, depth_exclude_radius_m=radius))
        prov.infiller = _CopyInfiller()
        outs[radius] = prov(Window(0, 0, T, 0), params)
    assert outs[None].depth_exclude is None
    excl = outs[0.08].depth_exclude.numpy()
    with torch.no_grad():
        out = problem.forward(params)
    surface = out.vertices[:, problem.points.surface].numpy()
    toe = out.vertices[:, problem.points.markers[SSM2_81.index("LTOE")]].numpy()
    near = np.linalg.norm(surface - toe[:, None], axis=-1) < 0.08
    np.testing.assert_array_equal(excl, near)  # the left toe's neighbourhood, in every frame
    assert excl.any() and excl.mean() < 0.1
