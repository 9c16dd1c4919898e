"""Labelled triangle meshes of 3D scenes (world frame z-up, metres, right-handed).

A :class:`SceneMesh` is one triangle soup for a whole scene in which every face carries
an object label (an index into :attr:`SceneMesh.labels`). It is what the SDF builder,
the physics scene exporter and the viewers consume.

File formats (:func:`load_scene_mesh`): PLY, OBJ, glTF/GLB and COLLADA (DAE), read with
trimesh. Scene graphs are flattened with their node transforms and every geometry node
becomes one object label (its node name). Axis conventions:

* glTF/GLB are Y-up by specification; COLLADA says so in ``<up_axis>``; a Y-up source is
  rotated to z-up with ``(x, y, z) -> (x, -z, y)`` (+90 deg about x);
* COLLADA ``<unit meter="...">`` is applied (trimesh ignores it; Gazebo honours it);
* PLY and OBJ carry no convention: ``up="auto"`` assumes z-up for them.

Labels on disk (:meth:`SceneMesh.save_ply`): a binary little-endian PLY with a per-face
``int label`` property and the label names as JSON in a header comment line
``comment lemo_labels ["floor", "sofa_0", ...]`` -- one self-contained file, no sidecar.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.utils.atomic import write_bytes

log = logging.getLogger(__name__)

UpAxis = Literal["auto", "z", "y"]

#: Rotation taking a Y-up frame to the z-up world: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: Extent (m) above which a scene is probably not in metres.
SUSPICIOUS_EXTENT_M = 50.0

MESH_SUFFIXES = (".ply", ".obj", ".gltf", ".glb", ".dae")
_PLY_LABEL_COMMENT = "lemo_labels"
_DEFAULT_RGBA = np.array([200, 200, 200, 255], dtype=np.uint8)


@dataclass(eq=False)
class SceneMesh:
    """A labelled triangle mesh in the world frame (z-up, metres).

    Attributes:
        vertices: (V, 3) float64 vertex positions in metres.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        face_labels: (F,) int64 object id of each face, an index into ``labels``.
        labels: object names; ``labels[i]`` names label id ``i``.
        vertex_colors: optional (V, 4) uint8 RGBA.
        source: where the mesh came from (file path or generator), used in messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray
    labels: tuple[str, ...]
    vertex_colors: np.ndarray | None = None
    source: str = "<memory>"

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.face_labels = np.ascontiguousarray(self.face_labels, dtype=np.int64)
        self.labels = tuple(str(x) for x in self.labels)
        if self.vertex_colors is not None:
            self.vertex_colors = _as_rgba(np.asarray(self.vertex_colors), self.source)
        validate_mesh(self)

    # ------------------------------------------------------------------ properties
    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces F."""
        return int(self.faces.shape[0])

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds [min, max] of the referenced vertices, metres."""
        used = self.vertices[np.unique(self.faces)]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    @property
    def extents(self) -> np.ndarray:
        """(3,) size of :attr:`bounds` in metres."""
        b = self.bounds
        return b[1] - b[0]

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 triangle corner positions, metres."""
        return self.vertices[self.faces]

    def label_id(self, label: str | int) -> int:
        """The integer id of ``label`` (a name or an id); :class:`OptionError` if unknown."""
        if isinstance(label, (int, np.integer)):
            if not 0 <= int(label) < len(self.labels):
                raise OptionError(f"{self.source}: label id {label} out of range 0..{len(self.labels) - 1}")
            return int(label)
        try:
            return self.labels.index(label)
        except ValueError:
            raise OptionError(
                f"{self.source}: unknown object label {label!r}; labels are {list(self.labels)}"
            ) from None

    # ------------------------------------------------------------------ conversions
    def to_trimesh(self):  # -> trimesh.Trimesh (imported lazily)
        """A ``trimesh.Trimesh`` (not processed: vertex order kept) with ``face_attributes['label']``."""
        import trimesh

        mesh = trimesh.Trimesh(
            vertices=self.vertices.copy(),
            faces=self.faces.copy(),
            vertex_colors=None if self.vertex_colors is None else self.vertex_colors.copy(),
            process=False,
        )
        mesh.face_attributes["label"] = self.face_labels.copy()
        mesh.metadata["labels"] = list(self.labels)
        return mesh

    def save_ply(self, path: str | Path) -> Path:
        """Atomically write a binary little-endian PLY (float32 xyz, optional RGBA).

        Labels are stored in the file itself: a per-face ``int label`` property and the
        names as a JSON list in the header line ``comment lemo_labels [...]``.
        Positions are stored as float32 (about 1 um resolution at 10 m).
        """
        path = Path(path)
        write_bytes(path, _ply_bytes(self))
        log.debug("wrote %s (%d vertices, %d faces, %d labels)", path, self.n_vertices, self.n_faces, len(self.labels))
        return path

    # ------------------------------------------------------------------ editing
    def select(self, labels: Iterable[str | int]) -> SceneMesh:
        """The sub-mesh of the faces whose label is in ``labels`` (names or ids).

        Unused vertices are dropped; kept labels keep their original relative order and
        are renumbered 0..L'-1.
        """
        ids = sorted({self.label_id(x) for x in labels})
        if not ids:
            raise OptionError(f"{self.source}: select() needs at least one label")
        keep = np.isin(self.face_labels, ids)
        remap = np.full(len(self.labels), -1, dtype=np.int64)
        remap[ids] = np.arange(len(ids))
        return _compact(
            self.vertices,
            self.faces[keep],
            remap[self.face_labels[keep]],
            tuple(self.labels[i] for i in ids),
            self.vertex_colors,
            self.source,
        )

    def transformed(self, transform: np.ndarray) -> SceneMesh:
        """A copy with vertices mapped by the 4x4 ``transform`` (new_frame_from_this_frame).

        Faces are flipped when the transform mirrors (negative determinant) so that they
        stay counter-clockwise seen from outside.
        """
        transform = np.asarray(transform, dtype=np.float64)
        if transform.shape != (4, 4):
            raise ValueError(f"{self.source}: transform must be 4x4, got {transform.shape}")
        verts = self.vertices @ transform[:3, :3].T + transform[:3, 3]
        faces = self.faces[:, ::-1] if np.linalg.det(transform[:3, :3]) < 0 else self.faces
        return SceneMesh(verts, faces.copy(), self.face_labels.copy(), self.labels, self.vertex_colors, self.source)

    def relabelled(self, label: str) -> SceneMesh:
        """A copy in which every face carries the single label ``label``."""
        return SceneMesh(
            self.vertices, self.faces, np.zeros(self.n_faces, np.int64), (label,), self.vertex_colors, self.source
        )


# ---------------------------------------------------------------------- validation
def validate_mesh(mesh: SceneMesh) -> None:
    """Raise unless the arrays form a valid mesh; the message names ``mesh.source``.

    :class:`InputFileError` for bad content (empty, NaN vertices, face indices or labels out
    of range), :class:`ValueError` for arrays of the wrong shape (a programming error).
    """
    where = mesh.source
    v, f, fl = mesh.vertices, mesh.faces, mesh.face_labels
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{where}: vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{where}: faces must have shape (F, 3), got {f.shape}")
    if f.shape[0] == 0 or v.shape[0] == 0:
        raise InputFileError(f"{where}: the mesh is empty ({v.shape[0]} vertices, {f.shape[0]} faces)")
    bad_v = ~np.isfinite(v).all(axis=1)
    if bad_v.any():
        raise InputFileError(
            f"{where}: {int(bad_v.sum())} vertices are NaN or infinite (first at index {int(np.argmax(bad_v))})"
        )
    if f.min() < 0 or f.max() >= v.shape[0]:
        bad = int(np.argmax((f < 0).any(axis=1) | (f >= v.shape[0]).any(axis=1)))
        raise InputFileError(
            f"{where}: face {bad} references vertex {f[bad].tolist()} but there are only {v.shape[0]} vertices"
        )
    if fl.shape != (f.shape[0],):
        raise ValueError(f"{where}: face_labels must have shape ({f.shape[0]},), got {fl.shape}")
    if len(mesh.labels) == 0:
        raise InputFileError(f"{where}: a mesh needs at least one label")
    if fl.min() < 0 or fl.max() >= len(mesh.labels):
        raise InputFileError(f"{where}: face label {int(fl.max())} out of range for {len(mesh.labels)} labels")
    if any("\n" in x or "\r" in x for x in mesh.labels):
        raise InputFileError(f"{where}: labels must not contain line breaks")
    if mesh.vertex_colors is not None and mesh.vertex_colors.shape != (v.shape[0], 4):
        raise ValueError(f"{where}: vertex_colors must have shape ({v.shape[0]}, 4), got {mesh.vertex_colors.shape}")


def _as_rgba(colors: np.ndarray, where: str) -> np.ndarray:
    if colors.ndim != 2 or colors.shape[1] not in (3, 4):
        raise InputFileError(f"{where}: vertex colours must have shape (V, 3) or (V, 4), got {colors.shape}")
    if np.issubdtype(colors.dtype, np.floating):
        if not np.isfinite(colors).all():
            raise InputFileError(f"{where}: vertex colours contain NaN")
        colors = np.clip(np.round(colors * 255.0 if colors.max() <= 1.0 else colors), 0, 255)
    colors = colors.astype(np.uint8)
    if colors.shape[1] == 3:
        colors = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)
    return np.ascontiguousarray(colors)


def _compact(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_labels: np.ndarray,
    labels: tuple[str, ...],
    colors: np.ndarray | None,
    source: str,
) -> SceneMesh:
    """A SceneMesh keeping only the vertices that ``faces`` reference."""
    used, inverse = np.unique(faces, return_inverse=True)
    return SceneMesh(
        vertices[used],
        inverse.reshape(faces.shape),
        face_labels,
        labels,
        None if colors is None else colors[used],
        source,
    )


def concatenate(meshes: Sequence[SceneMesh], source: str = "<concatenated>") -> SceneMesh:
    """Join meshes into one. Labels with the same name are merged into one object id.

    Vertex colours are kept if any input has them (others get grey 200).
    """
    if not meshes:
        raise ValueError("concatenate() needs at least one mesh")
    names: list[str] = []
    index: dict[str, int] = {}
    verts, faces, flabels, colors = [], [], [], []
    any_colors = any(m.vertex_colors is not None for m in meshes)
    offset = 0
    for m in meshes:
        remap = np.empty(len(m.labels), np.int64)
        for i, name in enumerate(m.labels):
            if name not in index:
                index[name] = len(names)
                names.append(name)
            remap[i] = index[name]
        verts.append(m.vertices)
        faces.append(m.faces + offset)
        flabels.append(remap[m.face_labels])
        if any_colors:
            colors.append(m.vertex_colors if m.vertex_colors is not None else np.tile(_DEFAULT_RGBA, (m.n_vertices, 1)))
        offset += m.n_vertices
    return SceneMesh(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(flabels),
        tuple(names),
        np.concatenate(colors) if any_colors else None,
        source,
    )


# ---------------------------------------------------------------------- PLY writing
def _ply_bytes(mesh: SceneMesh) -> bytes:
    has_color = mesh.vertex_colors is not None
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment lemo-phys scene mesh: world frame z-up, metres",
        f"comment {_PLY_LABEL_COMMENT} {json.dumps(list(mesh.labels), ensure_ascii=True)}",
        f"element vertex {mesh.n_vertices}",
        "property float x",
        "property float y",
        "property float z",
    ]
    vdtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if has_color:
        header += ["property uchar red", "property uchar green", "property uchar blue", "property uchar alpha"]
        vdtype += [("rgba", "u1", (4,))]
    header += [
        f"element face {mesh.n_faces}",
        "property list uchar int vertex_indices",
        "property int label",
        "end_header",
    ]
    vdata = np.empty(mesh.n_vertices, dtype=vdtype)
    vdata["x"], vdata["y"], vdata["z"] = mesh.vertices.T.astype(np.float32)
    if has_color:
        vdata["rgba"] = mesh.vertex_colors
    fdata = np.empty(mesh.n_faces, dtype=[("n", "u1"), ("idx", "<i4", (3,)), ("label", "<i4")])
    fdata["n"] = 3
    fdata["idx"] = mesh.faces.astype(np.int32)
    fdata["label"] = mesh.face_labels.astype(np.int32)
    return ("\n".join(header) + "\n").encode("ascii") + vdata.tobytes() + fdata.tobytes()


def _read_ply_header(path: Path) -> list[str]:
    """The header lines of a PLY file (up to ``end_header``)."""
    lines: list[str] = []
    with open(path, "rb") as fh:
        for _ in range(10_000):
            raw = fh.readline()
            if not raw:
                break
            line = raw.decode("ascii", errors="replace").strip()
            lines.append(line)
            if line == "end_header":
                return lines
    raise InputFileError(f"{path}: not a PLY file (no 'end_header' line)")


# ---------------------------------------------------------------------- loading
def load_scene_mesh(
    path: str | Path,
    up: UpAxis = "auto",
    scale: float = 1.0,
    label: str | None = None,
) -> SceneMesh:
    """Read a PLY/OBJ/glTF/GLB/DAE scene into a z-up, metre :class:`SceneMesh`.

    Args:
        path: mesh file.
        up: the source's up axis. ``"auto"``: glTF/GLB are Y-up (spec), COLLADA per its
            ``<up_axis>``, PLY/OBJ z-up. ``"y"`` rotates (x, y, z) -> (x, -z, y).
        scale: extra factor applied after the COLLADA unit and the up-axis rotation
            (e.g. 0.01 for a centimetre PLY).
        label: if given, every face gets this one label instead of per-node labels.

    Labels: a PLY written by :meth:`SceneMesh.save_ply` keeps its labels; other single
    meshes get the file stem; scene graphs get one label per geometry node (node name).
    A mesh larger than 50 m logs a warning naming the likely scale.

    Raises:
        InputFileError: missing, unreadable, corrupt or empty file; NaN vertices; face
            indices out of range; unknown format. The message names the file.
        OptionError: ``scale`` not a positive number, ``up`` not 'auto', 'z' or 'y'.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: no such mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputFileError(f"{path}: unsupported mesh format {suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    if not np.isfinite(scale) or scale <= 0:
        raise OptionError(f"{path}: scale must be a positive number, got {scale}")

    unit_m = 1.0
    if suffix == ".ply":
        mesh_source_frame = _load_ply(path)
        source_up = "z"
    else:
        if suffix == ".dae":
            unit_m, source_up = _collada_asset(path)
        elif suffix in (".gltf", ".glb"):
            source_up = "y"
        else:
            source_up = "z"
        mesh_source_frame = _load_scene_graph(path)
    if up == "auto":
        up_resolved = source_up
        if suffix in (".obj", ".ply"):
            log.debug("%s: %s has no up-axis convention; assuming z-up (pass up='y' for a Y-up source)", path, suffix)
    elif up in ("z", "y"):
        up_resolved = up
    else:
        raise OptionError(f"{path}: up must be 'auto', 'z' or 'y', got {up!r}")

    world_from_source = np.eye(4)
    world_from_source[:3, :3] = unit_m * scale * (Y_UP_TO_Z_UP if up_resolved == "y" else np.eye(3))
    mesh_world = mesh_source_frame.transformed(world_from_source)
    if label is not None:
        mesh_world = mesh_world.relabelled(label)
    _warn_if_not_metres(mesh_world, path)
    return mesh_world


def _warn_if_not_metres(mesh: SceneMesh, path: Path) -> None:
    extent = float(mesh.extents.max())
    if extent > SUSPICIOUS_EXTENT_M:
        likely = 0.001 if extent > 100 * SUSPICIOUS_EXTENT_M else 0.01
        unit = "millimetres" if likely == 0.001 else "centimetres"
        log.warning(
            "%s: the scene is %.1f m across, which suggests %s; pass scale=%g if so",
            path,
            extent,
            unit,
            likely,
        )


def _load_ply(path: Path) -> SceneMesh:
    import trimesh

    header = _read_ply_header(path)
    labels: tuple[str, ...] | None = None
    for line in header:
        if line.startswith(f"comment {_PLY_LABEL_COMMENT} "):
            try:
                labels = tuple(json.loads(line[len(f"comment {_PLY_LABEL_COMMENT} ") :]))
            except json.JSONDecodeError as exc:
                raise InputFileError(f"{path}: corrupt '{_PLY_LABEL_COMMENT}' header comment: {exc}") from exc
    declared = _ply_declared_counts(header)
    try:
        tm = trimesh.load(path, file_type="ply", process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise InputFileError(f"{path}: cannot read PLY ({type(exc).__name__}: {exc})") from exc
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise InputFileError(f"{path}: the PLY has no triangle faces (a point cloud is not a scene mesh)")
    if labels is not None and declared.get("face", len(tm.faces)) != len(tm.faces):
        # our own files hold triangles only; other PLYs may have polygons that trimesh splits
        raise InputFileError(f"{path}: header declares {declared['face']} faces but {len(tm.faces)} were read")
    raw = tm.metadata.get("_ply_raw", {})
    face_labels = np.zeros(len(tm.faces), np.int64)
    if labels is not None:
        try:
            face_labels = np.asarray(raw["face"]["data"]["label"], dtype=np.int64).reshape(-1)
        except (KeyError, ValueError, TypeError) as exc:
            raise InputFileError(f"{path}: header names labels but the faces have no 'label' property") from exc
    else:
        labels = (path.stem,)
    colors = None
    if tm.visual is not None and tm.visual.kind == "vertex":
        colors = np.asarray(tm.visual.vertex_colors)
    return SceneMesh(np.asarray(tm.vertices), np.asarray(tm.faces), face_labels, labels, colors, str(path))


def _ply_declared_counts(header: list[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for line in header:
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element":
            try:
                counts[parts[1]] = int(parts[2])
            except ValueError:
                pass
    return counts


def _load_scene_graph(path: Path) -> SceneMesh:
    """Flatten a trimesh scene (OBJ/glTF/GLB/DAE) with node transforms, one label per node."""
    import trimesh

    try:
        scene = trimesh.load(path, force="scene", process=False)
    except Exception as exc:  # trimesh/pycollada raise many types for corrupt files
        raise InputFileError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    parts: list[SceneMesh] = []
    for node in scene.graph.nodes_geometry:
        node_from_geom, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            log.debug("%s: skipping non-mesh node %s (%s)", path, node, type(geom).__name__)
            continue
        colors = None
        if geom.visual is not None and geom.visual.kind == "vertex":
            colors = np.asarray(geom.visual.vertex_colors)
        part = SceneMesh(
            np.asarray(geom.vertices),
            np.asarray(geom.faces),
            np.zeros(len(geom.faces), np.int64),
            (str(node),),
            colors,
            str(path),
        )
        parts.append(part.transformed(np.asarray(node_from_geom, dtype=np.float64)))
    if not parts:
        raise InputFileError(f"{path}: the file contains no triangle meshes")
    if len(parts) == 1:
        return parts[0]
    return concatenate(parts, source=str(path))


_COLLADA_UNIT = re.compile(rb"<unit\b[^>]*\bmeter\s*=\s*\"([^\"]+)\"")
_COLLADA_UP = re.compile(rb"<up_axis>\s*([XYZ])_UP\s*</up_axis>")


def _collada_asset(path: Path) -> tuple[float, str]:
    """(metres per unit, up axis 'z'|'y') from a COLLADA file's <asset> block."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    asset_end = head.find(b"</asset>")
    asset = head[: asset_end if asset_end >= 0 else len(head)]
    unit_m = 1.0
    m = _COLLADA_UNIT.search(asset)
    if m:
        try:
            unit_m = float(m.group(1))
        except ValueError as exc:
            raise InputFileError(f"{path}: bad COLLADA <unit meter={m.group(1)!r}>") from exc
        if not np.isfinite(unit_m) or unit_m <= 0:
            raise InputFileError(f"{path}: bad COLLADA <unit meter={unit_m}>")
    up = "y"  # COLLADA's default up axis is Y_UP
    m = _COLLADA_UP.search(asset)
    if m:
        axis = m.group(1).decode()
        if axis == "X":
            raise InputFileError(f"{path}: COLLADA X_UP files are not supported")
        up = axis.lower()
    return unit_m, up

