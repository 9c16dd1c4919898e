"""Scenes: a labelled mesh plus per-object metadata (bounding boxes, seats).

World frame z-up, metres, right-handed. A :class:`Scene` is saved as two files beside
each other: ``<name>.ply`` (the :class:`~lemo_phys.scene.mesh.SceneMesh`, labels inside
the PLY) and ``<name>.json`` (objects, seats, floor height, source attribution).

Seats (:class:`SeatRegion`) are horizontal rectangles, lying entirely on the seat
surface, that a person can sit on. For primitive rooms they are exact; for model and
scanned furniture they are estimated by :func:`estimate_seats`: the highest *large*
cluster of upward-facing faces between 0.2 m and 0.7 m above the floor (large = at least
0.05 m^2 and 30 % of the biggest cluster in that height range, which skips arm rests and
the hidden tops of seat bases), then the largest rectangles inside it (two for an
L-shaped sofa).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.scene.mesh import SceneMesh, load_scene_mesh
from lemo_phys.utils.atomic import write_json

if TYPE_CHECKING:
    from lemo_phys.scene.sdf import SceneSDF

log = logging.getLogger(__name__)

SCENE_FORMAT = "lemo-phys scene"
SCENE_FORMAT_VERSION = 1

#: Object categories a person can sit on.
SITTABLE_CATEGORIES = ("sofa", "chair", "stool", "bed")

# keyword (lower-case substring of the object/model name) -> category; first match wins
_CATEGORY_KEYWORDS: tuple[tuple[str, str], ...] = (
    ("nightstand", "cabinet"),
    ("portrait", "decor"),
    ("tablet", "other"),
    ("sofa", "sofa"),
    ("couch", "sofa"),
    ("armchair", "chair"),
    ("chair", "chair"),
    ("stool", "stool"),
    ("bed", "bed"),
    ("table", "table"),
    ("desk", "table"),
    ("floor", "floor"),
    ("carpet", "carpet"),
    ("wall", "wall"),
    ("cabinet", "cabinet"),
    ("shelf", "cabinet"),
    ("wardrobe", "cabinet"),
)

#: Seat search band above the floor (m) and clustering parameters.
SEAT_MIN_HEIGHT_M = 0.2
SEAT_MAX_HEIGHT_M = 0.7
SEAT_UP_COS = math.cos(math.radians(15.0))
SEAT_CLUSTER_GAP_M = 0.03
SEAT_MIN_AREA_M2 = 0.05
SEAT_MIN_AREA_FRACTION = 0.3
SEAT_CELL_M = 0.02
SEAT_PART_MIN_SIDE_M = 0.3


def category_of(name: str) -> str:
    """The furniture category of an object or model name ('other' when unknown)."""
    low = name.lower()
    for key, category in _CATEGORY_KEYWORDS:
        if key in low:
            return category
    return "other"


@dataclass
class SeatRegion:
    """A horizontal seat rectangle in the world frame.

    Attributes:
        height: z of the seat top, metres (world frame).
        center: (2,) xy centre of the rectangle, metres.
        size: (2,) side lengths along the rectangle's local x and y axes, metres.
        yaw: rotation of the rectangle's local x axis from world +x about +z, radians.
    """

    height: float
    center: np.ndarray
    size: np.ndarray
    yaw: float = 0.0

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(2)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(2)
        self.height = float(self.height)
        self.yaw = float(self.yaw)

    @property
    def area(self) -> float:
        """Rectangle area, m^2."""
        return float(self.size[0] * self.size[1])

    def corners(self) -> np.ndarray:
        """(4, 3) world corners (counter-clockwise seen from above) at the seat height."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        half = self.size / 2.0
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * half
        xy = local @ np.array([[c, s], [-s, c]]) + self.center
        return np.concatenate([xy, np.full((4, 1), self.height)], axis=1)

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: whether world points ``xy`` (N, 2) lie inside the rectangle shrunk by ``margin`` (m)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.center
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = xy @ np.array([[c, -s], [s, c]])
        return (np.abs(local) <= self.size / 2.0 - margin).all(axis=1)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "height": self.height,
            "center": self.center.tolist(),
            "size": self.size.tolist(),
            "yaw": self.yaw,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SeatRegion:
        """Inverse of :meth:`to_json`."""
        return cls(data["height"], data["center"], data["size"], data.get("yaw", 0.0))


@dataclass
class SceneObject:
    """Metadata of one labelled object of a scene.

    Attributes:
        label: the object's label in the scene mesh.
        category: 'sofa', 'chair', 'stool', 'bed', 'table', 'floor', 'wall', ... or 'other'.
        bbox_min, bbox_max: (3,) world axis-aligned bounds, metres.
        seat: the largest seat rectangle of a sittable object (None when not sittable or
            not found); it lies entirely on the seat surface.
        model: source model name (e.g. the AWS model or Poly Haven asset), '' if none.
        yaw: the object's heading about +z, radians (0 when unknown).
        seat_parts: all seat rectangles, largest first (``seat`` is the first); an L-shaped
            sofa has two.
        seat_area: area of the whole upward-facing seat surface, m^2 (0 without a seat).
    """

    label: str
    category: str
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    seat: SeatRegion | None = None
    model: str = ""
    yaw: float = 0.0
    seat_parts: list[SeatRegion] = field(default_factory=list)
    seat_area: float = 0.0

    def __post_init__(self) -> None:
        self.bbox_min = np.asarray(self.bbox_min, dtype=np.float64).reshape(3)
        self.bbox_max = np.asarray(self.bbox_max, dtype=np.float64).reshape(3)
        if self.seat is not None and not self.seat_parts:
            self.seat_parts = [self.seat]
        self.seat_area = float(self.seat_area)

    @property
    def sittable(self) -> bool:
        """True for sofas, chairs, stools and beds."""
        return self.category in SITTABLE_CATEGORIES

    @property
    def seat_height(self) -> float | None:
        """Seat top z (m) or None."""
        return None if self.seat is None else self.seat.height

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "label": self.label,
            "category": self.category,
            "model": self.model,
            "yaw": self.yaw,
            "bbox_min": self.bbox_min.tolist(),
            "bbox_max": self.bbox_max.tolist(),
            "sittable": self.sittable,
            "seat": None if self.seat is None else self.seat.to_json(),
            "seat_parts": [p.to_json() for p in self.seat_parts],
            "seat_area": self.seat_area,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SceneObject:
        """Inverse of :meth:`to_json`."""
        seat = data.get("seat")
        return cls(
            label=data["label"],
            category=data["category"],
            bbox_min=data["bbox_min"],
            bbox_max=data["bbox_max"],
            seat=None if seat is None else SeatRegion.from_json(seat),
            model=data.get("model", ""),
            yaw=data.get("yaw", 0.0),
            seat_parts=[SeatRegion.from_json(p) for p in data.get("seat_parts", [])],
            seat_area=data.get("seat_area", 0.0),
        )


@dataclass
class Scene:
    """A scene: labelled mesh, object metadata, floor height (m) and a name.

    Open one from a file with :func:`open_scene`. :meth:`sdf` builds its signed distance
    grid on demand (cached on disk by content and here per ``dim``); the convex
    decomposition for MuJoCo is :func:`lemo_phys.physics.scene.decompose_scene` of it.
    """

    mesh: SceneMesh
    objects: list[SceneObject]
    floor_z: float = 0.0
    name: str = "scene"
    source: dict[str, Any] = field(default_factory=dict)
    _sdf_by_dim: dict[int, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def sdf(self, dim: int = 128) -> SceneSDF:
        """The scene mesh's signed distance grid (:func:`lemo_phys.scene.sdf.cached_sdf`, ``dim^3`` nodes)."""
        if dim not in self._sdf_by_dim:
            from lemo_phys.scene.sdf import cached_sdf

            self._sdf_by_dim[dim] = cached_sdf(self.mesh, dim=dim)
        return self._sdf_by_dim[dim]

    def object(self, label: str) -> SceneObject:
        """The object with ``label``; :class:`OptionError` if absent."""
        for obj in self.objects:
            if obj.label == label:
                return obj
        raise OptionError(f"scene {self.name!r} has no object {label!r}; objects: {[o.label for o in self.objects]}")

    def sittable_objects(self) -> list[SceneObject]:
        """Objects with a seat rectangle."""
        return [o for o in self.objects if o.sittable and o.seat is not None]

    def save(self, ply_path: str | Path, extra: dict[str, Any] | None = None) -> tuple[Path, Path]:
        """Write ``<stem>.ply`` and ``<stem>.json`` atomically; returns both paths."""
        ply_path = Path(ply_path)
        if ply_path.suffix.lower() != ".ply":
            raise OptionError(f"{ply_path}: a scene is saved as .ply (+ .json)")
        json_path = ply_path.with_suffix(".json")
        self.mesh.save_ply(ply_path)
        data: dict[str, Any] = {
            "format": SCENE_FORMAT,
            "version": SCENE_FORMAT_VERSION,
            "name": self.name,
            "frame": "world: z up, metres, right-handed",
            "mesh": ply_path.name,
            "floor_z": self.floor_z,
            "labels": list(self.mesh.labels),
            "objects": [o.to_json() for o in self.objects],
            "source": self.source,
        }
        if extra:
            data.update(extra)
        write_json(json_path, data)
        return ply_path, json_path


def load_scene(ply_path: str | Path) -> Scene:
    """Read a scene written by :meth:`Scene.save` (``.ply`` + ``.json`` beside it)."""
    import json

    ply_path = Path(ply_path)
    json_path = ply_path.with_suffix(".json")
    if not json_path.is_file():
        raise InputFileError(f"{json_path}: scene metadata file is missing (expected beside {ply_path.name})")
    try:
        data = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(f"{json_path}: cannot read scene metadata ({exc})") from exc
    if data.get("format") != SCENE_FORMAT:
        raise InputFileError(f"{json_path}: not a {SCENE_FORMAT!r} file")
    mesh = load_scene_mesh(ply_path, up="z")
    if list(mesh.labels) != list(data.get("labels", mesh.labels)):
        raise InputFileError(f"{json_path}: labels differ from those stored in {ply_path.name}")
    try:
        objects = [SceneObject.from_json(o) for o in data["objects"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFileError(f"{json_path}: malformed object entry ({exc})") from exc
    return Scene(mesh, objects, float(data.get("floor_z", 0.0)), str(data.get("name", ply_path.stem)), data.get("source", {}))


#: A scene wider than this (m) along any axis is refused: it is almost surely in millimetres
#: (or centimetres), and metres are the unit of every stage.
MAX_SCENE_EXTENT_M = 100.0
#: Without a sidecar the floor is the plane z = 0 (the world-frame convention); a warning
#: is logged when the mesh's z range misses that plane by more than this (m).
FLOOR_MISS_WARN_M = 0.05


def _sidecar(mesh_path: Path) -> dict[str, Any] | None:
    """The lemo-phys scene sidecar ``<stem>.json`` beside ``mesh_path``; None when there is
    none (a JSON file of another format there is ignored with a warning)."""
    import json

    json_path = mesh_path.with_suffix(".json")
    if not json_path.is_file():
        return None
    try:
        data = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(f"{json_path}: cannot read scene metadata ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != SCENE_FORMAT:
        log.warning("%s: not a %r sidecar; ignored (floor z = 0)", json_path, SCENE_FORMAT)
        return None
    return data


def open_scene(path: str | Path, scale: float = 1.0) -> Scene:
    """Open a scene file; every stage (fit, physics, retarget, export, synth, CLI) reads scene paths here.

    * ``<name>.ply`` with its ``<name>.json`` sidecar (:meth:`Scene.save`): the whole scene
      -- labels, objects, seats and ``floor_z`` (:func:`load_scene`).
    * Any other mesh :func:`~lemo_phys.scene.mesh.load_scene_mesh` reads (PLY, OBJ, glTF,
      GLB, DAE): the mesh, no objects, and ``floor_z`` from a lemo-phys sidecar beside it
      when there is one (labels are not compared then), else ``floor_z = 0.0`` -- the
      world frame's floor, what every stage assumed before -- noted in the log (a warning
      when the mesh's z range misses z = 0 by more than :data:`FLOOR_MISS_WARN_M`). The
      floor is never estimated from the geometry, so a file gives the same floor to all.
      A ``.json`` there of another format is ignored with a warning.

    Args:
        path: the scene file.
        scale: factor applied to a mesh without a sidecar (e.g. 0.001 for millimetres);
            a lemo-phys scene is stored in metres and takes none.

    Raises:
        InputFileError: missing or unreadable file or sidecar, or a scene more than
            :data:`MAX_SCENE_EXTENT_M` across (likely millimetres: pass ``scale=0.001``
            or convert the file to metres). The check is not a rescale: a scene is never
            resized silently.
        OptionError: a ``scale`` other than 1 for a lemo-phys scene (stored in metres).
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: scene file not found")
    data = _sidecar(path)
    if data is not None and scale != 1.0:
        raise OptionError(f"{path}: a lemo-phys scene (with {path.with_suffix('.json').name}) is in metres; it takes no scale")
    if data is not None and path.suffix.lower() == ".ply":
        scene = load_scene(path)
    else:
        mesh = load_scene_mesh(path, scale=scale)
        if data is not None:
            try:
                objects = [SceneObject.from_json(o) for o in data.get("objects", [])]
            except (KeyError, TypeError, ValueError) as exc:
                raise InputFileError(f"{path.with_suffix('.json')}: malformed object entry ({exc})") from exc
            scene = Scene(mesh, objects, float(data.get("floor_z", 0.0)), str(data.get("name", path.stem)), data.get("source", {}))
        else:
            scene = Scene(mesh, [], 0.0, path.stem)
            z_lo, z_hi = float(mesh.bounds[0, 2]), float(mesh.bounds[1, 2])
            if z_lo > FLOOR_MISS_WARN_M or z_hi < -FLOOR_MISS_WARN_M:
                log.warning("%s: no scene sidecar; the floor is taken as z = 0, but the mesh spans z = %.2f .. %.2f m "
                            "(save it as a lemo-phys scene with its floor_z to set the floor)", path, z_lo, z_hi)
            else:
                log.info("%s: no scene sidecar (%s); the floor is taken as z = 0", path, path.with_suffix(".json").name)
    extent = float(scene.mesh.extents.max())
    if extent > MAX_SCENE_EXTENT_M:
        raise InputFileError(f"{path}: the scene is {extent:.0f} m across (more than {MAX_SCENE_EXTENT_M:.0f} m): it is likely in "
                         "millimetres; convert it to metres (or open it with scale=0.001)")
    return scene


# ---------------------------------------------------------------------- seat estimation
def estimate_seat(
    vertices: np.ndarray,
    faces: np.ndarray,
    floor_z: float = 0.0,
    yaw: float = 0.0,
) -> SeatRegion | None:
    """The largest seat rectangle of one object (see :func:`estimate_seats`), or None."""
    parts, _ = estimate_seats(vertices, faces, floor_z, yaw)
    return parts[0] if parts else None


def estimate_seats(
    vertices: np.ndarray,
    faces: np.ndarray,
    floor_z: float = 0.0,
    yaw: float = 0.0,
) -> tuple[list[SeatRegion], float]:
    """Estimate the seat rectangles of one object from its triangles (world frame).

    Upward-facing faces (normal within 15 deg of +z) whose centroid lies 0.2-0.7 m above
    ``floor_z`` are grouped into height clusters (gaps > 3 cm split clusters). The highest
    cluster with area >= 0.05 m^2 and >= 30 % of the largest cluster is the seat surface;
    its height is the area-weighted mean face height. The surface is rasterised on a 2 cm
    grid in the object's frame (rotated by ``yaw`` about +z; a cell counts when its four
    corners are on the surface, so rectangles are at most 2 cm smaller than the truth and
    never larger) and the largest rectangles lying entirely on it are taken greedily: the first always, further ones while both
    sides are >= 0.3 m (the two arms of an L-shaped sofa).

    Args:
        vertices: (V, 3) world positions, metres.
        faces: (F, 3) vertex indices of this object only.
        floor_z: floor height, metres.
        yaw: object heading about +z, radians (rectangle orientation).

    Returns:
        (rectangles largest first, seat surface area in m^2); ([], 0.0) when there is no
        large horizontal cluster in the band.
    """
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    ok = double_area > 1e-12
    nz = np.zeros(len(tri))
    nz[ok] = cross[ok, 2] / double_area[ok]
    height = tri[:, :, 2].mean(axis=1) - floor_z
    cand = ok & (nz >= SEAT_UP_COS) & (height >= SEAT_MIN_HEIGHT_M) & (height <= SEAT_MAX_HEIGHT_M)
    if not cand.any():
        return [], 0.0
    idx = np.flatnonzero(cand)
    order = idx[np.argsort(height[idx])]
    splits = np.flatnonzero(np.diff(height[order]) > SEAT_CLUSTER_GAP_M) + 1
    clusters = np.split(order, splits)
    areas = np.array([0.5 * double_area[c].sum() for c in clusters])
    large = (areas >= SEAT_MIN_AREA_M2) & (areas >= SEAT_MIN_AREA_FRACTION * areas.max())
    if not large.any():
        return [], 0.0
    best = clusters[int(np.flatnonzero(large)[-1])]
    seat_h = float(np.average(tri[best, :, 2].mean(axis=1), weights=double_area[best]))
    c, s = math.cos(yaw), math.sin(yaw)
    world_from_local = np.array([[c, -s], [s, c]])
    tri_local = tri[best, :, :2] @ world_from_local  # rows: local = R^T p
    mask, origin = _rasterise(tri_local, SEAT_CELL_M)
    parts: list[SeatRegion] = []
    while mask.any():
        i0, i1, j0, j1 = _largest_rectangle(mask)
        size = np.array([(i1 - i0) * SEAT_CELL_M, (j1 - j0) * SEAT_CELL_M])
        if parts and size.min() < SEAT_PART_MIN_SIDE_M:
            break
        centre_local = origin + np.array([(i0 + i1) / 2, (j0 + j1) / 2]) * SEAT_CELL_M
        parts.append(SeatRegion(seat_h, world_from_local @ centre_local, size, yaw))
        mask[i0:i1, j0:j1] = False
    return parts, float(0.5 * double_area[best].sum())


def _rasterise(tri2: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (nx, ny) cells, edges at ``origin + k * cell``, whose four corners all lie
    on the union of the 2-D triangles (T, 3, 2); returns (cells, origin)."""
    lo = tri2.reshape(-1, 2).min(axis=0)
    hi = tri2.reshape(-1, 2).max(axis=0)
    n = np.maximum(np.floor((hi - lo) / cell + 1e-9).astype(int), 1)
    corners = np.zeros(tuple(n + 1), dtype=bool)
    for t in tri2:
        a, b, c = t
        den = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(den) < 1e-15:
            continue
        i0, j0 = np.maximum(np.floor((t.min(axis=0) - lo) / cell).astype(int), 0)
        i1, j1 = np.minimum(np.ceil((t.max(axis=0) - lo) / cell).astype(int) + 1, n + 1)
        ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
        px = lo[0] + ii * cell
        py = lo[1] + jj * cell
        w0 = ((b[1] - c[1]) * (px - c[0]) + (c[0] - b[0]) * (py - c[1])) / den
        w1 = ((c[1] - a[1]) * (px - c[0]) + (a[0] - c[0]) * (py - c[1])) / den
        eps = 1e-9
        inside = (w0 >= -eps) & (w1 >= -eps) & (w0 + w1 <= 1 + eps)
        corners[ii[inside], jj[inside]] = True
    cells = corners[:-1, :-1] & corners[1:, :-1] & corners[:-1, 1:] & corners[1:, 1:]
    return cells, lo


def _largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(i0, i1, j0, j1), end-exclusive, of the largest all-True rectangle of ``mask``."""
    nx, ny = mask.shape
    heights = np.zeros(ny, dtype=int)
    best = (0, 0, 0, 0, 0)  # area, i0, i1, j0, j1
    for i in range(nx):
        heights = np.where(mask[i], heights + 1, 0)
        stack: list[int] = []  # columns with increasing heights
        for j in range(ny + 1):
            h = heights[j] if j < ny else 0
            while stack and heights[stack[-1]] >= h:
                top = stack.pop()
                width_start = stack[-1] + 1 if stack else 0
                area = heights[top] * (j - width_start)
                if area > best[0]:
                    best = (area, i - heights[top] + 1, i + 1, width_start, j)
            stack.append(j)
    return best[1], best[2], best[3], best[4]


def object_metadata(
    mesh: SceneMesh,
    floor_z: float = 0.0,
    yaws: dict[str, float] | None = None,
    models: dict[str, str] | None = None,
    categories: dict[str, str] | None = None,
) -> list[SceneObject]:
    """One :class:`SceneObject` per label of ``mesh`` with bounding box and estimated seat.

    ``yaws``/``models``/``categories`` map labels to known headings (rad), source model
    names and categories (default: :func:`category_of` of the model or label).
    """
    yaws = yaws or {}
    models = models or {}
    categories = categories or {}
    objects: list[SceneObject] = []
    for label_id, label in enumerate(mesh.labels):
        faces = mesh.faces[mesh.face_labels == label_id]
        if len(faces) == 0:
            continue
        pts = mesh.vertices[np.unique(faces)]
        model = models.get(label, "")
        category = categories.get(label) or category_of(model or label)
        yaw = float(yaws.get(label, 0.0))
        parts: list[SeatRegion] = []
        seat_area = 0.0
        if category in SITTABLE_CATEGORIES:
            parts, seat_area = estimate_seats(mesh.vertices, faces, floor_z=floor_z, yaw=yaw)
            if not parts:
                log.warning("%s: no seat surface found on sittable object %r", mesh.source, label)
        objects.append(
            SceneObject(
                label,
                category,
                pts.min(axis=0),
                pts.max(axis=0),
                parts[0] if parts else None,
                model,
                yaw,
                parts,
                seat_area,
            )
        )
    return objects
