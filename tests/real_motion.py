"""A real, held-out motion for tests that need one, built from data inside the repository.

The embedded demo clip (``lemo_phys/data/demo/demo_walk_joints.npz``: canonical joint
trajectories of CMU clip 07_01, subject ``cmu07``, which ``lemo_phys/mocap/splits.yaml`` puts in
the *test* split, so no shipped prior was trained on it) is fitted with the body model as
``lemo-phys ingest`` fits mocap (:func:`lemo_phys.mocap.skeleton_fit.fit_body_to_joints`) and
turned into an AMASS-style motion (world z-up, metres, axis-angle) with joints, LEMO's 81
markers and contact labels (:func:`lemo_phys.io.motion.body_motion`, floor at z = 0).

The fit takes about 40 s on one core, so its result is cached as an npz in the lemo-phys
cache (``<cache>/tests/demo_walk-<key>.npz``), keyed by the clip and the code that makes it;
needs no ``../shared`` and no network, so these tests run in CI.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import lemo_phys
from lemo_phys.io.amass import AmassMotion

_CODE = ("mocap/skeleton_fit.py", "io/motion.py", "body/anny_model.py")


def _key() -> str:
    from lemo_phys.app.demo import DEMO_CLIP

    h = hashlib.sha256(Path(DEMO_CLIP).read_bytes())
    root = Path(lemo_phys.__file__).parent
    for rel in _CODE:
        p = root / rel
        h.update(p.read_bytes() if p.is_file() else rel.encode())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def demo_walk_motion(model=None) -> AmassMotion:
    """The fitted demo walk (79 frames at 30 fps) of the Anny body model (see the module docstring)."""
    from lemo_phys.io.amass import read_amass, write_motion_npz
    from lemo_phys.paths import cache_dir

    path = cache_dir("tests") / f"demo_walk-{_key()}.npz"
    if path.is_file():
        return read_amass(path)
    from lemo_phys.body import load_body_model
    from lemo_phys.app.demo import load_demo_joints
    from lemo_phys.mocap.skeleton_fit import fit_body_to_joints
    from lemo_phys.io.motion import body_motion

    model = model or load_body_model("anny")
    joints, names, weights, fps = load_demo_joints()
    fit = fit_body_to_joints(model, joints, names, weights)
    motion = body_motion(model, fit.params, fps, floor_z=0.0)
    write_motion_npz(path, motion)  # atomic: a concurrent test run never reads half a file
    return read_amass(path)


def demo_joint_motion(n_frames: int) -> AmassMotion:
    """The first ``n_frames`` of the embedded CMU 07_01 walk as a joint-only motion (no body fit):
    canonical joints ``(T, 22, 3)`` with the ankles ~7 cm above z = 0 and LEMO foot contacts (a
    slow heel/toe is in contact). Poses are zero; only the joints carry the motion."""
    import numpy as np

    from lemo_phys.body.contacts import foot_contact_labels
    from lemo_phys.body.model import CANONICAL_JOINTS
    from lemo_phys.paths import PACKAGE_DATA_DIR

    d = np.load(PACKAGE_DATA_DIR / "demo" / "demo_walk_joints.npz")
    names = [str(n) for n in d["joint_names"]]
    src = d["joints"][:n_frames].astype(np.float64)
    joints = np.empty((len(src), 22, 3))
    for i, n in enumerate(CANONICAL_JOINTS):
        if n == "spine3":  # not in the demo file: between spine2 and neck
            joints[:, i] = 0.5 * (src[:, names.index("spine2")] + src[:, names.index("neck")])
        else:
            joints[:, i] = src[:, names.index(n)]
    joints[..., 2] -= joints[..., 2].min() - 0.07  # ankles ~7 cm above the floor
    feet = joints[:, [CANONICAL_JOINTS.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]]
    contacts = foot_contact_labels(feet, float(d["fps"]), speed_m_per_s=0.5, height_m=1.0)
    T = len(joints)
    return AmassMotion(
        trans=joints[:, 0].copy(), root_orient=np.zeros((T, 3)), poses=np.zeros((T, 63)), betas=np.zeros(6),
        fps=float(d["fps"]), gender="neutral", body_model="anny", joint_names=tuple(f"j{i}" for i in range(21)),
        joints=joints, joint_positions_names=CANONICAL_JOINTS, contacts=contacts, contact_names=("LHEE", "RHEE", "LTOE", "RTOE"),
    )
