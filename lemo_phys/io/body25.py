"""OpenPose BODY_25 keypoints of the body model: which joint or vertex each one is.

Fourteen BODY_25 keypoints are canonical joints (SMPL-X's own OpenPose mapping: ``Neck`` is
the ``neck`` joint, ``MidHip`` the ``pelvis``); the other eleven (nose, eyes, ears, big/small
toes, heels) are single mesh vertices, posed with the body.

Anny vertices were chosen on the rest mesh of the average body (zero pose, all phenotypes
0.5; facing -y, left at +x) by the geometric rules of :func:`derive_anny_body25_vertices`
(documented in ``docs/synth.md``); the ids are stored in :data:`ANNY_BODY25_VERTICES` and a
test checks that the rules still give them. SMPL-X ids are the ones the ``smplx`` package
uses for its OpenPose keypoints (``smplx.vertex_ids['smplx']``).

**Keypoint sources.** OpenPose's keypoints are what the definitions above model. Keypoints that
``lemo-phys prepare`` detected with MediaPipe BlazePose sit elsewhere on the body (BlazePose's
shoulders high on the shoulders, its ears, hips and feet at other points: 2-8 cm from the
OpenPose points); for them the Anny body's BODY_25 points are convex combinations of a few mesh
vertices (:func:`body25_regressor`, ``lemo_phys/data/body/anny_blazepose_body25.json``, fitted by
``scripts/fit_blazepose_keypoints.py`` to BlazePose's detections on synthetic recordings, see
``docs/prepare.md``). Which source a recording's keypoints come from is the marker file
:data:`KEYPOINTS_SOURCE_FILE` in the recording folder (:func:`read_keypoints_source`; absent =
OpenPose; not among the keypoint files, which hold frames only).
"""

from __future__ import annotations

import functools
import json
import logging
from pathlib import Path

import numpy as np

from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel
from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.io.keypoints import BODY25_NAMES

log = logging.getLogger(__name__)

#: where a recording's 2D keypoints can come from: OpenPose (or anything placing its points
#: where OpenPose does: the synthetic recordings) or MediaPipe BlazePose (``lemo-phys prepare``)
KEYPOINT_SOURCES: tuple[str, ...] = ("openpose", "blazepose")
#: the marker file in ``<root>/recordings/<rec>/`` naming the source of the recording's keypoints
KEYPOINTS_SOURCE_FILE = "keypoints_source.json"
_BLAZEPOSE_ANNY = Path(__file__).resolve().parents[1] / "data" / "body" / "anny_blazepose_body25.json"

#: BODY_25 keypoint -> canonical joint (the other keypoints are vertices)
BODY25_JOINTS: dict[str, str] = {
    "Neck": "neck", "RShoulder": "right_shoulder", "RElbow": "right_elbow", "RWrist": "right_wrist",
    "LShoulder": "left_shoulder", "LElbow": "left_elbow", "LWrist": "left_wrist", "MidHip": "pelvis",
    "RHip": "right_hip", "RKnee": "right_knee", "RAnkle": "right_ankle", "LHip": "left_hip",
    "LKnee": "left_knee", "LAnkle": "left_ankle",
}  # fmt: skip
#: BODY_25 keypoints taken from mesh vertices, in BODY25 order
BODY25_VERTEX_KEYPOINTS: tuple[str, ...] = tuple(n for n in BODY25_NAMES if n not in BODY25_JOINTS)

#: Anny vertex of each vertex keypoint (see :func:`derive_anny_body25_vertices`)
ANNY_BODY25_VERTICES: dict[str, int] = {
    "Nose": 297, "REye": 13655, "LEye": 13583, "REar": 5423, "LEar": 12006,
    "LBigToe": 11519, "LSmallToe": 12592, "LHeel": 12421,
    "RBigToe": 4917, "RSmallToe": 6011, "RHeel": 5840,
}  # fmt: skip
#: SMPL-X vertex of each vertex keypoint (the smplx package's OpenPose vertex ids)
SMPLX_BODY25_VERTICES: dict[str, int] = {
    "Nose": 9120, "REye": 9929, "LEye": 9448, "REar": 616, "LEar": 6,
    "LBigToe": 5770, "LSmallToe": 5780, "LHeel": 8846,
    "RBigToe": 8463, "RSmallToe": 8474, "RHeel": 8635,
}  # fmt: skip

#: left/right BODY_25 index pairs (what an OpenPose left/right swap exchanges)
BODY25_LR_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (BODY25_NAMES.index(a), BODY25_NAMES.index("R" + a[1:]))
    for a in BODY25_NAMES
    if a.startswith("L") and "R" + a[1:] in BODY25_NAMES
)
#: BODY_25 limbs (index pairs) for drawing
BODY25_LIMBS: tuple[tuple[int, int], ...] = tuple(
    (BODY25_NAMES.index(a), BODY25_NAMES.index(b))
    for a, b in (
        ("Nose", "Neck"), ("Neck", "RShoulder"), ("RShoulder", "RElbow"), ("RElbow", "RWrist"),
        ("Neck", "LShoulder"), ("LShoulder", "LElbow"), ("LElbow", "LWrist"), ("Neck", "MidHip"),
        ("MidHip", "RHip"), ("RHip", "RKnee"), ("RKnee", "RAnkle"), ("MidHip", "LHip"),
        ("LHip", "LKnee"), ("LKnee", "LAnkle"), ("Nose", "REye"), ("REye", "REar"), ("Nose", "LEye"),
        ("LEye", "LEar"), ("LAnkle", "LBigToe"), ("LBigToe", "LSmallToe"), ("LAnkle", "LHeel"),
        ("RAnkle", "RBigToe"), ("RBigToe", "RSmallToe"), ("RAnkle", "RHeel"),
    )
)  # fmt: skip


def body25_vertex_ids(model: BodyModel) -> dict[str, int]:
    """Vertex id of each vertex keypoint of ``model`` (``anny`` or ``smplx``)."""
    if model.name == "anny":
        return dict(ANNY_BODY25_VERTICES)
    if model.name == "smplx":
        return dict(SMPLX_BODY25_VERTICES)
    raise OptionError(f"no BODY_25 vertex keypoints defined for body model {model.name!r}")


def body25_sources(model: BodyModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each BODY_25 keypoint comes from.

    Returns:
        ``is_joint (25,) bool``, ``joint_index (25,)`` canonical joint index (-1 for vertex
        keypoints) and ``vertex_id (25,)`` (-1 for joint keypoints), in BODY25 order.
    """
    vids = body25_vertex_ids(model)
    is_joint = np.array([n in BODY25_JOINTS for n in BODY25_NAMES])
    joint_index = np.array([CANONICAL_JOINTS.index(BODY25_JOINTS[n]) if n in BODY25_JOINTS else -1 for n in BODY25_NAMES])
    vertex_id = np.array([vids[n] if n in vids else -1 for n in BODY25_NAMES])
    return is_joint, joint_index, vertex_id


def body25_points(joints: np.ndarray, keypoint_vertices: np.ndarray, model: BodyModel) -> np.ndarray:
    """``(T, 25, 3)`` BODY_25 keypoint positions (metres) from canonical ``joints (T, 22, 3)``
    and ``keypoint_vertices (T, 11, 3)``, the vertices of :data:`BODY25_VERTEX_KEYPOINTS` in order."""
    is_joint, joint_index, _ = body25_sources(model)
    out = np.empty((joints.shape[0], len(BODY25_NAMES), 3), dtype=np.float64)
    out[:, is_joint] = joints[:, joint_index[is_joint]]
    out[:, ~is_joint] = keypoint_vertices
    return out


def body25_vertex_order(model: BodyModel) -> np.ndarray:
    """``(11,)`` vertex ids of :data:`BODY25_VERTEX_KEYPOINTS`, in that order."""
    vids = body25_vertex_ids(model)
    return np.array([vids[n] for n in BODY25_VERTEX_KEYPOINTS], dtype=np.int64)


def read_keypoints_source(rec_dir: str | Path) -> str:
    """The source (one of :data:`KEYPOINT_SOURCES`) of the keypoints of the recording
    ``rec_dir`` (``<root>/recordings/<rec>``): its :data:`KEYPOINTS_SOURCE_FILE`, else ``"openpose"``.

    Raises:
        InputFileError: a marker that is not JSON or names an unknown source.
    """
    path = Path(rec_dir) / KEYPOINTS_SOURCE_FILE
    if not path.is_file():
        return "openpose"
    try:
        source = json.loads(path.read_text(encoding="utf-8"))["source"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputFileError(f"{path}: unreadable keypoint-source marker ({exc}); expected {{\"source\": \"blazepose\"}}") from None
    if source not in KEYPOINT_SOURCES:
        raise InputFileError(f"{path}: unknown keypoint source {source!r} (known: {', '.join(KEYPOINT_SOURCES)})")
    return str(source)


def write_keypoints_source(rec_dir: str | Path, source: str, detector: str = "") -> Path:
    """Write the :data:`KEYPOINTS_SOURCE_FILE` marker (atomically) naming ``source`` and,
    for the record, the ``detector`` (model and version)."""
    from lemo_phys.utils.atomic import write_json

    if source not in KEYPOINT_SOURCES:
        raise ValueError(f"unknown keypoint source {source!r}")
    return write_json(Path(rec_dir) / KEYPOINTS_SOURCE_FILE, {"source": source, "detector": detector})


@functools.lru_cache(maxsize=1)
def _blazepose_anny() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    data = json.loads(_BLAZEPOSE_ANNY.read_text(encoding="utf-8"))["keypoints"]
    out = {}
    for name, entry in data.items():
        w = np.asarray(entry["weights"], dtype=np.float64)
        out[name] = (np.asarray(entry["vertices"], dtype=np.int64), w / w.sum())
    return out


def body25_regressor(model: BodyModel, source: str = "openpose") -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """BODY_25 keypoints that ``source`` places at a blend of mesh vertices instead of the
    definitions of :func:`body25_sources`: name -> ``(vertex ids (k,), weights (k,))``, the
    weights non-negative and summing to one.

    Empty for ``"openpose"``. For ``"blazepose"`` on Anny: the 21 keypoints BlazePose gives,
    plus ``MidHip`` and ``Neck`` as the midpoints of the hips and shoulders (how ``prepare``
    forms them). Another body model has no BlazePose points: the OpenPose definitions are used,
    with a warning.
    """
    if source not in KEYPOINT_SOURCES:
        raise OptionError(f"unknown keypoint source {source!r} (known: {', '.join(KEYPOINT_SOURCES)})")
    if source == "openpose":
        return {}
    if model.name != "anny":
        log.warning("no BlazePose keypoint model for body model %r: fitting BlazePose keypoints to the OpenPose points", model.name)
        return {}
    out = dict(_blazepose_anny())
    for mid, (a, b) in {"MidHip": ("LHip", "RHip"), "Neck": ("LShoulder", "RShoulder")}.items():
        ids = np.concatenate([out[a][0], out[b][0]])
        w = np.concatenate([out[a][1], out[b][1]]) / 2
        uniq, inv = np.unique(ids, return_inverse=True)
        out[mid] = (uniq, np.bincount(inv, weights=w))
    return {n: out[n] for n in BODY25_NAMES if n in out}


def derive_anny_body25_vertices(model: BodyModel) -> dict[str, int]:
    """The geometric rules behind :data:`ANNY_BODY25_VERTICES`, on the zero-pose average body.

    Rest frame: facing -y, left at +x, z up. Shells are the mesh's connected components (the
    largest is the skin; the two 72-vertex shells are the eyeballs).

    * ``Nose``: the most anterior (min y) skin vertex within 5 mm of the mid-sagittal plane
      between the head joint and the front-head markers' height.
    * ``LEye``/``REye``: the most anterior vertex of the left (+x) / right eyeball shell (cornea).
    * ``LEar``/``REar``: the most lateral skin vertex of the head part within 2 cm of eye
      height, behind the cheek markers (y > LCHEECK y).
    * ``LBigToe``/``RBigToe``: the most anterior foot vertex medial of the midpoint of the
      MT1/MT5 markers; ``LSmallToe``/``RSmallToe``: the most anterior foot vertex lateral of
      the MT5 marker minus 1.5 cm.
    * ``LHeel``/``RHeel``: the LHEE/RHEE marker vertices (posterior heel).
    """
    import torch
    import trimesh

    from lemo_phys.body.segmentation import part_names, vertex_parts

    if model.name != "anny":
        raise ValueError("derive_anny_body25_vertices needs the Anny body model")
    with torch.no_grad():
        V = model(model.empty_params(1)).vertices[0].double().numpy()
    faces = model.faces
    mesh = trimesh.Trimesh(V, faces, process=False)
    comps = sorted(trimesh.graph.connected_components(mesh.edges, nodes=np.arange(len(V))), key=len)
    skin = np.zeros(len(V), bool)
    skin[comps[-1]] = True
    eyes = [c for c in comps if len(c) < 150]
    mk = {n: int(i) for n, i in zip(model.marker_names, model.marker_vertex_ids())}
    parts = vertex_parts(model)
    names = part_names(model)
    out: dict[str, int] = {}

    def pick(mask: np.ndarray, key: np.ndarray) -> int:
        ids = np.flatnonzero(mask)
        if ids.size == 0:
            raise AssertionError("a BODY_25 vertex rule matched no vertex")
        return int(ids[np.argmin(key[ids])])

    with torch.no_grad():
        head_z = float(model(model.empty_params(1), return_vertices=False).joints[0, CANONICAL_JOINTS.index("head"), 2])
    fhd_z = V[mk["LFHD"], 2]
    out["Nose"] = pick(skin & (np.abs(V[:, 0]) < 0.005) & (V[:, 2] > head_z) & (V[:, 2] < fhd_z), V[:, 1])
    eye_l = max(eyes, key=lambda c: V[c, 0].mean())
    eye_r = min(eyes, key=lambda c: V[c, 0].mean())
    for name, comp in (("LEye", eye_l), ("REye", eye_r)):
        m = np.zeros(len(V), bool)
        m[comp] = True
        out[name] = pick(m, V[:, 1])
    eye_z = V[out["LEye"], 2]
    head = parts == names.index("head")
    band = skin & head & (np.abs(V[:, 2] - eye_z) < 0.02) & (V[:, 1] > V[mk["LCHEECK"], 1])
    out["LEar"] = pick(band & (V[:, 0] > 0), -V[:, 0])
    out["REar"] = pick(band & (V[:, 0] < 0), V[:, 0])
    for side, sign in (("L", 1.0), ("R", -1.0)):
        foot = skin & np.isin(parts, [names.index(f"{'left' if side == 'L' else 'right'}_{p}") for p in ("ankle", "foot")])
        mt1, mt5 = sign * V[mk[f"{side}MT1"], 0], sign * V[mk[f"{side}MT5"], 0]
        lateral = sign * V[:, 0]
        out[f"{side}BigToe"] = pick(foot & (lateral < (mt1 + mt5) / 2), V[:, 1])
        out[f"{side}SmallToe"] = pick(foot & (lateral > mt5 - 0.015), V[:, 1])
        out[f"{side}Heel"] = mk[f"{side}HEE"]
    return {n: out[n] for n in BODY25_VERTEX_KEYPOINTS}


__all__ = [
    "ANNY_BODY25_VERTICES",
    "BODY25_JOINTS",
    "BODY25_LIMBS",
    "BODY25_LR_PAIRS",
    "BODY25_VERTEX_KEYPOINTS",
    "KEYPOINTS_SOURCE_FILE",
    "KEYPOINT_SOURCES",
    "SMPLX_BODY25_VERTICES",
    "body25_points",
    "body25_regressor",
    "body25_sources",
    "body25_vertex_ids",
    "body25_vertex_order",
    "derive_anny_body25_vertices",
    "read_keypoints_source",
    "write_keypoints_source",
]
