"""Refinement against the MuJoCo simulation (``lemo_phys.physics.refine_sim``) on tiny motions.

A standing Anny body on the floor plane (``tests/physics/floor_world.py`` world), a few frames,
the feed-forward tracker (fast) or a short MPC; fit iterations kept small. World z-up, metres,
seconds; qpos root quaternion wxyz.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.errors import ConfigError, InputFileError
from lemo_phys.io.amass import read_amass, write_motion_npz
from lemo_phys.io.motion import body_motion
from lemo_phys.mocap.grounding import ground_params
from lemo_phys.physics.human import HumanWorld
from lemo_phys.physics.refine import RefineConfig
from lemo_phys.physics.refine_sim import (
    SimRefineConfig,
    default_config,
    highpass,
    lowpass_matrix,
    refine_against_simulation,
    select_round,
    write_refined,
)

FPS = 30.0


def _standing(body, T: int, dz: float = 0.0):
    p = body.empty_params(T)
    ground_params(body, p, FPS)
    p.transl[:, 2] += dz
    return body_motion(body, p, FPS)


@pytest.fixture(scope="module")
def floor(anny_model, world) -> HumanWorld:
    hum, model = world
    return HumanWorld(hum, model, 0.0)


def _cfg(**kw) -> SimRefineConfig:
    fit = RefineConfig(iterations=25, lr=0.01, vertex_stride=25, w_flight=0.0, w_balance=0.0)
    return dataclasses.replace(SimRefineConfig(controller="feedforward", rounds=1, fit=fit), **kw)


def test_lowpass_keeps_constants_and_highpass_removes_them():
    G = lowpass_matrix(20, 3.0)
    assert np.allclose(G.sum(axis=1), 1.0)
    x = np.full((20, 2, 3), 0.7)
    assert np.allclose(highpass(x, 3.0), 0.0)
    spike = np.zeros((20, 1, 3))
    spike[10] = 1.0
    assert highpass(spike, 3.0)[10, 0, 0] > 0.8  # a one-frame jump is high-pass


def test_a_floating_motion_comes_down_to_the_floor(anny_model, floor):
    motion = _standing(anny_model, T=12, dz=0.06)  # hovering 6 cm
    # the contact terms alone: the default still_accel term (the update kept smooth where the body
    # stands) slows this 12-frame, 25-iteration descent to 1.2 cm. The objective does not resist it
    # (the full descent scores lower with the term than where Adam stops); Adam's per-parameter steps
    # are scaled down by the stiff term's gradients (docs/physics_refine.md round 7)
    res = refine_against_simulation(motion, anny_model, floor, None, smoothness_prior=None, config=_cfg(w_still_accel=0.0), progress=False)
    assert [r["round"] for r in res.rounds] == [0, 1]
    assert "floating" in res.rounds[0]["failed"] or "ghost_force" in res.rounds[0]["failed"]
    assert res.chosen == 1
    drop = float(np.mean(motion.trans[:, 2] - res.motion.trans[:, 2]))
    assert 0.03 < drop < 0.09, drop
    # it no longer floats (ghost force on this 12-frame, 25-iteration fit sits at its limit and
    # flips with float rounding, so it is not asserted)
    assert "floating" in res.rounds[0]["failed"] and "floating" not in res.rounds[1]["failed"]
    # the simulated counterpart exists and the simulated body stands too
    assert res.simulated.valid_frames() == 12 and not res.simulated.fell
    s = res.summary()
    assert s["method"] == "sim" and s["chosen_round"] == 1 and s["simulated"]["frames"] == 12


def test_a_clean_standing_motion_is_left_almost_unchanged(anny_model, floor, tmp_path):
    motion = _standing(anny_model, T=12)
    res = refine_against_simulation(motion, anny_model, floor, None, smoothness_prior=None, config=_cfg(), progress=False)
    assert res.rounds[0]["failed"] == []
    d = np.linalg.norm(np.asarray(res.motion.joints) - np.asarray(motion.joints), axis=-1)
    assert d.mean() < 0.005 and d.max() < 0.02, (d.mean(), d.max())
    a, b = write_refined(tmp_path, res, floor, anny_model)
    assert read_amass(a).n_frames == 12 and read_amass(b).n_frames == 12
    assert len(res.round_motions) == 2 and res.round_motions[0] is motion  # every round's motion, the input first
    assert res.round_motions[res.chosen] is res.motion
    assert not list(tmp_path.glob("*.tmp*"))  # atomic: no temporary file left


def test_bad_options_and_inputs(anny_model, floor):
    with pytest.raises(ConfigError, match="controller"):
        SimRefineConfig(controller="pid")
    with pytest.raises(ConfigError, match="rounds"):
        SimRefineConfig(rounds=-1)
    with pytest.raises(ConfigError, match="highpass_sigma_s"):
        SimRefineConfig(highpass_sigma_s=0.0)
    with pytest.raises(ConfigError, match="dynamics_joints"):
        SimRefineConfig(dynamics_joints=(30,))
    with pytest.raises(ConfigError, match="fall_counts_as_check"):
        SimRefineConfig(fall_counts_as_check=1)
    assert default_config().controller in ("mpc", "feedforward")
    with pytest.raises(InputFileError, match="3 frames"):
        refine_against_simulation(_standing(anny_model, T=2), anny_model, floor, None, config=_cfg())


def test_physics_cli_refine_method(anny_model, tmp_path):
    from lemo_phys.app.cli import app

    hover = tmp_path / "hover.npz"
    write_motion_npz(hover, _standing(anny_model, T=10, dz=0.05))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["physics", str(hover), "--out", str(out), "--no-simulate", "--frames", "0",
                                   "--refine", "--refine-method", "sim", "--iterations", "5"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "report.json").read_text())
    ref = doc["extra"]["refinement"]
    assert ref["method"] == "sim" and "simulation" in ref and ref["simulation"]["rounds"][0]["round"] == 0
    assert (out / "refined_simulated.npz").is_file() and read_amass(out / "refined.npz").n_frames == 10
    bad = CliRunner().invoke(app, ["physics", str(hover), "--out", str(tmp_path / "o2"), "--refine", "--refine-method", "pid"])
    assert bad.exit_code == 2 and "--refine-method" in bad.output


def test_run_physics_refuses_an_unknown_method(tmp_path):
    from lemo_phys.app.runs import run_physics
    from lemo_phys.errors import OptionError

    with pytest.raises(OptionError, match="refine method 'pid'"):
        run_physics([tmp_path / "m.npz"], None, tmp_path / "o", refine=True, refine_method="pid")


def test_ghost_frame_weights_mark_the_burst_and_its_neighbours():
    from lemo_phys.physics.refine_sim import ghost_frame_weights

    g = np.zeros(12)
    g[6] = 0.3  # twice a 0.15 m g limit
    g[2] = 0.05  # below the onset (half the limit)
    w = ghost_frame_weights(g, 0.15, 0.5)
    assert np.flatnonzero(w).tolist() == [5, 6, 7]
    assert np.isclose(w[6], 1.5)
    with pytest.raises(ConfigError):
        SimRefineConfig(w_ghost=-1.0)
    with pytest.raises(ConfigError):
        SimRefineConfig(ghost_accel_scale_m_per_s2=0.0)


def test_ghost_frame_weights_spread():
    from lemo_phys.physics.refine_sim import ghost_frame_weights

    g = np.zeros(12)
    g[6] = 0.3
    assert np.flatnonzero(ghost_frame_weights(g, 0.15, 0.5, 3)).tolist() == [3, 4, 5, 6, 7, 8, 9]
    assert np.flatnonzero(ghost_frame_weights(g, 0.15, 0.5, 0)).tolist() == [6]
    with pytest.raises(ConfigError):
        SimRefineConfig(ghost_spread_frames=-1)
    # a sustained ghost force (a floating motion) is not a burst
    assert not ghost_frame_weights(np.full(12, 1.0), 0.15, 0.5, 3).any()


def test_sole_slide_counts_the_slower_patch_of_a_foot_in_contact():
    from types import SimpleNamespace

    import torch

    from lemo_phys.physics.refine_sim import _sole_term, sole_contact_pairs

    T = 6
    fic = np.zeros((T, 2), bool)
    fic[1:5, 0] = True  # left foot on the surface in frames 1-4 (the check's order: left, right)
    pairs = sole_contact_pairs(fic, ["left", "right"])
    assert pairs[:, 0].tolist() == [False, True, True, True, False] and not pairs[:, 1].any()
    assert sole_contact_pairs(fic[:, ::-1], ["right", "left"])[:, 0].tolist() == pairs[:, 0].tolist()
    sizes = [2, 2, 2, 2]  # L heel, R heel, L toe, R toe: 2 vertices each
    cfg = SimRefineConfig(w_sole_slide=1.0)
    term = _sole_term(pairs, sizes, 1, cfg, FPS)
    v = torch.zeros(T, 1 + 8 + 1, 3)  # one vertex before, the patches, one after (n_after = 1)
    t = torch.arange(T, dtype=torch.float32)
    v[:, 1:3, 0] = 0.01 * t[:, None]  # left heel rolls forward at 0.3 m/s
    still = term(SimpleNamespace(vertices=v), 0, T)["sole_slide"][1]
    assert float(still) == pytest.approx(0.0, abs=1e-9)  # the left toe is still: the foot rolls, no slide
    v[:, 5:7, 0] = 0.02 * t[:, None]  # now the left toe slides too (0.6 m/s): the slower patch, 0.3 m/s, counts
    slid = float(term(SimpleNamespace(vertices=v), 0, T)["sole_slide"][1])
    assert slid == pytest.approx((0.01 * FPS) ** 2 / 0.05**2, rel=1e-4)
    v[:, 3:5, 1] = 0.05 * t[:, None]  # the right foot's slide is not counted (not in contact)
    assert float(term(SimpleNamespace(vertices=v), 0, T)["sole_slide"][1]) == pytest.approx(slid, rel=1e-6)
    with pytest.raises(ConfigError):
        SimRefineConfig(sole_slide_scale_m_per_s=0.0)


def _row(failed: list[str], fell: bool, resid: float | None) -> dict:
    return {"failed": failed, "tracking": {"fell": fell, "mean_residual_force_m_g": resid}}


def test_select_round_counts_a_fall_as_a_failed_check_or_only_as_a_tie_break():
    # round 0 fails one report check and is tracked; round 1 passes every check but fell in the MPC
    rows = [_row(["ghost_force"], False, 0.025), _row([], True, 0.068)]
    assert select_round(rows, fall_counts_as_check=True) == 0  # 1 + 0 vs 0 + 1: tie, the residual decides
    assert select_round(rows, fall_counts_as_check=False) == 1  # the report's checks alone decide
    # equal checks: the fall breaks the tie before the residual under either rule
    rows = [_row([], True, 0.01), _row([], False, 0.05)]
    assert select_round(rows, fall_counts_as_check=False) == 1
    assert select_round(rows, fall_counts_as_check=True) == 1
    # fewer failed checks wins even against a smaller residual; a missing residual ranks last; ties keep the earliest
    rows = [_row(["a", "b"], False, 0.01), _row(["a"], False, None), _row(["a"], False, None)]
    assert select_round(rows) == 1 and select_round(rows, fall_counts_as_check=False) == 1
    rows = [_row(["a"], True, 0.2), _row(["a"], True, 0.1)]
    assert select_round(rows) == 1
    # tie_break "earliest": equal checks keep the earlier round whatever the residual; more passed checks still win
    rows = [_row([], False, 0.03), _row([], False, 0.01)]
    assert select_round(rows) == 1 and select_round(rows, tie_break="earliest") == 0
    rows = [_row(["balance"], False, 0.03), _row([], False, 0.05)]
    assert select_round(rows, tie_break="earliest") == 1
    # "input-if-plausible": the earlier of rounds that pass everything, the residual among rounds that fail as many
    rows = [_row([], False, 0.03), _row([], False, 0.01)]
    assert select_round(rows, tie_break="input-if-plausible") == 0
    rows = [_row(["floating"], False, 0.30), _row(["ghost_force"], False, 0.05)]
    assert select_round(rows, tie_break="input-if-plausible") == 1 and select_round(rows, tie_break="earliest") == 0
    rows = [_row([], True, 0.02), _row([], True, 0.01)]  # both fell: not plausible, the residual decides
    assert select_round(rows, tie_break="input-if-plausible") == 1
    with pytest.raises(ValueError, match="tie_break"):
        select_round(rows, tie_break="latest")
    with pytest.raises(ConfigError, match="round_tie_break"):
        SimRefineConfig(round_tie_break="latest")


def test_bench_reselect_picks_the_round_from_its_stored_scores():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("bench_refine", Path(__file__).resolve().parents[2] / "scripts" / "bench_refine.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    s0, s1 = {"MPJPE_m": 0.03, "tag": 0}, {"MPJPE_m": 0.031, "tag": 1}
    row = {"chosen_round": 0, "after": s0,
           "rounds": [_row(["ghost_force"], False, 0.025) | {"round": 0, "scores": s0}, _row([], True, 0.068) | {"round": 1, "scores": s1}]}
    assert bench.reselect(row, fall_counts_as_check=True)["after"]["tag"] == 0
    out = bench.reselect(row, fall_counts_as_check=False)
    assert out["chosen_round"] == 1 and out["after"]["tag"] == 1 and row["after"]["tag"] == 0  # the input row is not changed
    tie = row | {"rounds": [_row([], False, 0.05) | {"round": 0, "scores": s0}, _row([], False, 0.01) | {"round": 1, "scores": s1}]}
    assert bench.reselect(tie, True)["after"]["tag"] == 1 and bench.reselect(tie, True, "earliest")["after"]["tag"] == 0
    old = {"chosen_round": 0, "after": s0, "rounds": [_row([], False, 0.1) | {"round": 0}]}  # an older row: no per-round scores
    assert bench.reselect(old, fall_counts_as_check=False) is old


def test_contact_gap_closing_reaches_the_fit(anny_model, floor):
    """A standing input that hovers 4 cm and slides 15 cm out and back in frames 5-10 and claims no
    contact there: with ``contact_gap_max_s`` the fit enforces the feet's contacts over the gap."""
    from lemo_phys.body.markers import FOOT_CONTACT_MARKERS

    T = 16
    p = anny_model.empty_params(T)
    ground_params(anny_model, p, FPS)
    p.transl[5:11, 2] += 0.04
    p.transl[5:11, 0] += np.array([0.05, 0.10, 0.15, 0.15, 0.10, 0.05], dtype=np.float32)  # a 1.5 m/s slide out and back
    motion = body_motion(anny_model, p, FPS)
    labels = np.ones((T, 4), bool)
    labels[5:11] = False
    motion = dataclasses.replace(motion, contacts=labels, contact_names=tuple(FOOT_CONTACT_MARKERS))
    off = refine_against_simulation(motion, anny_model, floor, None, smoothness_prior=None,
                                    config=_cfg(contacts="both", contact_gap_max_s=0.0, flat_foot_speed_m_per_s=0.0, flat_foot_closed_gaps=False),
                                    progress=False)  # fmt: skip
    on = refine_against_simulation(motion, anny_model, floor, None, smoothness_prior=None,
                                   config=_cfg(contacts="both", contact_gap_max_s=1.0), progress=False)  # fmt: skip
    c_off, c_on = np.asarray(off.round_motions[1].contacts, bool), np.asarray(on.round_motions[1].contacts, bool)
    assert not c_off[5:11].all()
    assert c_on[5:11].all()
