"""BVH files from the common sources: CMU "Daz-friendly" and ASF-named releases, Mixamo,
LAFAN1-style and 100STYLE skeletons, units and up axis, and the lead-in of CMU clips.

Each family is tested on a small BVH the test writes in that family's hierarchy (joint
names, nesting, helper joints, channel orders, units and axes as its files have them),
read the way a user reads it (:func:`lemo_phys.mocap.readers.load_mocap`: the skeleton is
recognised from the names, no settings). The real CMU Daz files in ``../shared`` are read
and one is ingested when present.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import InputError
from lemo_phys.mocap.skeleton_fit import SkeletonFitConfig, fit_body_to_joints, lead_in_length
from lemo_phys.mocap.readers import load_mocap
from lemo_phys.mocap.skeletons import known_mappings, load_mapping, mapped_positions

FRAMES = 30
FAST = SkeletonFitConfig(shape_frames=16)


@dataclass
class J:
    name: str
    parent: str | None
    offset: tuple[float, float, float]  # centimetres, Y up, +x the subject's left, +z forward
    end: tuple[float, float, float] | None = None  # End Site offset (leaf joints)


def _human(names: dict[str, str | None], extra: list[J] | None = None) -> list[J]:
    """A standing adult with SMPL-like proportions (hip joints 86 cm high) in a family's joint names ``names`` (generic ->
    family name; None = the family has no such joint: its children hang from its parent).
    ``extra`` helper joints are inserted above the children that ``names["_via_<helper>"]`` lists."""
    generic = [
        J("hips", None, (0.0, 0.0, 0.0)),
        J("spine", "hips", (0.0, 11.0, -1.0)),
        J("spine1", "spine", (0.0, 13.0, 0.0)),
        J("spine2", "spine1", (0.0, 5.0, 0.0)),
        J("neck", "spine2", (0.0, 21.0, -1.0)),
        J("head", "neck", (0.0, 9.0, 3.0), (0.0, 18.0, 0.0)),
    ]
    for side, sx in (("l", 1.0), ("r", -1.0)):
        generic += [
            J(f"{side}collar", "spine2", (7.0 * sx, 11.0, -1.0)),
            J(f"{side}shoulder", f"{side}collar", (12.0 * sx, 2.0, 0.0)),
            J(f"{side}elbow", f"{side}shoulder", (26.0 * sx, 0.0, 0.0)),
            J(f"{side}wrist", f"{side}elbow", (25.0 * sx, 0.0, 0.0), (8.0 * sx, 0.0, 0.0)),
            J(f"{side}hip", "hips", (6.0 * sx, -9.0, 0.0)),
            J(f"{side}knee", f"{side}hip", (0.0, -38.0, 0.0)),
            J(f"{side}ankle", f"{side}knee", (0.0, -40.0, -1.0)),
            J(f"{side}toe", f"{side}ankle", (0.0, -6.0, 12.0), (0.0, 0.0, 6.0)),
        ]
    by = {j.name: j for j in generic}
    out: list[J] = []
    for j in generic:
        if names.get(j.name) is None:
            continue
        parent, off = j.parent, np.asarray(j.offset, float)
        while parent is not None and names.get(parent) is None:  # skip joints the family lacks
            off = off + by[parent].offset
            parent = by[parent].parent
        end = j.end
        if j.name.endswith("ankle") and names.get(j.name[0] + "toe") is None:
            end = by[j.name[0] + "toe"].offset  # no toe joint: the foot's End Site is at the toes
        out.append(J(names[j.name], names[parent] if parent else None, tuple(off), end))
    for e in extra or []:
        via = names.get("_via_" + e.name, "").split(",")
        for j in out:
            if j.name in via:
                j.parent, j.offset = e.name, tuple(np.subtract(j.offset, e.offset))
        out.append(e)
    return out


SIDES = {"l": "Left", "r": "Right"}
FAMILIES: dict[str, dict] = {
    "cmu_daz": dict(  # frame 0 a zero-rotation reference pose; cm, Y up, 120 fps
        names={"hips": "hip", "spine": "abdomen", "spine1": "chest", "spine2": None, "neck": "neck", "head": "head",
               **{f"{s}{k}": f"{s}{v}" for s in "lr" for k, v in (("collar", "Collar"), ("shoulder", "Shldr"), ("elbow", "ForeArm"),
                                                                  ("wrist", "Hand"), ("hip", "Thigh"), ("knee", "Shin"), ("ankle", "Foot"))},
               "_via_lButtock": "lThigh", "_via_rButtock": "rThigh"},
        extra=[J("lButtock", "hip", (6.0, -6.0, 0.0)), J("rButtock", "hip", (-6.0, -6.0, 0.0))],
        units=0.01, up="y", fps=120, reference_frame=True, root_order="Zrotation Yrotation Xrotation", order="Zrotation Xrotation Yrotation",
    ),
    "cmu_amc": dict(  # CMU ASF/AMC names; ASF length units, Y up
        names={"hips": "hip", "spine": "upperback", "spine1": "thorax", "spine2": None, "neck": "upperneck", "head": "head",
               **{f"{s}{k}": f"{s}{v}" for s in "lr" for k, v in (("collar", "clavicle"), ("shoulder", "humerus"), ("elbow", "radius"),
                                                                  ("wrist", "wrist"), ("hip", "femur"), ("knee", "tibia"), ("ankle", "foot"), ("toe", "toes"))},
               "_via_lhipjoint": "lfemur", "_via_rhipjoint": "rfemur", "_via_lowerback": "upperback", "_via_lowerneck": "upperneck"},
        extra=[J("lhipjoint", "hip", (0.0, 0.0, 0.0)), J("rhipjoint", "hip", (0.0, 0.0, 0.0)), J("lowerback", "hip", (0.0, 0.0, 0.0)),
               J("lowerneck", "thorax", (0.0, 0.0, 0.0))],
        units=0.056444, up="y", fps=30, root_order="Zrotation Yrotation Xrotation", order="Zrotation Yrotation Xrotation",
    ),
    "mixamo": dict(  # "mixamorig:" namespace; cm, Y up here (auto-detected)
        names={"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "spine2": "Spine2", "neck": "Neck", "head": "Head",
               **{f"{s}{k}": f"{SIDES[s]}{v}" for s in "lr" for k, v in (("collar", "Shoulder"), ("shoulder", "Arm"), ("elbow", "ForeArm"),
                                                                         ("wrist", "Hand"), ("hip", "UpLeg"), ("knee", "Leg"), ("ankle", "Foot"), ("toe", "ToeBase"))}},
        prefix="mixamorig:", units=0.01, up="y", fps=30, root_order="Zrotation Xrotation Yrotation", order="Zrotation Xrotation Yrotation",
    ),
    "lafan1": dict(
        names={"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "spine2": "Spine2", "neck": "Neck", "head": "Head",
               **{f"{s}{k}": f"{SIDES[s]}{v}" for s in "lr" for k, v in (("collar", "Shoulder"), ("shoulder", "Arm"), ("elbow", "ForeArm"),
                                                                         ("wrist", "Hand"), ("hip", "UpLeg"), ("knee", "Leg"), ("ankle", "Foot"), ("toe", "Toe"))}},
        units=0.01, up="y", fps=30, root_order="Zrotation Yrotation Xrotation", order="Zrotation Yrotation Xrotation",
    ),
    "style100": dict(  # metres, Y up (auto-detected)
        names={"hips": "Hips", "spine": "Chest", "spine1": "Chest2", "spine2": "Chest4", "neck": "Neck", "head": "Head",
               **{f"{s}{k}": f"{SIDES[s]}{v}" for s in "lr" for k, v in (("collar", "Collar"), ("shoulder", "Shoulder"), ("elbow", "Elbow"),
                                                                         ("wrist", "Wrist"), ("hip", "Hip"), ("knee", "Knee"), ("ankle", "Ankle"), ("toe", "Toe"))},
               "_via_Chest3": "Chest4"},
        extra=[J("Chest3", "Chest2", (0.0, 3.0, 0.0))],
        units=1.0, up="y", fps=60, root_order="Yrotation Xrotation Zrotation", order="Yrotation Xrotation Zrotation",
    ),
}
HIP_HEIGHT_CM = 95.0  # the root (hips) height; the hip joints are 9 cm lower, the ankles 78 cm lower


def _to_file(v, units: float, up: str) -> np.ndarray:
    """cm Y-up -> the file's units and up axis (Z up: (x, y, z) -> (x, -z, y), as Blender writes)."""
    v = np.asarray(v, float) * 0.01 / units
    return v if up == "y" else np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


#: a Z-up file holds the same motion with turned axes: rotations about Y-up's x, y, z are
#: rotations about the Z-up file's x, z, -y ((x, y, z) -> (x, -z, y))
_ZUP_CHANNEL = {"Xrotation": ("Xrotation", 1.0), "Yrotation": ("Zrotation", 1.0), "Zrotation": ("Yrotation", -1.0)}


def _channels(order: str, up: str) -> tuple[str, np.ndarray]:
    """The file's channel names and per-channel sign for a Y-up channel ``order``."""
    if up == "y":
        return order, np.ones(3)
    conv = [_ZUP_CHANNEL[c] for c in order.split()]
    return " ".join(c for c, _ in conv), np.array([k for _, k in conv])


def _motion(joints: list[J], T: int, fam: dict) -> dict[str, np.ndarray]:
    """Per joint ``(T, 3)`` Euler angles (degrees, in the file's channel order) of a small walk-like motion."""
    t = np.arange(T) / 30.0
    ph = 2 * np.pi * 1.0 * t
    rot = {j.name: np.zeros((T, 3)) for j in joints}
    names = fam["names"]
    rot[names["hips"]][:, 0] = 3 * np.sin(ph)  # first channel: a little sway
    for s, sign in (("l", 1.0), ("r", -1.0)):
        order = fam["order"].split()
        x = order.index("Xrotation")
        rot[names[f"{s}hip"]][:, x] = 25 * sign * np.sin(ph)
        rot[names[f"{s}knee"]][:, x] = 30 * (1 + np.sin(ph + sign * 1.5))
        rot[names[f"{s}elbow"]][:, order.index("Yrotation")] = 20 * sign
    return rot


def write_family_bvh(path: Path, family: str, *, units: float | None = None, up: str | None = None, prefix: str | None = None,
                     frames: int = FRAMES, reference_frame: bool | None = None) -> Path:
    """Write a BVH in ``family``'s hierarchy; returns its path."""
    fam = FAMILIES[family]
    units = fam["units"] if units is None else units
    up = fam["up"] if up is None else up
    prefix = fam.get("prefix", "") if prefix is None else prefix
    ref = fam.get("reference_frame", False) if reference_frame is None else reference_frame
    joints = _human(fam["names"], fam.get("extra"))
    children: dict[str | None, list[J]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    order: list[J] = []
    lines = ["HIERARCHY"]

    def emit(j: J, depth: int) -> None:
        ind = "  " * depth
        kw = "ROOT" if j.parent is None else "JOINT"
        lines.append(f"{ind}{kw} {prefix}{j.name}")
        lines.append(f"{ind}{{")
        off = _to_file(j.offset, units, up)
        lines.append(f"{ind}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        if j.parent is None:
            lines.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition {_channels(fam['root_order'], up)[0]}")
        else:
            lines.append(f"{ind}  CHANNELS 3 {_channels(fam['order'], up)[0]}")
        order.append(j)
        for c in children.get(j.name, []):
            emit(c, depth + 1)
        if j.end is not None:
            e = _to_file(j.end, units, up)
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    emit(children[None][0], 0)
    rot = _motion(joints, frames, fam)
    t = np.arange(frames) / 30.0
    root = _to_file(np.stack([np.zeros(frames), np.full(frames, HIP_HEIGHT_CM), 100.0 * t], axis=1), units, up)
    rows = []
    if ref:  # a zero-rotation reference pose at the origin, then the motion
        rows.append(np.zeros(6 + 3 * (len(order) - 1)))
    sign_root, sign = _channels(fam["root_order"], up)[1], _channels(fam["order"], up)[1]
    for f in range(frames):
        row = [*root[f], *(sign_root * rot[order[0].name][f])] + [v for j in order[1:] for v in sign * rot[j.name][f]]
        rows.append(np.array(row))
    lines += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {1.0 / fam['fps']:.7f}"]
    lines += [" ".join(f"{v:.6f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------------- detection and units


def test_new_mappings_are_shipped() -> None:
    assert {"cmu_daz", "cmu_amc", "mixamo", "lafan1", "style100", "cmu_mb2", "reactidle", "deepmimic_humanoid3d"} <= set(known_mappings())


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_family_is_recognised_and_read_in_metres_z_up(tmp_path: Path, family: str) -> None:
    fam = FAMILIES[family]
    motion = load_mocap(write_family_bvh(tmp_path / f"{family}.bvh", family))
    assert motion.skeleton == family
    assert motion.fps == fam["fps"]
    assert motion.n_frames == FRAMES  # a reference frame, where the family has one, is dropped
    names, p, w = mapped_positions(motion, load_mapping(family))
    assert {"pelvis", "left_hip", "right_hip", "left_knee", "left_ankle", "neck", "head", "left_shoulder", "left_elbow", "left_wrist"} <= set(names)
    k = {n: i for i, n in enumerate(names)}
    # frame 0: the root at 0.95 m, the hip joints 9 cm below it and 6 cm to each side (+x = left)
    np.testing.assert_allclose(p[0, k["pelvis"]], [0.0, 0.0, 0.95], atol=1e-6)
    np.testing.assert_allclose(p[0, k["left_hip"], 0] - p[0, k["right_hip"], 0], 0.12, atol=0.02)
    np.testing.assert_allclose(p[0, k["left_hip"], 2], 0.86, atol=0.03)
    # legs 0.78 m long whatever the units; the head above the shoulders; the clip moves forward (-y world)
    leg = np.linalg.norm(p[:, k["left_hip"]] - p[:, k["left_ankle"]], axis=1)
    np.testing.assert_allclose(leg.max(), 0.78, atol=0.03)
    assert (p[:, k["head"], 2] > p[:, k["left_shoulder"], 2]).all()
    assert p[-1, k["pelvis"], 1] < p[0, k["pelvis"], 1] - 0.5
    assert 0 < w.min() and w.max() <= 1.0


def test_mixamo_namespaces_units_and_up_axis_detected(tmp_path: Path) -> None:
    """The same Mixamo clip in cm / m / mm, Y up / Z up, with any namespace reads the same."""
    ref = load_mocap(write_family_bvh(tmp_path / "cm_y.bvh", "mixamo"))
    variants = {
        "m_y": dict(units=1.0), "mm_z": dict(units=0.001, up="z"), "cm_z": dict(up="z"),
        "ns1": dict(prefix="mixamorig1:"), "plain": dict(prefix=""), "in_y": dict(units=0.0254),
    }
    mapping = load_mapping("mixamo")
    _, p_ref, _ = mapped_positions(ref, mapping)
    for name, kw in variants.items():
        m = load_mocap(write_family_bvh(tmp_path / f"{name}.bvh", "mixamo", **kw))
        assert m.skeleton == "mixamo", name
        _, p, _ = mapped_positions(m, mapping)
        np.testing.assert_allclose(p, p_ref, atol=1e-5, err_msg=name)


def test_undetectable_units_name_the_file_and_the_key(tmp_path: Path) -> None:
    path = write_family_bvh(tmp_path / "tiny.bvh", "mixamo", units=0.1)  # decimetres: not a candidate
    with pytest.raises(InputError, match=r"tiny\.bvh: cannot tell the units.*units_to_metres.*mixamo\.yaml"):
        load_mocap(path)


def test_declared_units_are_kept(tmp_path: Path) -> None:
    """LAFAN1 is declared cm / Y up: a metre file of that hierarchy is read as cm (100x too small)."""
    m = load_mocap(write_family_bvh(tmp_path / "lafan_m.bvh", "lafan1", units=1.0))
    assert m.skeleton == "lafan1"
    assert abs(m.positions[0, 0, 2] - 0.0095) < 1e-6


# ----------------------------------------------------------------------------- the body follows each family


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_body_fits_each_family(tmp_path: Path, family: str, anny_model) -> None:
    """The body follows the mapped joints closely: 1.4-1.5 cm mean, 5 cm max when measured.
    The same clip with the mapping's left and right swapped fits at 2.4 cm mean, a wrong joint
    (knee for ankle, ...) much worse, so 2 cm separates a right mapping from a wrong one."""
    motion = load_mocap(write_family_bvh(tmp_path / f"{family}.bvh", family))
    names, targets, weights = mapped_positions(motion, load_mapping(family))
    fit = fit_body_to_joints(anny_model, targets, names, weights, FAST)
    assert fit.accepted, fit.reason
    assert fit.mean_error_m < 0.02 and fit.max_error_m < 0.08, (fit.mean_error_m, fit.max_error_m)


# ----------------------------------------------------------------------------- lead-in


def _anny_walk(model, T: int = 30):
    import torch

    from lemo_phys.body import BodyParams

    t = torch.linspace(0, 2 * np.pi, T)
    bp = torch.zeros(T, 21, 3)
    names = model.joint_names
    bp[:, names.index("left_hip"), 0] = 0.5 * torch.sin(t)
    bp[:, names.index("right_hip"), 0] = -0.5 * torch.sin(t)
    bp[:, names.index("left_knee"), 0] = 0.6 * (1 + torch.sin(t)) / 2
    go = torch.zeros(T, 3)
    tr = torch.stack([0.3 * t, 0.1 * t, torch.full_like(t, 0.95)], 1)
    p = BodyParams(go, tr, bp, torch.tensor([[0.3, 0.6, 0.5, 0.4, 0.7, 0.5]]))
    with torch.no_grad():
        return model(p, return_vertices=False).joints.numpy().astype(np.float64)


def test_lead_in_length() -> None:
    err = np.full((20, 3), 0.01)
    assert lead_in_length(err, 0.15, 15) == 0
    err[[0, 1, 3], 0] = 0.2
    assert lead_in_length(err, 0.15, 15) == 4
    err[16, 1] = 0.3  # outside the window: not a lead-in
    assert lead_in_length(err, 0.15, 15) == 4
    assert lead_in_length(err, 0.15, 0) == 0


def test_reference_pose_lead_in_is_trimmed_not_rejected(anny_model) -> None:
    """A clip that starts in a reference pose far from the motion (as CMU files do) keeps its motion."""
    joints = _anny_walk(anny_model)
    lead = joints[:3].copy()
    lead[:, :, :] = joints[0][None]  # a T-like pose: arms straight out at shoulder height, 0.6 m away
    arms = [CANONICAL_JOINTS.index(n) for n in ("left_elbow", "right_elbow", "left_wrist", "right_wrist")]
    for j, sx in zip(arms, (1, -1, 1, -1)):
        lead[:, j, 2] = joints[0, CANONICAL_JOINTS.index("left_shoulder"), 2]
        lead[:, j, 0] += 0.35 * sx
    lead[:, :, 1] += 0.6
    targets = np.concatenate([lead, joints])
    off = fit_body_to_joints(anny_model, targets, CANONICAL_JOINTS, config=replace(FAST, max_lead_in_frames=0))
    assert not off.accepted  # what ingest did before: the whole clip rejected
    fit = fit_body_to_joints(anny_model, targets, CANONICAL_JOINTS, config=FAST)
    assert fit.accepted, fit.reason
    assert 3 <= fit.lead_in_frames <= 6, fit.lead_in_frames
    assert fit.params.num_frames == len(targets) - fit.lead_in_frames == fit.errors_m.shape[0]
    assert fit.lead_in_max_error_m > FAST.reject_max_m
    assert "dropped lead-in frames 0-" in fit.lead_in_note
    assert fit.mean_error_m < 0.02


def test_bad_frame_after_the_lead_in_still_rejects(anny_model) -> None:
    joints = _anny_walk(anny_model)
    joints[20, CANONICAL_JOINTS.index("left_wrist")] += [0.0, 0.0, 0.6]
    fit = fit_body_to_joints(anny_model, joints, CANONICAL_JOINTS, config=FAST)
    assert not fit.accepted and fit.lead_in_frames == 0


# ----------------------------------------------------------------------------- the real CMU Daz files


@pytest.mark.shared
def test_real_cmu_daz_files_are_recognised(shared: Path) -> None:
    files = sorted((shared / "data" / "mocap" / "cmu_daz").rglob("*.bvh"))
    if not files:
        pytest.skip("no ../shared/data/mocap/cmu_daz")
    seen = set()
    for f in files:
        m = load_mocap(f)
        seen.add(m.skeleton)
        names, p, _ = mapped_positions(m, load_mapping(m.skeleton))
        k = {n: i for i, n in enumerate(names)}
        leg = np.median(np.linalg.norm(p[:, k["left_hip"]] - p[:, k["left_ankle"]], axis=1))
        assert 0.6 < leg < 0.95, (f, leg)  # metres
        assert 1.2 < np.median(p[:, k["head"], 2]) < 1.7, f  # z up
    assert "cmu_daz" in seen


@pytest.mark.shared
@pytest.mark.slow
def test_real_cmu_daz_clip_ingests(shared: Path, tmp_path: Path, anny_model) -> None:
    """A real Daz-release clip, cut to its first 1.7 s (lead-in included), is accepted by ingest."""
    from lemo_phys.mocap import ingest as ing

    src_file = shared / "data" / "mocap" / "cmu_daz" / "13" / "13_32.bvh"
    if not src_file.is_file():
        pytest.skip("no ../shared/data/mocap/cmu_daz/13/13_32.bvh")
    text = src_file.read_text().splitlines()
    i = text.index("MOTION")
    keep = 1 + 200  # the reference frame + 1.7 s at 120 fps
    cut = text[: i + 1] + [f"Frames: {keep}", text[i + 2]] + text[i + 3 : i + 3 + keep]
    src = tmp_path / "src" / "cmu_daz" / "13"
    src.mkdir(parents=True)
    (src / "13_32.bvh").write_text("\n".join(cut) + "\n")
    ing._WORKER["model"] = anny_model
    rec = ing.ingest_clip(src / "13_32.bvh", tmp_path / "src", tmp_path / "out", "train", SkeletonFitConfig())
    assert rec.skeleton == "cmu_daz"
    assert rec.accepted, rec.reason
    assert rec.mean_error_m < 0.04 and rec.max_error_m < 0.15
    if rec.lead_in_frames:
        assert rec.lead_in.startswith("dropped lead-in frames 0-")
    assert (tmp_path / "out" / rec.file).is_file()
    shutil.rmtree(tmp_path / "out")
