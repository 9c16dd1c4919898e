"""Fuzz and property tests of the readers under bad input (issue 8, robustness).

Every reader, given a damaged file (truncated, bytes flipped, NaN/inf, wrong shapes, wrong
units, empty, 1-frame or absurdly long sequences), must either return a valid result or
raise :class:`lemo_phys.errors.InputError` whose message names the file -- never another
exception from deep in a library, and never a silently wrong result.

Conventions of the data made here: world z-up, metres; no quaternions are written.
"""

from __future__ import annotations

import io
import json
import logging
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion, read_amass, write_motion_npz
from lemo_phys.mocap.bvh import parse_bvh, read_bvh
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration
from lemo_phys.io.keypoints import Keypoints2D, read_keypoints, write_keypoints
from lemo_phys.io.prox import ProxRecording, ProxWriter
from lemo_phys.scene.mesh import SceneMesh, load_scene_mesh

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _mutate(data: bytes, draw_op: tuple[str, int, int]) -> bytes:
    """Apply one damage to ``data``: truncate at, flip a byte at, or delete a span at a position."""
    op, pos, val = draw_op
    pos = pos % (len(data) + 1)
    if op == "truncate":
        return data[:pos]
    if op == "flip" and pos < len(data):
        return data[:pos] + bytes([data[pos] ^ (1 + val % 255)]) + data[pos + 1 :]
    if op == "delete":
        return data[:pos] + data[pos + 1 + val % 64 :]
    return data[:pos] + b"\x00" * (1 + val % 16) + data[pos:]  # "zeros"


DAMAGE = st.tuples(st.sampled_from(["truncate", "flip", "delete", "zeros"]), st.integers(0, 10**6), st.integers(0, 255))


# ================================================================================== BVH

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: %d
Frame Time: 0.0333333
%s
"""


def _bvh_text(n_frames: int, claimed: int | None = None) -> str:
    rows = "\n".join(f"{0.1 * i} 90 0 {i} 0 0 0 {2 * i} 0" for i in range(n_frames))
    return BVH % (n_frames if claimed is None else claimed, rows)


def _check_bvh_result(path: Path) -> None:
    try:
        data = parse_bvh(path)
    except InputError as exc:
        assert str(path) in str(exc)
        return
    assert data.motion.ndim == 2 and data.motion.shape[0] >= 1
    assert np.isfinite(data.motion).all()
    try:
        positions = read_bvh(path, scale=0.01, up_axis="y").positions
    except InputError as exc:
        assert str(path) in str(exc)
        return
    assert positions.shape[0] == data.motion.shape[0] and np.isfinite(positions).all()


@FUZZ
@given(damage=DAMAGE)
def test_bvh_damaged_bytes_give_input_error_or_valid_motion(damage) -> None:
    raw = _mutate(_bvh_text(4).encode(), damage)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.bvh"
        path.write_bytes(raw)
        _check_bvh_result(path)


@FUZZ
@given(row=st.integers(0, 2), col=st.integers(0, 8), token=st.sampled_from(["nan", "inf", "-inf", "1e999", "abc", "", "1 2", "0x10"]))
def test_bvh_bad_numbers_are_rejected_with_line(row: int, col: int, token: str) -> None:
    lines = _bvh_text(3).splitlines()
    first = lines.index("Frame Time: 0.0333333") + 1
    values = lines[first + row].split()
    values[col] = token
    lines[first + row] = " ".join(values)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.bvh"
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(InputError, match="line"):
            parse_bvh(path)


@pytest.mark.parametrize("claimed", [0, -1, 2, 10**9, 10**30])
def test_bvh_frame_count_header_that_lies(tmp_path: Path, claimed: int) -> None:
    """A header claiming 10^9 frames with 3 rows present is an error at once (no huge allocation)."""
    path = tmp_path / "clip.bvh"
    path.write_text(_bvh_text(3, claimed=claimed))
    with pytest.raises(InputError, match="Frames|frame"):
        parse_bvh(path)


def test_bvh_one_frame_and_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "one.bvh"
    path.write_text(_bvh_text(1))
    assert read_bvh(path, scale=0.01, up_axis="y").positions.shape[0] == 1
    empty = tmp_path / "empty.bvh"
    empty.write_text("")
    with pytest.raises(InputError, match="empty.bvh"):
        parse_bvh(empty)


# ============================================================================= keypoints

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10**6) | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=80) | st.dictionaries(st.sampled_from(["people", "pose_keypoints_2d", "hand_left_keypoints_2d", "face_keypoints_2d", "x"]), children, max_size=4),
    max_leaves=120,
)


def _check_keypoints(path: Path) -> None:
    try:
        kps = read_keypoints(path)
    except InputError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(kps, Keypoints2D)
    assert kps.body.shape == (25, 3) and np.isfinite(kps.stacked()).all() and (kps.body[:, 2] >= 0).all()


@FUZZ
@given(doc=JSON_VALUES)
def test_keypoint_json_any_structure(doc) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f_keypoints.json"
        path.write_text(json.dumps(doc))  # NaN/Infinity literals included: Python's json writes them
        _check_keypoints(path)


@FUZZ
@given(people=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=75, max_size=75), max_size=3))
def test_keypoint_json_people_with_random_numbers(people) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f_keypoints.json"
        path.write_text(json.dumps({"version": 1.3, "people": [{"pose_keypoints_2d": p} for p in people]}))
        expect_error = any(not np.isfinite(p).all() or (np.asarray(p).reshape(25, 3)[:, 2] < 0).any() for p in people)
        if expect_error:
            with pytest.raises(InputError, match="f_keypoints.json"):
                read_keypoints(path)
        else:
            _check_keypoints(path)


@FUZZ
@given(damage=DAMAGE)
def test_keypoint_json_damaged_bytes(damage) -> None:
    kps = Keypoints2D.empty()
    kps.body[:, 0] = np.arange(25.0)
    kps.body[:, 2] = 0.9
    with tempfile.TemporaryDirectory() as tmp:
        good = write_keypoints(Path(tmp) / "good_keypoints.json", kps)
        path = Path(tmp) / "f_keypoints.json"
        path.write_bytes(_mutate(good.read_bytes(), damage))
        _check_keypoints(path)


# ============================================================================ AMASS npz


JOINTS = tuple(f"joint{j}" for j in range(21))


def _motion(T: int) -> AmassMotion:
    rng = np.random.default_rng(0)
    return AmassMotion(
        trans=rng.normal(size=(T, 3)) * 0.1, root_orient=rng.normal(size=(T, 3)) * 0.1, poses=rng.normal(size=(T, 63)) * 0.1,
        betas=np.zeros(6), fps=30.0, body_model="anny", gender="neutral", joint_names=JOINTS,
    )  # fmt: skip


def _check_amass(path: Path) -> None:
    try:
        m = read_amass(path)
    except InputError as exc:
        assert str(path) in str(exc)
        return
    assert m.n_frames >= 1 and np.isfinite(m.trans).all() and np.isfinite(m.poses).all() and m.fps > 0


@FUZZ
@given(damage=DAMAGE)
def test_amass_damaged_bytes(damage) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        good = write_motion_npz(Path(tmp) / "good.npz", _motion(5))
        path = Path(tmp) / "clip.npz"
        path.write_bytes(_mutate(good.read_bytes(), damage))
        _check_amass(path)


@FUZZ
@given(key=st.sampled_from(["trans", "root_orient", "poses", "betas", "mocap_frame_rate"]),
       shape=st.lists(st.integers(0, 70), min_size=0, max_size=3).map(tuple),
       fill=st.sampled_from([0.0, np.nan, np.inf, -np.inf, 1.0]))  # fmt: skip
def test_amass_wrong_shapes_and_non_finite(key: str, shape: tuple, fill: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        good = write_motion_npz(Path(tmp) / "good.npz", _motion(5))
        with np.load(good) as d:
            arrays = {k: d[k] for k in d.files}
        arrays[key] = np.full(shape, fill)
        path = Path(tmp) / "clip.npz"
        np.savez(path, **arrays)
        _check_amass(path)


def test_amass_empty_and_one_frame(tmp_path: Path) -> None:
    m = read_amass(write_motion_npz(tmp_path / "one.npz", _motion(1)))
    assert m.n_frames == 1
    good = write_motion_npz(tmp_path / "good.npz", _motion(3))
    with np.load(good) as d:
        arrays = {k: d[k] for k in d.files}
    arrays.update(trans=np.zeros((0, 3)), root_orient=np.zeros((0, 3)), poses=np.zeros((0, 63)))
    np.savez(tmp_path / "empty.npz", **arrays)
    with pytest.raises(InputError, match="empty.npz.*no frames|empty.npz"):
        read_amass(tmp_path / "empty.npz")


def _npy_header_claiming(rows: int, cols: int) -> bytes:
    """An .npy file whose header says ``(rows, cols)`` float64 but holds one row of data."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (rows, cols)})
    return buf.getvalue() + np.zeros(cols).tobytes()


def test_amass_header_claiming_a_billion_frames(tmp_path: Path) -> None:
    """A truncated npz whose 'trans' header claims 10^9 frames: an InputError, not a crash."""
    good = write_motion_npz(tmp_path / "good.npz", _motion(3))
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.namelist():
            data = _npy_header_claiming(10**9, 3) if item == "trans.npy" else src.read(item)
            dst.writestr(item, data)
    import resource

    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(InputError, match="huge.npz.*truncated or corrupt"):
        read_amass(path)
    # nothing sized from the header is allocated (24 GB would be): peak RSS grows < 100 MiB (KiB on Linux)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before < 100 * 1024


def test_amass_millimetre_trajectory_is_flagged(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Files document metres. read_amass returns what is stored but warns about a trajectory in
    millimetres (a body kilometres away); check_metres turns that into an InputError."""
    from lemo_phys.io.amass import check_metres

    m = _motion(4)
    mm = AmassMotion(trans=m.trans * 1000 + 1500.0, root_orient=m.root_orient, poses=m.poses, betas=m.betas, fps=30.0, body_model="anny", gender="neutral", joint_names=JOINTS)
    path = write_motion_npz(tmp_path / "mm.npz", mm)
    caplog.set_level(logging.WARNING)
    got = read_amass(path)
    np.testing.assert_array_equal(got.trans, mm.trans)
    assert any("mm.npz" in r.getMessage() and "metres" in r.getMessage() for r in caplog.records)
    with pytest.raises(InputError, match="mm.npz.*metres"):
        check_metres(got, str(path))
    assert check_metres(m, "ok") is m  # metres pass


# ================================================================================ meshes


def _box(extents=(1.0, 2.0, 0.5)) -> SceneMesh:
    import trimesh

    box = trimesh.creation.box(extents=extents)
    return SceneMesh(np.asarray(box.vertices), np.asarray(box.faces), np.zeros(len(box.faces), np.int64), ("box",), source="box")


def _check_mesh(path: Path) -> None:
    try:
        mesh = load_scene_mesh(path)
    except InputError as exc:
        assert str(path) in str(exc)
        return
    assert len(mesh.vertices) > 0 and len(mesh.faces) > 0
    assert np.isfinite(mesh.vertices).all()
    assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory) -> dict[str, bytes]:
    folder = tmp_path_factory.mktemp("meshes")
    box = _box()
    box.save_ply(folder / "box.ply")
    box.to_trimesh().export(folder / "box.obj")
    box.to_trimesh().export(folder / "box_ascii.ply", encoding="ascii")
    return {name: (folder / name).read_bytes() for name in ("box.ply", "box.obj", "box_ascii.ply")}


@FUZZ
@given(name=st.sampled_from(["box.ply", "box.obj", "box_ascii.ply"]), damage=DAMAGE)
def test_mesh_damaged_bytes(mesh_files, name: str, damage) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name.replace("_ascii", "")
        path.write_bytes(_mutate(mesh_files[name], damage))
        _check_mesh(path)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_mesh_non_finite_vertex(tmp_path: Path, mesh_files, value: str) -> None:
    text = mesh_files["box.obj"].decode()
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[k] = f"v {value} 0 0"
    path = tmp_path / "bad.obj"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="bad.obj"):
        load_scene_mesh(path)


def test_millimetre_mesh_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Documented: a mesh larger than 50 m is loaded but a warning names the likely unit."""
    box = _box((6.0, 4.0, 2.5))  # a room
    mm = SceneMesh(box.vertices * 1000.0, box.faces, box.face_labels, box.labels, source="mm")
    mm.save_ply(tmp_path / "room_mm.ply")
    caplog.set_level(logging.WARNING)
    mesh = load_scene_mesh(tmp_path / "room_mm.ply")
    assert np.ptp(mesh.vertices, axis=0).max() == pytest.approx(6000.0)
    assert any("millimetres" in r.getMessage() and "room_mm.ply" in r.getMessage() for r in caplog.records)
    assert np.ptp(load_scene_mesh(tmp_path / "room_mm.ply", scale=0.001).vertices, axis=0).max() == pytest.approx(6.0)


def test_empty_mesh_files(tmp_path: Path) -> None:
    for name in ("empty.ply", "empty.obj"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(InputError, match=name):
            load_scene_mesh(tmp_path / name)


# ================================================================================= PROX

REC = "N3Room_00001_01"


def _calibration() -> KinectCalibration:
    color = CameraIntrinsics(K=np.array([[106.0, 0, 95.5], [0, 106.0, 53.5], [0, 0, 1]]), dist=np.zeros(5), width=192, height=108)
    depth = CameraIntrinsics(K=np.array([[68.0, 0, 47.5], [0, 68.0, 39.5], [0, 0, 1]]), dist=np.zeros(5), width=96, height=80)
    T = np.eye(4)
    T[0, 3] = -0.05
    return KinectCalibration(color, depth, T)


@pytest.fixture(scope="module")
def prox_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("prox")
    cal = _calibration()
    T_world_camera = np.eye(4)
    T_world_camera[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # camera looks along world +y
    T_world_camera[:3, 3] = (0.0, -2.0, 1.2)
    writer = ProxWriter(root, REC, cal, T_world_camera, "N3Room")
    w, h = cal.color.size
    for i in range(3):
        mask = np.zeros((h, w), bool)
        mask[20:90, 70:120] = True
        kps = Keypoints2D.empty()
        kps.body[:, 0] = 80 + np.arange(25)
        kps.body[:, 1] = 25 + 2 * np.arange(25)
        kps.body[:, 2] = 0.8
        color = np.full((h, w, 3), 40 * i, np.uint8)
        writer.write_frame(i, color, np.full((cal.depth.height, cal.depth.width), 2.0 + 0.1 * i), mask, kps)
    return root


def _all_files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


@FUZZ
@given(data=st.data())
def test_prox_layout_with_damaged_files(prox_root: Path, data) -> None:
    """Any damaged file of the layout: open() raises InputError naming a path, or flags frames."""
    files = _all_files(prox_root)
    picked = data.draw(st.lists(st.sampled_from(files), min_size=1, max_size=3, unique=True))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "root"
        shutil.copytree(prox_root, root)
        for rel in picked:
            action = data.draw(st.sampled_from(["delete", "damage", "empty"]))
            path = root / rel
            if action == "delete":
                path.unlink()
            elif action == "empty":
                path.write_bytes(b"")
            else:
                path.write_bytes(_mutate(path.read_bytes(), data.draw(DAMAGE)))
        try:
            rec = ProxRecording.open(root, REC, check_images=True)
        except InputError as exc:
            assert str(root) in str(exc)
            return
        keypoints = rec.load_all_keypoints()
        assert keypoints.shape == (rec.num_frames, 25, 3) and np.isfinite(keypoints).all()
        for i in rec.valid_indices:  # frames not flagged must read cleanly
            assert rec.read_depth(int(i)).shape == (80, 96)
            assert rec.read_color(int(i)).shape == (108, 192, 3)
            if rec.has_masks:
                assert rec.read_mask(int(i)).any()
        for i in np.flatnonzero(~rec.valid):
            assert rec.frames[i] in rec.problems


@pytest.mark.parametrize("payload", ["[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]", "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]", "[[NaN,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]",
                                     "[[2,0,0,0],[0,2,0,0],[0,0,2,0],[0,0,0,1]]", "[[1,0,0,1500],[0,1,0,0],[0,0,1,2000],[0,0,0,1]]"])  # fmt: skip
def test_prox_bad_cam2world(prox_root: Path, tmp_path: Path, payload: str) -> None:
    root = tmp_path / "root"
    shutil.copytree(prox_root, root)
    (root / "cam2world" / "N3Room.json").write_text(payload)
    with pytest.raises(InputError, match="N3Room.json"):
        ProxRecording.open(root, REC)


def test_prox_empty_recording(prox_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    shutil.copytree(prox_root, root)
    for folder in ("Color", "Depth", "BodyIndexColor"):
        for p in (root / "recordings" / REC / folder).iterdir():
            p.unlink()
    for p in (root / "keypoints" / REC).iterdir():
        p.unlink()
    with pytest.raises(InputError, match="no frames"):
        ProxRecording.open(root, REC)


# ============================================================================ DeepMimic


def _deepmimic_rows(T: int) -> list[list[float]]:
    """Humanoid3d rows (44 numbers): duration, root position (3, Y-up), root quaternion wxyz, joints."""
    row = [1.0 / 30.0, 0.0, 0.9, 0.0, 1.0, 0.0, 0.0, 0.0] + [1.0, 0.0, 0.0, 0.0] * 2 + [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    row += [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0][: 44 - len(row)]
    assert len(row) == 44
    return [list(row) for _ in range(T)]


@FUZZ
@given(T=st.integers(1, 4), row=st.integers(0, 3), col=st.integers(0, 43),
       value=st.sampled_from([float("nan"), float("inf"), -1.0, 0.0, 1e300, "x", None, [1.0]]))  # fmt: skip
def test_deepmimic_bad_values(T: int, row: int, col: int, value) -> None:
    from lemo_phys.mocap.deepmimic import read_deepmimic

    rows = _deepmimic_rows(T)
    rows[row % T][col] = value
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "humanoid3d_clip.txt"
        path.write_text(json.dumps({"Loop": "none", "Frames": rows}))
        try:
            motion = read_deepmimic(path)
        except InputError as exc:
            assert str(path) in str(exc)
            return
        assert motion.positions.shape[0] >= 1 and np.isfinite(motion.positions).all() and motion.fps > 0


@FUZZ
@given(damage=DAMAGE)
def test_deepmimic_damaged_bytes(damage) -> None:
    from lemo_phys.mocap.deepmimic import read_deepmimic

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "humanoid3d_clip.txt"
        path.write_bytes(_mutate(json.dumps({"Loop": "none", "Frames": _deepmimic_rows(3)}).encode(), damage))
        try:
            motion = read_deepmimic(path)
        except InputError as exc:
            assert str(path) in str(exc)
            return
        assert np.isfinite(motion.positions).all() and motion.fps > 0
