"""Tests for the tracking verdict over several MPC runs of one motion and for the stance glide.

* :func:`lemo_phys.physics.checks.tracking_rule.median_criteria`: constructed per-run criteria
  give the median run per criterion (ranked by the excess over the limit), one run reproduces
  that run's criteria, a criterion some runs lack is judged over the others;
* :func:`lemo_phys.physics.tracking.stance_glide_m_per_s`: a reference gliding at 0.15 m/s over
  held soles gives 0.15 m/s (as the stance-gap rate does), gap changes that point different
  ways from stance to stance cancel (where the stance-gap rate adds their lengths);
* :func:`lemo_phys.physics.checks.tracking.evaluate` with ``CheckConfig.tracking_seeds = 3`` on a
  standing body: three MPC runs (seeds 0, 1, 2), each criterion taken from one of them, and with
  one seed the verdict of the single run.

World z-up, metres, seconds.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.physics.checks import CheckConfig
from lemo_phys.physics.checks.result import Criterion
from lemo_phys.physics.checks.tracking_rule import MPC_RULE_LIMITS, median_criteria, support_criteria
from lemo_phys.physics.tracking import stance_gap_rates, stance_glide_m_per_s


def _runs(values: list[tuple[float, float]]) -> list[tuple[Criterion, ...]]:
    """Per run: criterion "a" with value v_a (limit 10) and "b" with value v_b (limit 1)."""
    return [(Criterion("a", va, 10.0, "mm"), Criterion("b", vb, 1.0, "m g")) for va, vb in values]


def test_median_criteria_takes_the_median_run_per_criterion():
    runs = _runs([(12.0, 0.5), (8.0, 2.0), (11.0, 0.9)])  # a: 2 of 3 fail; b: 2 of 3 pass
    crit, which = median_criteria(runs)
    assert [c.label for c in crit] == ["a", "b"]
    assert crit[0].value == 11.0 and not crit[0].passed and which[0] == 2  # the median excess of a: +1
    assert crit[1].value == 0.9 and crit[1].passed and which[1] == 2  # b: excess -0.5, +1, -0.1 -> -0.1
    # per criterion, not per run: run 0 fails a, run 1 fails b; the median verdict passes neither a
    # nor needs one run to pass both
    crit, which = median_criteria(_runs([(12.0, 0.5), (8.0, 2.0), (9.0, 0.8)]))
    assert all(c.passed for c in crit) and which == [2, 2]


def test_median_criteria_of_one_run_is_that_run_and_even_counts_take_the_lower_middle():
    one = _runs([(12.0, 0.5)])
    crit, which = median_criteria(one)
    assert crit == one[0] and which == [0, 0]
    crit, _ = median_criteria(_runs([(12.0, 0.5), (9.0, 3.0)]))  # two runs: the better of the two
    assert crit[0].value == 9.0 and crit[1].value == 0.5
    crit, _ = median_criteria(_runs([(12.0, 0.5), (9.0, 3.0), (13.0, 0.2), (14.0, 0.1)]))  # four: rank 1
    assert crit[0].value == 12.0 and not crit[0].passed and crit[1].value == 0.2


def test_median_criteria_ranks_a_missing_value_last_and_judges_a_criterion_over_the_runs_that_have_it():
    runs = [(Criterion("a", float("nan"), 10.0, "mm"),), (Criterion("a", 9.0, 10.0, "mm"), Criterion("gap", 5.0, 4.0, "cm/s")),
            (Criterion("a", float("nan"), 10.0, "mm"),)]  # fmt: skip
    crit, which = median_criteria(runs)
    assert np.isnan(crit[0].value) and not crit[0].passed  # two of three runs have no value: fails
    assert crit[1].label == "gap" and which[1] == 1 and not crit[1].passed
    with pytest.raises(ValueError):
        median_criteria([])


def _soles(T: int, v_ref: np.ndarray, lift_every: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One sole point held on the floor at 30 fps, the reference's moving at ``v_ref`` (T, 2) m/s
    (per frame); every ``lift_every`` frames both lift 10 cm for 2 frames (a new stance)."""
    sim = np.zeros((T, 1, 3))
    sim[..., 2] = 0.005
    ref = sim.copy()
    ref[1:, 0, :2] = np.cumsum(v_ref[:-1], axis=0) / 30.0
    if lift_every:
        for t in range(lift_every, T, lift_every):
            sim[t : t + 2, :, 2] = ref[t : t + 2, :, 2] = 0.1
    return sim, ref


def test_stance_glide_is_the_glide_speed_and_cancels_changes_that_point_different_ways():
    T = 60
    glide = _soles(T, np.tile([0.0, 0.15], (T, 1)), lift_every=12)
    v, total_s = stance_glide_m_per_s(*glide, 30.0)
    rate, dur = stance_gap_rates(*glide, 30.0)
    assert len(rate) == 5 and v == pytest.approx(0.15, abs=1e-9) and total_s == pytest.approx(dur.sum())
    # stance after stance the reference sole creeps 0.1 m/s one way, then back: the rate sees
    # 0.1 m/s, the glide ~0
    v_back = np.zeros((T, 2))
    for i, t in enumerate(range(0, T, 12)):
        v_back[t : t + 12, 0] = 0.1 * (-1) ** i
    back = _soles(T, v_back, lift_every=12)
    rate, dur = stance_gap_rates(*back, 30.0)
    v, _ = stance_glide_m_per_s(*back, 30.0)
    assert np.allclose(rate, 0.1) and v < 0.025  # 5 stances: one is left over uncancelled (0.1 / 5 = 0.02)
    assert stance_glide_m_per_s(np.zeros((2, 1, 3)), np.zeros((2, 1, 3)), 30.0) == (None, 0.0)


def test_the_glide_criterion_gets_its_allowance_over_the_stance_time():
    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", max_tracking_stance_glide=0.05,
                      tracking_stance_glide_allowance_m=0.02)  # fmt: skip
    (c,) = support_criteria({"stance_glide_m_per_s": 0.08, "stance_seconds": 0.5}, cfg)
    assert c.limit == pytest.approx(100.0 * (0.05 + 0.02 / 0.5)) and c.passed  # 9 cm/s
    (c,) = support_criteria({"stance_glide_m_per_s": 0.08, "stance_seconds": 2.0}, cfg)
    assert not c.passed  # 6 cm/s
    assert support_criteria({"stance_glide_m_per_s": None, "stance_seconds": 0.0}, cfg) == ()


@pytest.fixture(scope="module")
def stand(world):
    from lemo_phys.physics.tracking_mpc import default_config
    from tests.physics.floor_world import standing_qpos

    hum, model = world
    return model, standing_qpos(hum, model, 20), replace(default_config(), samples=8, horizon_s=0.1)


def test_evaluate_over_three_seeds_judges_each_criterion_on_one_of_the_three_runs(stand):
    from lemo_phys.physics.checks import tracking
    from lemo_phys.physics.tracking_mpc import track_motion_mpc

    model, q, mc = stand
    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", tracking_seeds=3, **MPC_RULE_LIMITS)
    out = tracking.evaluate(model, q, 30.0, cfg, mc)
    runs = out.details["tracking"]["runs"]
    assert [r["seed"] for r in runs] == [0, 1, 2] and out.summary["tracking_runs"] == 3
    assert out.verdict.status == "pass", out.verdict
    assert "median of 3 MPC runs" in out.verdict.reason
    errs = sorted(1000.0 * r["mean_joint_error_m"] for r in runs)
    err_c = next(c for c in out.verdict.criteria if c.label.startswith("mean joint error"))
    assert err_c.value == pytest.approx(errs[1])  # the median run's joint error
    # one seed: the single run's verdict, the same numbers as judging that run
    one = tracking.evaluate(model, q, 30.0, replace(cfg, tracking_seeds=1), mc)
    again = tracking.evaluate(model, q, 30.0, replace(cfg, tracking_seeds=1), mc, result=track_motion_mpc(model, q, 30.0, mc))
    assert one.summary["tracking_runs"] == 1 and one.details["tracking"]["runs"] is None
    assert [c.value for c in one.verdict.criteria] == [c.value for c in again.verdict.criteria]
    assert one.verdict.criteria[1].value == pytest.approx(1000.0 * runs[0]["mean_joint_error_m"])
