"""Anny's SSM2 markers and contact-vertex sets (``lemo_phys/data/body/anny_*.json``).

The expectations here are written independently of ``scripts/build_anny_markers.py``:
body part and side of every marker, anatomical ordering, L/R symmetry, contact sets on the
right surfaces, and markers that follow the pose.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from lemo_phys.body.markers import (
    ANNY_CONTACTS_FILE,
    ANNY_MARKERS_FILE,
    FOOT_CONTACT_MARKERS,
    HEADING_MARKERS,
    SSM2_67,
    SSM2_81,
    anny_contact_sets,
    anny_marker_table,
)
from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.body.segmentation import part_names, vertex_parts

MIDLINE = ("C7", "CLAV", "STRN", "T8", "MBLLY", "CHN1", "CHN2")
LEFT_ONLY_NAMES = {"MTH3"}  # mouth corners: MTH3 left, MTH7 right
RIGHT_ONLY_NAMES = {"MTH7"}

_HEAD = {"head"}
_TRUNK_UP = {"spine2", "spine3"}
_WAIST = {"spine1", "pelvis", "spine2"}
#: allowed body parts of the midline and left markers ("L" side; right ones mirrored)
_LEFT_PARTS: dict[str, set[str]] = {
    "C7": {"neck", "spine3"}, "CLAV": {"neck", "spine3", "left_collar", "right_collar"},
    "STRN": _TRUNK_UP, "T8": _TRUNK_UP, "MBLLY": _WAIST, "CHN1": _HEAD, "CHN2": {"head", "neck"},
    "LFHD": _HEAD, "LBHD": _HEAD, "LCHEECK": _HEAD, "MTH3": _HEAD,
    "LSHO": {"left_collar", "left_shoulder", "spine3"},
    "LBSH": {"spine2", "spine3", "left_collar", "left_shoulder"},
    "LBAK": _TRUNK_UP, "LBUST": _TRUNK_UP, "RBUSTLO": _TRUNK_UP,
    "LNWST": _WAIST, "LFWT": {"pelvis", "spine1", "left_hip"}, "LBWT": {"pelvis", "spine1"},
    "LBUM": {"pelvis", "left_hip"},
    "LBCEP": {"left_shoulder"}, "LELB": {"left_shoulder", "left_elbow"}, "LELBIN": {"left_shoulder", "left_elbow"},
    "LFRM2": {"left_elbow"}, "RFRM2IN": {"right_elbow"},
    "LIWR": {"left_elbow", "left_wrist"}, "LOWR": {"left_elbow", "left_wrist"},
    **{n: {"left_wrist"} for n in ("LFIN", "LTHMB", "LTHM4", "LIDX3", "LMID3", "LRNG3", "LPNK3")},
    "LTHI": {"left_hip"}, "LFTHI": {"left_hip"}, "LFTHIIN": {"left_hip"},
    "LKNE": {"left_hip", "left_knee"}, "LKNI": {"left_hip", "left_knee"}, "LTIB": {"left_knee"},
    "LANK": {"left_knee", "left_ankle"}, "LHEE": {"left_ankle"},
    **{n: {"left_ankle", "left_foot"} for n in ("LTOE", "LMT1", "LMT5", "LRSTBEEF")},
}


def _mirror_name(name: str) -> str:
    return "MTH7" if name == "MTH3" else "R" + name[1:]


def _expected_parts() -> dict[str, set[str]]:
    out = dict(_LEFT_PARTS)
    for name, parts in _LEFT_PARTS.items():
        if (name.startswith("L") or name == "MTH3") and _mirror_name(name) in SSM2_81:
            out[_mirror_name(name)] = {p.replace("left_", "right_") for p in parts}
    return out


EXPECTED_PARTS = _expected_parts()
PAIRS = [(n, _mirror_name(n)) for n in SSM2_81 if (n.startswith("L") or n == "MTH3") and _mirror_name(n) in SSM2_81]


def _side(name: str) -> str:
    if name in MIDLINE:
        return "mid"
    if name in LEFT_ONLY_NAMES or name.startswith("L"):
        return "left"
    if name in RIGHT_ONLY_NAMES or name.startswith("R"):
        return "right"
    raise AssertionError(f"no side for {name}")


@pytest.fixture(scope="module")
def rest(anny_model):
    """Rest vertices (V, 3) m, per-vertex part names, markers (name -> (3,)) and joints."""
    model = anny_model
    with torch.no_grad():
        verts = model.rest_vertices(model.default_betas())[0].double().numpy()
        joints = model(model.empty_params(1), return_vertices=False).joints[0].double().numpy()
    names = np.array(part_names(model))[vertex_parts(model)]
    table = anny_marker_table()
    markers = {n: verts[v] for n, v in table.items()}
    return {
        "vertices": verts,
        "parts": names,
        "markers": markers,
        "joints": dict(zip(CANONICAL_JOINTS, joints)),
        "table": table,
    }


def _foot_min_z(rest, side: str) -> float:
    mask = np.isin(rest["parts"], [f"{side}_ankle", f"{side}_foot"])
    return float(rest["vertices"][mask, 2].min())


# ---------------------------------------------------------------------------- files
def test_marker_file_format(anny_model):
    data = json.loads(ANNY_MARKERS_FILE.read_text())
    assert data["version"] == 1 and data["body_model"] == "anny"
    assert isinstance(data["anny_version"], str) and data["method"]
    assert list(data["markers"]) == list(SSM2_81)
    for name, rec in data["markers"].items():
        assert set(rec) == {"vertex", "part", "definition"}, name
        assert rec["definition"], name
    ids = [rec["vertex"] for rec in data["markers"].values()]
    assert len(set(ids)) == len(ids), "two markers share a vertex"
    assert all(0 <= i < anny_model.num_vertices for i in ids)
    assert anny_model.marker_names == SSM2_81
    assert set(SSM2_67) | set(FOOT_CONTACT_MARKERS) | set(HEADING_MARKERS) <= set(anny_model.marker_names)


def test_recorded_part_matches_segmentation(rest):
    data = json.loads(ANNY_MARKERS_FILE.read_text())["markers"]
    for name, vid in rest["table"].items():
        assert data[name]["part"] == rest["parts"][vid], name


# ---------------------------------------------------------------------------- markers
@pytest.mark.parametrize("name", SSM2_81)
def test_marker_on_expected_part_and_side(rest, name):
    vid = rest["table"][name]
    part = rest["parts"][vid]
    assert part in EXPECTED_PARTS[name], f"{name} is on {part}, expected one of {sorted(EXPECTED_PARTS[name])}"
    x = rest["markers"][name][0]
    side = _side(name)
    if side == "left":
        assert x > 0.005, f"{name} x={x:.4f} is not on the left (+x)"
    elif side == "right":
        assert x < -0.005, f"{name} x={x:.4f} is not on the right (-x)"
    else:
        assert abs(x) < 0.005, f"midline marker {name} x={x:.4f}"


def test_vertical_ordering(rest):
    m = rest["markers"]

    def z(names):
        return np.array([m[n][2] for n in names])

    head = z(["LFHD", "RFHD", "LBHD", "RBHD"])
    shoulders = z(["LSHO", "RSHO", "C7", "CLAV"])
    waist = z(["LFWT", "RFWT", "LBWT", "RBWT", "LNWST", "RNWST", "MBLLY"])
    knees = z(["LKNE", "RKNE", "LKNI", "RKNI"])
    ankles = z(["LANK", "RANK"])
    assert head.min() > shoulders.max()
    assert shoulders.min() > waist.max()
    assert waist.min() > knees.max()
    assert knees.min() > ankles.max()
    assert m["CLAV"][2] > m["STRN"][2] > m["MBLLY"][2]
    assert m["C7"][2] > m["T8"][2]
    assert z(["CHN1", "CHN2"]).max() < z(["MTH3", "MTH7"]).min() < z(["LCHEECK", "RCHEECK"]).min()


@pytest.mark.parametrize("side", ["L", "R"])
def test_foot_markers(rest, side):
    m = rest["markers"]
    floor = _foot_min_z(rest, "left" if side == "L" else "right")
    hee, toe = m[f"{side}HEE"], m[f"{side}TOE"]
    assert hee[1] > toe[1] + 0.15, "heel must be well behind the toe (posterior = +y)"
    assert hee[2] - floor < 0.05 and toe[2] - floor < 0.05
    assert m[f"{side}ANK"][2] > hee[2]
    assert m[f"{side}RSTBEEF"][1] < m[f"{side}ANK"][1] + 0.05 and m[f"{side}RSTBEEF"][1] > toe[1]
    sign = 1.0 if side == "L" else -1.0
    assert sign * (m[f"{side}MT5"][0] - m[f"{side}MT1"][0]) > 0.03, "MT5 lateral of MT1"


def test_front_back(rest):
    m, j = rest["markers"], rest["joints"]
    assert m["C7"][1] > j["neck"][1] + 0.03 and m["T8"][1] > j["spine3"][1] + 0.03
    assert m["CLAV"][1] < j["neck"][1] - 0.03 and m["STRN"][1] < j["spine2"][1] - 0.05
    assert m["MBLLY"][1] < j["spine1"][1] - 0.05
    for s in "LR":
        assert m[f"{s}BAK"][1] > j["spine3"][1] and m[f"{s}BSH"][1] > j["spine3"][1]
        assert m[f"{s}BHD"][1] > m[f"{s}FHD"][1] + 0.1
        assert m[f"{s}BUM"][1] > j["pelvis"][1] + 0.05
        assert m[f"{s}BWT"][1] > m[f"{s}FWT"][1] + 0.1
        assert m[f"{s}FTHI"][1] < m[f"{s}THI"][1]


def test_lateral_medial(rest):
    m = rest["markers"]
    for s, sign in (("L", 1.0), ("R", -1.0)):
        assert sign * (m[f"{s}KNE"][0] - m[f"{s}KNI"][0]) > 0.05
        assert sign * (m[f"{s}ELB"][0] - m[f"{s}ELBIN"][0]) > 0.02
        assert sign * (m[f"{s}THI"][0] - m[f"{s}FTHIIN"][0]) > 0.05
        assert sign * (m[f"{s}SHO"][0] - m["CLAV"][0]) > 0.1


@pytest.mark.parametrize("left,right", PAIRS)
def test_marker_symmetry(rest, left, right):
    a, b = rest["markers"][left], rest["markers"][right]
    assert np.linalg.norm(a * [-1, 1, 1] - b) < 0.01, f"{left}/{right} are not mirror images"


def test_markers_follow_the_pose(anny_model):
    model = anny_model
    names = ["LANK", "RANK", "LHEE", "RHEE", "C7"]
    params = model.empty_params(1)
    rest_out = model(params, markers=names, return_vertices=False)
    params.body_pose[0, model.joint_names.index("left_knee")] = torch.tensor([math.pi / 2, 0.0, 0.0])
    posed = model(params, markers=names)
    moved = (posed.markers[0] - rest_out.markers[0]).norm(dim=-1)
    assert moved[0] > 0.2, f"LANK moved only {float(moved[0]):.3f} m with the left knee bent 90 deg"
    assert moved[2] > 0.2
    assert float(moved[[1, 3, 4]].max()) < 1e-5, "right-side / trunk markers moved with the left knee"
    # the marker output equals the posed vertices at the marker ids
    ids = torch.as_tensor(model.marker_vertex_ids(names))
    assert torch.allclose(posed.markers[0], posed.vertices[0, ids], atol=1e-6)


# ---------------------------------------------------------------------------- contacts
def test_contact_file_format():
    data = json.loads(ANNY_CONTACTS_FILE.read_text())
    assert data["version"] == 1 and data["method"]
    assert set(data["sets"]) == {"left_sole", "right_sole", "left_heel", "right_heel", "left_toe", "right_toe", "gluteus"}


@pytest.mark.parametrize("side", ["left", "right"])
def test_sole_sets(rest, side):
    sets = anny_contact_sets()
    v, parts = rest["vertices"], rest["parts"]
    sole, heel, toe = (np.array(sets[f"{side}_{k}"]) for k in ("sole", "heel", "toe"))
    assert 60 <= len(sole) <= 200
    assert len(heel) >= 15 and len(toe) >= 15
    assert len(np.unique(sole)) == len(sole)
    assert set(parts[sole]) <= {f"{side}_ankle", f"{side}_foot"}
    sign = 1.0 if side == "left" else -1.0
    assert (sign * v[sole, 0] > 0.05).all()
    floor = _foot_min_z(rest, side)
    assert (v[sole, 2] < floor + 0.02).all(), "sole vertices must be on the bottom of the foot"
    assert set(heel) <= set(sole) and set(toe) <= set(sole) and not set(heel) & set(toe)
    assert v[heel, 1].min() > v[toe, 1].max(), "heel subset must lie behind the toe subset"
    # coverage: the sole spans the foot's length
    foot = np.isin(parts, [f"{side}_ankle", f"{side}_foot"])
    assert np.ptp(v[sole, 1]) > 0.8 * np.ptp(v[foot, 1])


def test_sole_symmetry(rest):
    sets = anny_contact_sets()
    v = rest["vertices"]
    for k in ("sole", "heel", "toe"):
        left = v[list(sets[f"left_{k}"])] * [-1, 1, 1]
        right = v[list(sets[f"right_{k}"])]
        d = np.linalg.norm(left[:, None] - right[None], axis=-1).min(axis=1)
        assert d.max() < 0.01, k


def test_gluteus_set(rest):
    g = np.array(anny_contact_sets()["gluteus"])
    v, parts, j = rest["vertices"], rest["parts"], rest["joints"]
    assert 60 <= len(g) <= 200
    assert set(parts[g]) <= {"pelvis", "left_hip", "right_hip"}
    hip_z = (j["left_hip"][2] + j["right_hip"][2]) / 2
    hip_y = (j["left_hip"][1] + j["right_hip"][1]) / 2
    assert (v[g, 2] < hip_z).all(), "gluteus vertices must be below the hip joints"
    assert (v[g, 1] > hip_y).all(), "gluteus vertices must be behind the hip joints"
    assert (v[g, 0] > 0.03).sum() > 0.3 * len(g) and (v[g, 0] < -0.03).sum() > 0.3 * len(g), "both buttocks"


# ---------------------------------------------------------------------------- figure
def test_body_figure_png(anny_model, tmp_path):
    pytest.importorskip("mujoco")
    from PIL import Image

    from lemo_phys.report.body_figure import render_body_markers_png

    out = render_body_markers_png(anny_model, tmp_path / "body.png", panel_size=(240, 320))
    with Image.open(out) as img:
        assert img.size == (3 * 240, 320)
        arr = np.asarray(img.convert("RGB"), dtype=float)
    assert arr.std() > 10, "the figure is blank"
    assert not list(tmp_path.glob(".tmp-*")), "atomic write left a temporary file"
