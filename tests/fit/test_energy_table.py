"""The fit energy as a table of terms: every term's value on a fixed small problem.

REFERENCE holds the values that the if-chain ``FitProblem.energy`` gave on this problem before
it became a loop over :data:`lemo_phys.fit.terms.TERMS`; the loop must give the same numbers
(``clearance``, a later term, and the totals it enters: recorded when it was added).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

N_FRAMES = 12
REC = "SynDemo_s02_01"

#: every term on, at weights of the size the stages use
ALL_WEIGHTS = dict(joints=1.0, depth=2e5, pose=1.0, bend=10.0, shape=10.0, contact=1e4, collision=1000.0, smooth=2e3,
                   l2_velocity=200.0, l2_acceleration=4.0, dct=2e5, fric_normal=2000.0, fric_tangent=2000.0,
                   infill=2000.0, infill_contact=1500.0, clearance=1e4, anchor=1e5, depth_anchor=3e5)  # fmt: skip


def build_problem(model, root: Path):
    """A 12-frame synthetic walk, its recording, and a perturbed motion on the ground plane."""
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.pipeline import load_stage_params
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.priors.pose_prior import PosePrior
    from lemo_phys.priors.smoothness import SmoothnessPrior
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    walk = synthetic_walk(model, N_FRAMES, 30.0, 0.8)  # 30 fps, 0.8 m/s
    synthesize_recording(walk, load_demo_scene(), root, REC, seed=5, calibration=small_calibration(), body_model=model, progress=False)
    rec = root / "recordings" / REC
    obs = load_observations(rec)
    problem = FitProblem(model, obs, GroundPlane(0.0), Priors(pose=PosePrior.load(), smooth=SmoothnessPrior.load()))
    truth = load_stage_params(rec / "gt.npz", model)
    g = torch.Generator().manual_seed(3)
    params = dataclasses.replace(
        truth,
        global_orient=truth.global_orient + 0.03 * torch.randn(truth.global_orient.shape, generator=g),
        transl=truth.transl + 0.02 * torch.randn(truth.transl.shape, generator=g) - torch.tensor([0.0, 0.0, 0.015]),
        body_pose=truth.body_pose + 0.08 * torch.randn(truth.body_pose.shape, generator=g),
        betas=truth.betas + 0.3 * torch.randn(truth.betas.shape, generator=g),
    )
    return problem, truth, params


def stage3_inputs(problem, truth, params):
    """Infill targets, a window-overlap anchor and the references the stages set."""
    from lemo_phys.fit.problem import InfillTargets

    g = torch.Generator().manual_seed(4)
    T = params.num_frames
    with torch.no_grad():
        from lemo_phys.body.markers import SSM2_67

        m67 = problem.model(truth, return_vertices=False, markers=SSM2_67).markers
        ref = problem.model(truth, return_vertices=False).joints
    targets = InfillTargets(
        markers67=m67 + 0.01 * torch.randn(m67.shape, generator=g),
        occluded=torch.rand(T, 67, generator=g) < 0.3,
        contacts=torch.rand(T, 4, generator=g) < 0.5,
        keypoint_scale=torch.where(torch.rand(T, 25, generator=g) < 0.2, 0.3, 1.0),
        hold_distance_m=0.03,
        swing=torch.rand(T, 2, generator=g) < 0.5,
        clearance_m=0.05,
    )
    fw = torch.linspace(1.0, 0.0, T)
    fw[T // 2 :] = 0.0
    problem.refresh_visibility(params)
    problem.set_depth_reference(truth)
    problem.set_friction_contacts(params, held=(targets.contacts, targets.hold_distance_m))
    return targets, (ref, fw)


def evaluate_all(model, root: Path) -> dict[str, dict[str, float]]:
    """The terms of each case (all terms on; a Stage-1 subset without the stages' state)."""
    from lemo_phys.fit.problem import Weights

    problem, truth, params = build_problem(model, root)
    res: dict[str, dict[str, float]] = {}
    problem.refresh_visibility(params)
    with torch.no_grad():  # before the stages' state: E_fric's contact set from the SDF
        res["stage1"] = problem.energy(params, Weights(joints=1.0, depth=2e5, pose=5.0, bend=20.0, shape=30.0, collision=200.0, contact=1e3))[1]
        res["fric_from_sdf"] = problem.energy(params, Weights(joints=0.0, fric_normal=2000.0, fric_tangent=500.0))[1]
    targets, anchor = stage3_inputs(problem, truth, params)
    with torch.no_grad():
        res["all"] = problem.energy(params, Weights(**ALL_WEIGHTS), infill=targets, anchor=anchor)[1]
        half = slice(2, 10)
        sub = params.slice(2, 10)
        sub_targets = dataclasses.replace(targets, markers67=targets.markers67[half], occluded=targets.occluded[half],
                                          contacts=targets.contacts[half], keypoint_scale=targets.keypoint_scale[half],
                                          swing=targets.swing[half])  # fmt: skip
        res["frames_2_10"] = problem.energy(sub, Weights(**ALL_WEIGHTS), frames=half, infill=sub_targets, anchor=(anchor[0][half], anchor[1][half]))[1]
    return res


REFERENCE: dict[str, dict[str, float]] = {
    "stage1": {
        "joints": 5273.4453125, "depth": 0.024130938574671745, "pose": 538.9743041992188, "bend": 1.5452710390090942,
        "shape": 3.489694595336914, "collision": 2.81449818611145, "contact": 0.053356707096099854,
        "total": 13546.35546875,
    },
    "fric_from_sdf": {
        "fric_normal": 0.13547472655773163, "fric_tangent": 3.059980630874634, "total": 1800.9398193359375,
    },
    "all": {
        "joints": 4324.69091796875, "depth": 0.024130938574671745, "pose": 538.9743041992188,
        "bend": 1.5452710390090942, "shape": 3.489694595336914, "collision": 2.81449818611145,
        "contact": 0.053356707096099854, "fric_normal": 0.3219774663448334, "fric_tangent": 2.5343804359436035,
        "smooth": 0.13271169364452362, "l2_velocity": 6.846364498138428, "l2_acceleration": 14474.2421875,
        "dct": 0.015054136514663696, "infill": 0.415507972240448, "infill_contact": 2.3880088329315186,
        "clearance": 0.0018421916756778955, "depth_anchor": 0.001929517020471394, "anchor": 0.13413262367248535,
        "total": 99767.046875,
    },
    "frames_2_10": {
        "joints": 4243.7314453125, "depth": 0.023727117106318474, "pose": 532.1301879882812,
        "bend": 1.5472661256790161, "shape": 3.489694595336914, "collision": 3.184000253677368,
        "contact": 0.05311645194888115, "fric_normal": 0.23314733803272247, "fric_tangent": 1.7064464092254639,
        "l2_velocity": 5.244892120361328, "l2_acceleration": 12174.8330078125, "dct": 0.006494428031146526,
        "infill": 0.416909784078598, "infill_contact": 1.795455813407898, "clearance": 0.0019389811204746366,
        "depth_anchor": 0.001878721290268004, "anchor": 0.14074933528900146, "total": 86398.140625,
    },
}


@pytest.fixture(scope="module")
def values(tmp_path_factory, anny_model) -> dict[str, dict[str, float]]:
    return evaluate_all(anny_model, tmp_path_factory.mktemp("energy_table"))


@pytest.mark.parametrize("case", ["stage1", "fric_from_sdf", "all", "frames_2_10"])
def test_each_term_matches_the_reference(values, case):
    """Equal to float32 rounding (bitwise on the machine that recorded REFERENCE)."""
    got, want = values[case], REFERENCE[case]
    assert list(got) == list(want)
    for name, v in want.items():
        assert got[name] == pytest.approx(v, rel=1e-5, abs=1e-9), name


def test_the_table_has_one_term_per_weight():
    from lemo_phys.errors import ConfigError
    from lemo_phys.fit import terms
    from lemo_phys.fit.problem import Weights

    names = [t.name for t in terms.TERMS]
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(Weights)) and len(set(names)) == len(names)
    assert list(REFERENCE["all"])[:-1] == names  # every term on: all of them reported, in the table's order
    for t in terms.TERMS:
        assert t.symbol and t.units and type(t).__doc__, t
        assert f"``{t.name}``" in terms.__doc__  # a row in the package's table
    with pytest.raises(ConfigError, match="contact"):
        Weights(contact=-1.0)


def test_a_term_weighted_zero_is_not_computed(values):
    assert set(values["fric_from_sdf"]) == {"fric_normal", "fric_tangent", "total"}
    assert set(values["stage1"]) == {"joints", "depth", "pose", "bend", "shape", "collision", "contact", "total"}
    assert "smooth" not in values["frames_2_10"]  # 8 frames: too short for the smoothness prior
    total = sum(ALL_WEIGHTS[k] * v for k, v in values["all"].items() if k != "total")
    assert values["all"]["total"] == pytest.approx(total, rel=1e-5)


def test_final_terms_total_uses_the_stages_own_weights(tmp_path, anny_model):
    """fit.json's Stage-3 total weighs Stage 3's stiffer DCT floor, not Stage 2's."""
    from lemo_phys.fit.pipeline import FitConfig, _final_terms

    problem, truth, params = build_problem(anny_model, tmp_path)
    problem.set_depth_reference(truth)
    cfg = FitConfig()
    w2, w3 = cfg.temporal(2).resolved_weights(), cfg.temporal(3).resolved_weights()
    assert w3.dct > w2.dct and w3.infill > 0 and w2.infill == 0
    t2, t3 = _final_terms(problem, params, w2, N_FRAMES), _final_terms(problem, params, w3, N_FRAMES)
    assert {k: v for k, v in t2.items() if k != "total"} == {k: v for k, v in t3.items() if k != "total"}
    assert t3["total"] - t2["total"] == pytest.approx((w3.dct - w2.dct) * t3["dct"], rel=1e-3)
