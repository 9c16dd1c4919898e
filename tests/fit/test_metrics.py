"""Fit metrics (lemo_phys.fit.metrics): definitions checked on constructed inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lemo_phys.fit import metrics as M
from lemo_phys.errors import InputFileError, MissingModelFilesError, OptionError
from lemo_phys.io.camera import CameraIntrinsics
from lemo_phys.io.keypoints import BODY25_NAMES

INGEST = Path("/tmp/ingest_all")


def test_mpjpe_pve_and_mask():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(5, 22, 3))
    pred = gt + np.array([0.03, 0.0, 0.04])  # 5 cm everywhere
    assert M.mpjpe(pred, gt) == pytest.approx(0.05)
    assert M.mpjpe(gt, gt) == 0.0
    pred2 = gt.copy()
    pred2[:, 3] += [0.0, 0.0, 0.2]
    mask = np.zeros((5, 22), bool)
    mask[:, 3] = True
    assert M.occluded_mpjpe(pred2, gt, mask) == pytest.approx(0.2)
    assert M.mpjpe(pred2, gt, ~mask) == pytest.approx(0.0)
    assert np.isnan(M.occluded_mpjpe(pred2, gt, np.zeros((5, 22), bool)))
    assert M.pve(pred, gt) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="must match"):
        M.mpjpe(pred[:, :21], gt)
    with pytest.raises(ValueError, match="mask"):
        M.mpjpe(pred, gt, mask[:, :3])


def _camera() -> tuple[CameraIntrinsics, np.ndarray]:
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cam = CameraIntrinsics(K, np.zeros(5), 640, 480)
    # camera 3 m in front of the origin along -y, looking at +y (world z-up, OpenCV axes)
    T_world_camera = np.eye(4)
    T_world_camera[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # columns: cam x, y, z in world
    T_world_camera[:3, 3] = [0.0, -3.0, 1.0]
    return cam, T_world_camera


def test_joint_error_2d():
    cam, T = _camera()
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.5, -0.3, 0.1], [0.5, 0.3, 1.8], size=(4, 25, 3))
    uv = M.project_world_points(pts, T, cam)
    # the world origin is 3 m straight ahead, 1 m below the optical centre -> v = 240 + 500/3
    np.testing.assert_allclose(M.project_world_points(np.zeros((1, 3)), T, cam), [[320, 240 + 500 / 3]], atol=1e-9)
    kp = np.concatenate([uv + [3.0, 4.0], np.ones((4, 25, 1))], axis=-1)  # 5 px off everywhere
    assert M.joint_error_2d(pts, T, cam, kp) == pytest.approx(5.0)
    # low confidence and excluded keypoints are not counted
    kp[:, BODY25_NAMES.index("Nose"), :2] += 100.0
    kp[:, BODY25_NAMES.index("Nose"), 2] = 0.05
    kp[:, BODY25_NAMES.index("Neck"), :2] += 100.0  # excluded by default (LEMO)
    assert M.joint_error_2d(pts, T, cam, kp) == pytest.approx(5.0)
    assert M.joint_error_2d(pts, T, cam, kp, exclude=()) > 5.0
    # (T, 25, 2) exact projections with NaN (behind the camera) entries
    exact = uv.copy()
    exact[0, 5] = np.nan
    assert M.joint_error_2d(pts, T, cam, exact) == pytest.approx(0.0, abs=1e-9)
    per = M.joint_error_2d(pts, T, cam, kp, per_frame=True)
    assert per.shape == (4,) and np.allclose(per, 5.0)
    # canonical joints: only the 14 mapped keypoints (minus neck/hips) are compared
    from lemo_phys.body.model import CANONICAL_JOINTS
    from lemo_phys.io.body25 import BODY25_JOINTS

    joints = rng.uniform([-0.5, -0.3, 0.1], [0.5, 0.3, 1.8], size=(4, 22, 3))
    kp2 = np.full((4, 25, 3), 0.0)
    for name, j in BODY25_JOINTS.items():
        i = BODY25_NAMES.index(name)
        kp2[:, i, :2] = M.project_world_points(joints[:, CANONICAL_JOINTS.index(j)], T, cam) + [0.0, 2.0]
        kp2[:, i, 2] = 0.9
    assert M.joint_error_2d(joints, T, cam, kp2) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        M.joint_error_2d(pts, T, cam, kp[:, :18])
    with pytest.raises(ValueError, match="frames"):
        M.joint_error_2d(pts[:2], T, cam, kp)


def test_acceleration_and_skating():
    fps = 30.0
    t = np.arange(40) / fps
    x = np.zeros((40, 2, 3))
    x[..., 0] = 0.5 * 2.0 * t[:, None] ** 2  # 2 m/s^2 along x
    assert M.mean_acceleration(x, fps) == pytest.approx(2.0)
    # heels sliding at 0.5 m/s, 2 cm above the floor -> every frame skates
    heels = np.zeros((30, 2, 3))
    heels[..., 0] = 0.5 * np.arange(30)[:, None] / fps
    heels[..., 2] = 0.02
    assert M.skating_ratio(heels, fps) == 1.0
    lifted = heels.copy()
    lifted[..., 2] = 0.3
    assert M.skating_ratio(lifted, fps) == 0.0
    planted = heels.copy()
    planted[:, 1, 0] = 0.0  # one foot still: no skating (both must slide)
    assert M.skating_ratio(planted, fps) == 0.0
    assert M.skating_ratio(heels, fps, M.SkatingConfig(floor_z=0.5)) == 1.0  # below a higher floor
    slow = heels.copy()
    slow[..., 0] *= 0.1  # 5 cm/s
    assert M.skating_ratio(slow, fps) == 0.0
    # markers (T, 81, 3) in SSM2_81 order: heels are picked by name
    from lemo_phys.body.markers import SSM2_81

    markers = np.zeros((30, 81, 3))
    markers[:, SSM2_81.index("LHEE")] = heels[:, 0]
    markers[:, SSM2_81.index("RHEE")] = heels[:, 1]
    assert M.skating_ratio(markers, fps) == 1.0
    with pytest.raises(OptionError, match="LHEE"):
        M.skating_ratio(np.zeros((30, 5, 3)), fps)
    with pytest.raises(ValueError):
        M.mean_acceleration(x[:2], fps)


class _Plane:
    """SDF of the half-space above z = 0, numpy interface."""

    def query_numpy(self, points):
        p = np.asarray(points)
        return p[..., 2], np.zeros_like(p)


def test_non_collision():
    v = np.zeros((3, 10, 3))
    v[:, :4, 2] = -0.01  # 4 of 10 below the floor
    v[:, 4:, 2] = 0.2
    assert M.non_collision(v, _Plane()) == pytest.approx(0.6)
    from lemo_phys.fit.scene_field import GroundPlane

    assert M.non_collision(v, GroundPlane(0.0)) == pytest.approx(0.6)  # torch query() field
    with pytest.raises(TypeError):
        M.non_collision(v, object())


def _smooth_motion(rng, T=150, F=12, fps=30.0):
    t = np.arange(T) / fps
    freq = rng.uniform(0.3, 1.5, size=F)
    phase = rng.uniform(0, 2 * np.pi, size=F)
    return 0.2 * np.sin(2 * np.pi * freq * t[:, None] + phase)


def test_pskl_definition():
    rng = np.random.default_rng(0)
    cfg = M.PSKLConfig()
    a = _smooth_motion(rng)
    ref = M.power_spectrum([_smooth_motion(rng) for _ in range(8)], cfg)
    assert ref.shape == (cfg.window // 2 + 1, 12)
    np.testing.assert_allclose(ref.sum(0), 1.0)
    pa, ap = M.pskl(a, M.power_spectrum(a, cfg), cfg)
    assert pa == pytest.approx(0.0, abs=1e-12) and ap == pytest.approx(0.0, abs=1e-12)
    clean = M.pskl(a, ref, cfg)
    noisy = M.pskl(a + rng.normal(0, 0.01, a.shape), ref, cfg)
    assert noisy[0] > clean[0] and noisy[1] > clean[1]
    # short sequences are zero-padded into one window; (T, K, 3) is flattened
    short = M.pskl(a[:20].reshape(20, 4, 3), ref, cfg)
    assert np.isfinite(short).all()
    with pytest.raises(ValueError, match="reference"):
        M.pskl(a[:, :6], ref, cfg)
    with pytest.raises(ValueError):
        M.power_spectrum(np.full((10, 3), np.nan), cfg)


def test_pskl_set_level_pools_power():
    """A list of motions is scored by their summed power (the common implementation), which is
    a lower-variance estimate than the mean of per-sequence scores of the same process."""
    rng = np.random.default_rng(1)
    cfg = M.PSKLConfig()
    seqs = [_smooth_motion(rng, T=90) + rng.normal(0, 1e-3, (90, 12)) for _ in range(6)]
    ref = M.power_spectrum([_smooth_motion(rng, T=90) + rng.normal(0, 1e-3, (90, 12)) for _ in range(40)], cfg)
    pooled = M.pskl(seqs, ref, cfg)
    np.testing.assert_allclose(pooled, M.pskl(tuple(seqs), ref, cfg))
    manual = M.normalise_power(sum(M.power_sum(s, cfg) for s in seqs), cfg.eps)
    assert pooled[0] == pytest.approx(float(M.kl_per_feature(manual, ref).mean()))
    per_seq = np.mean([M.pskl(s, ref, cfg) for s in seqs], axis=0)
    assert pooled[0] < per_seq[0] and pooled[1] < per_seq[1]
    with pytest.raises(ValueError):
        M.pskl([], ref, cfg)


def test_shipped_reference_and_real_clip(anny_model):
    ref = M.PSKLReference.load()
    assert ref.joints.shape == (ref.config.window // 2 + 1, 66)
    assert ref.markers.shape == (ref.config.window // 2 + 1, 243)
    np.testing.assert_allclose(ref.joints.sum(0), 1.0, atol=1e-5)
    assert ref.info["split"] == "test" and ref.info["clips"] > 0
    # a real test-split clip built from the repository's own data (CMU 07_01; tests/real_motion.py)
    from tests.real_motion import demo_walk_motion

    walk = demo_walk_motion(anny_model)
    joints, markers = walk.joints.astype(np.float64), walk.markers.astype(np.float64)
    rng = np.random.default_rng(0)
    for feats, spec in ((joints, ref.joints), (markers, ref.markers)):
        clean = M.pskl(feats, spec, ref.config)
        jitter = M.pskl(feats + rng.normal(0, 0.01, feats.shape), spec, ref.config)
        assert clean[0] < jitter[0] and clean[1] < jitter[1]


def test_reference_errors(tmp_path):
    with pytest.raises(MissingModelFilesError, match="build_pskl_reference"):
        M.PSKLReference.load(tmp_path / "none.npz")
    np.savez(tmp_path / "bad.npz", joints=np.ones((3, 66)))
    with pytest.raises(InputFileError, match="lacks"):
        M.PSKLReference.load(tmp_path / "bad.npz")
    ref = M.PSKLReference(np.full((33, 66), 1 / 33), np.full((33, 243), 1 / 33), M.PSKLConfig(), {"x": 1})
    back = M.PSKLReference.load(ref.save(tmp_path / "r.npz"))
    assert back.info == {"x": 1} and back.config == M.PSKLConfig()
    np.testing.assert_allclose(back.joints, ref.joints, rtol=1e-6)


def _yaw(points: np.ndarray, deg: float, about: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return (points - about) @ R.T + about


def test_facing_error_and_flips_on_a_real_walk():
    from tests.real_motion import demo_joint_motion

    j = demo_joint_motion(60).joints
    # the torso faces where the walk goes (CMU 07_01 walks along -y here)
    fwd = M.facing_direction(j)
    step = np.diff(j[:, 0, :2], axis=0).mean(axis=0)
    assert np.degrees(np.arccos(fwd.mean(axis=0) @ step / np.linalg.norm(step) / np.linalg.norm(fwd.mean(axis=0)))) < 10
    assert M.facing_error_deg(j, j).max() < 1e-4
    assert not M.ankles_crossed(j).any()
    turned = j.copy()
    for t in range(20, 35):  # a 15-frame stretch turned about the pelvis: 150° and 30°
        turned[t] = _yaw(j[t], 150.0, j[t, 0])
    err = M.facing_error_deg(turned, j)
    assert np.allclose(err[20:35], 150.0, atol=1e-4)
    assert np.allclose(err[:20], 0.0, atol=1e-4) and np.allclose(err[35:], 0.0, atol=1e-4)
    assert int((err > 60).sum()) == 15
    assert np.allclose(M.facing_error_deg(_yaw(j, 30.0, j[0, 0]), j), 30.0, atol=1e-4)
    # a mirrored (left/right swapped) leg pair crosses the ankles
    from lemo_phys.body.model import CANONICAL_JOINTS as C

    swapped = j.copy()
    la, ra = C.index("left_ankle"), C.index("right_ankle")
    swapped[:, [la, ra]] = j[:, [ra, la]]
    assert M.ankles_crossed(swapped).all()


def test_foot_skating_ratio_counts_each_foot():
    from lemo_phys.body.model import CANONICAL_JOINTS as C

    T, fps = 31, 30.0
    j = np.zeros((T, 22, 3))
    j[:, :, 2] = 1.0  # everything high
    lf, rf = C.index("left_foot"), C.index("right_foot")
    j[:, lf, 2] = 0.02  # left foot planted
    j[:, rf, 2] = 0.02
    assert M.foot_skating_ratio(j, fps) == 0.0
    j[:, rf, 0] = np.arange(T) * 0.5 / fps  # right foot slides at 0.5 m/s on the floor
    assert M.foot_skating_ratio(j, fps) == pytest.approx(0.5)  # one foot of two, every pair
    j[:, lf, 0] = np.arange(T) * 0.1 / fps  # 0.1 m/s: below the 0.25 m/s threshold
    assert M.foot_skating_ratio(j, fps) == pytest.approx(0.5)
    j[:, [lf, rf], 2] = 0.3  # both feet in the air: nothing to skate on
    assert np.isnan(M.foot_skating_ratio(j, fps))
    with pytest.raises(ValueError, match="canonical"):
        M.foot_skating_ratio(j[:, :10], fps)
    with pytest.raises(OptionError):
        M.foot_skating_ratio(j, 0.0)
