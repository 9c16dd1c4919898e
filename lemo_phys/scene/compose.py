"""Composing scenes from the AWS RoboMaker small house and from Poly Haven pieces.

World frame z-up, metres.

AWS small house (MIT-0): ``worlds/small_house.world`` places model instances with
``<model name=...><include><uri>model://M</uri></include><pose>x y z roll pitch yaw</pose>``
(the standard ``<include><uri/><pose/><name/></include>`` form is read too). Each
``models/M/model.sdf`` gives, per link, a collision and a visual ``<mesh>`` with ``<uri>``,
optional ``<scale>`` and ``<pose>`` elements. Poses chain as
``world_from_model * model_from_link * link_from_geometry * diag(scale)``; SDF poses rotate
by roll about x, then pitch about y, then yaw about z (fixed axes, R = Rz Ry Rx). COLLADA
``<unit meter>`` (0.01 for most of these files, 1.0 or 0.001 for a few) is applied by
:func:`~lemo_phys.scene.mesh.load_scene_mesh`.

We use the **collision** meshes by default: they are low-poly (12-1000 faces; the whole
house is ~6k faces against ~150k for the visual meshes), each part is a closed,
outward-oriented solid (so the SDF sign is well defined), they are what Gazebo
simulated, and they follow the visual surfaces within ~1 cm. ``mesh_kind="visual"``
gives the detailed meshes.

Poly Haven (CC0): glTF pieces, Y-up metres; each is turned z-up, its lowest point put on
the floor, its footprint centre moved to the placement (x, y) and rotated by the yaw.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.scene.mesh import SceneMesh, concatenate, load_scene_mesh
from lemo_phys.scene.primitives import floor_slab
from lemo_phys.scene.scene import Scene, object_metadata

log = logging.getLogger(__name__)

MeshKind = Literal["collision", "visual"]

#: Named regions of the small house, (xmin, ymin, xmax, ymax) in world metres.
AWS_ROOMS: dict[str, tuple[float, float, float, float]] = {
    # open living area west of the kitchen: L-sofa, coffee table, TV, carpets,
    # and the balcony corner with two chairs and a side table
    "living_room": (-2.45, -5.6, 4.75, 5.6),
    # the part of it used for the demo scene: sofa, coffee table, two chairs
    "living_room_west": (-2.3, -3.4, 2.7, 4.6),
    "bedroom": (-9.5, -1.45, -2.45, 3.3),
    "kitchen": (4.75, -5.6, 9.5, 3.3),
    "southwest_room": (-9.5, -5.7, -2.45, -1.45),
}

AWS_ATTRIBUTION = (
    "AWS RoboMaker Small House World, Copyright 2019 Amazon.com, Inc. or its affiliates; "
    "MIT-0 licence (no attribution required); https://github.com/aws-robotics/aws-robomaker-small-house-world"
)
POLYHAVEN_ATTRIBUTION = "Poly Haven (https://polyhaven.com), CC0 1.0 public domain"


# ---------------------------------------------------------------------- SDF/world parsing
def pose_matrix(pose: Sequence[float]) -> np.ndarray:
    """4x4 parent_from_child of an SDF pose (x y z roll pitch yaw; m, rad)."""
    values = np.asarray(pose, dtype=np.float64)
    if values.shape != (6,) or not np.isfinite(values).all():
        raise InputFileError(f"an SDF pose needs 6 finite numbers, got {pose}")
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("xyz", values[3:]).as_matrix()
    out[:3, 3] = values[:3]
    return out


def _parse_xml(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputFileError(f"{path}: cannot parse XML ({exc})") from exc


def _numbers(elem: ET.Element | None, n: int, where: str, default: Sequence[float]) -> np.ndarray:
    if elem is None or elem.text is None or not elem.text.strip():
        return np.asarray(default, dtype=np.float64)
    try:
        values = np.array([float(x) for x in elem.text.split()])
    except ValueError as exc:
        raise InputFileError(f"{where}: <{elem.tag}> must hold {n} numbers, got {elem.text.strip()!r}") from exc
    if values.shape != (n,):
        raise InputFileError(f"{where}: <{elem.tag}> must hold {n} numbers, got {elem.text.strip()!r}")
    return values


def _pose(elem: ET.Element | None, where: str) -> np.ndarray:
    """4x4 of an optional SDF <pose> (identity when absent) relative to its parent element."""
    if elem is not None:
        frame = elem.get("relative_to") or elem.get("frame")
        if frame:
            raise InputFileError(f"{where}: <pose> relative to frame {frame!r} is not supported (only the parent frame)")
    return pose_matrix(_numbers(elem, 6, where, [0.0] * 6))


@dataclass
class ModelMesh:
    """One geometry of an SDF model and its model_from_mesh transform (4x4, scale included).

    ``path`` is the mesh file for ``<mesh>`` geometries; ``primitive`` the triangulated
    ``<box>``/``<sphere>``/``<cylinder>`` (metres, geometry frame) otherwise.
    """

    model_from_mesh: np.ndarray
    path: Path | None = None
    primitive: SceneMesh | None = None

    def load(self) -> SceneMesh:
        """The geometry in its own frame (metres; COLLADA units applied)."""
        if self.primitive is not None:
            return self.primitive
        assert self.path is not None
        return load_scene_mesh(self.path, up="auto")


@dataclass
class WorldInstance:
    """A model instance of a world file: instance name, model name and world_from_model."""

    name: str
    model: str
    world_from_model: np.ndarray

    @property
    def yaw(self) -> float:
        """Heading about +z, radians."""
        r = self.world_from_model[:3, :3]
        return math.atan2(r[1, 0], r[0, 0])


def _resolve_uri(uri: str, models_dir: Path, where: str) -> Path:
    if uri.startswith("model://"):
        path = models_dir / uri[len("model://") :]
    elif uri.startswith("file://"):
        path = Path(uri[len("file://") :])
    else:
        path = Path(where).parent / uri
    if not path.is_file():
        raise InputFileError(f"{where}: mesh {uri!r} not found (looked for {path})")
    return path


def _top_element(path: Path, tag: str, what: str) -> ET.Element:
    """The ``<tag>`` element under the root of the XML file ``path`` (InputFileError if absent)."""
    if not path.is_file():
        raise InputFileError(f"{path}: no such {what}")
    element = _parse_xml(path).find(tag)
    if element is None:
        raise InputFileError(f"{path}: no <{tag}> element")
    return element


def parse_model_sdf(model_sdf: Path, models_dir: Path, kind: MeshKind = "collision") -> list[ModelMesh]:
    """The ``kind`` meshes of a Gazebo ``model.sdf`` with their scales and poses."""
    model = _top_element(model_sdf, "model", "model.sdf")
    where = str(model_sdf)
    model_pose = _pose(model.find("pose"), where)
    out: list[ModelMesh] = []
    for link in model.findall("link"):
        link_pose = _pose(link.find("pose"), where)
        for geom in link.findall(kind):
            geom_pose = _pose(geom.find("pose"), where)
            model_from_geom = model_pose @ link_pose @ geom_pose
            mesh = geom.find("geometry/mesh")
            if mesh is not None:
                uri = mesh.findtext("uri")
                if not uri:
                    raise InputFileError(f"{model_sdf}: <{kind}> mesh has no <uri>")
                scale = _numbers(mesh.find("scale"), 3, where, [1.0, 1.0, 1.0])
                path = _resolve_uri(uri.strip(), models_dir, where)
                out.append(ModelMesh(model_from_geom @ np.diag([*scale, 1.0]), path=path))
                continue
            primitive = _sdf_primitive(geom.find("geometry"), f"{where} <{kind} name={geom.get('name')!r}>")
            if primitive is None:
                log.debug("%s: %s without a supported geometry skipped", model_sdf, kind)
                continue
            out.append(ModelMesh(model_from_geom, primitive=primitive))
    if not out:
        raise InputFileError(f"{model_sdf}: model has no <{kind}> mesh")
    return out


def _sdf_primitive(geometry: ET.Element | None, where: str) -> SceneMesh | None:
    """Triangulate an SDF <box>/<sphere>/<cylinder> (centred on the geometry origin)."""
    import manifold3d

    from lemo_phys.scene.primitives import CIRCULAR_SEGMENTS, solid_to_mesh

    if geometry is None:
        return None
    if (box := geometry.find("box")) is not None:
        size = _numbers(box.find("size"), 3, where, [1.0, 1.0, 1.0])
        solid = manifold3d.Manifold.cube(tuple(size), True)
    elif (sphere := geometry.find("sphere")) is not None:
        radius = float(_numbers(sphere.find("radius"), 1, where, [0.5])[0])
        solid = manifold3d.Manifold.sphere(radius, 2 * CIRCULAR_SEGMENTS)
    elif (cyl := geometry.find("cylinder")) is not None:
        radius = float(_numbers(cyl.find("radius"), 1, where, [0.5])[0])
        length = float(_numbers(cyl.find("length"), 1, where, [1.0])[0])
        solid = manifold3d.Manifold.cylinder(length, radius, radius, CIRCULAR_SEGMENTS, True)
    else:
        return None
    if solid.is_empty():
        raise InputFileError(f"{where}: degenerate primitive geometry")
    return solid_to_mesh(solid, "primitive")


def parse_world(world_file: Path) -> list[WorldInstance]:
    """Model instances of a Gazebo world: ``<model><include>`` and plain ``<include>`` forms."""
    world = _top_element(world_file, "world", "world file")
    where = str(world_file)
    out: list[WorldInstance] = []
    for elem in world:
        if elem.tag == "model":
            inc = elem.find("include")
            if inc is None:
                continue
            uri = inc.findtext("uri")
            outer = _pose(elem.find("pose"), where)
            inner = _pose(inc.find("pose"), where)
            name = elem.get("name") or inc.findtext("name") or ""
            pose = outer @ inner
        elif elem.tag == "include":
            uri = elem.findtext("uri")
            pose = _pose(elem.find("pose"), where)
            name = elem.findtext("name") or ""
        else:
            continue
        if not uri or not uri.strip().startswith("model://"):
            raise InputFileError(f"{world_file}: include {name!r} needs a model:// <uri>")
        model = uri.strip()[len("model://") :].strip("/")
        out.append(WorldInstance(name or model, model, pose))
    if not out:
        raise InputFileError(f"{world_file}: the world includes no models")
    return out


# ---------------------------------------------------------------------- AWS small house
def _short_model_name(model: str) -> str:
    prefix = "aws_robomaker_residential_"
    return model[len(prefix) :] if model.startswith(prefix) else model


def _region_box(rooms: None | str | Sequence[str] | Sequence[float]) -> tuple[np.ndarray, np.ndarray] | None:
    if rooms is None:
        return None
    if isinstance(rooms, str):
        rooms = [rooms]
    rooms = list(rooms)
    if all(isinstance(r, str) for r in rooms):
        unknown = [r for r in rooms if r not in AWS_ROOMS]
        if unknown:
            raise OptionError(f"unknown small-house room(s) {unknown}; known: {sorted(AWS_ROOMS)}")
        rects = np.array([AWS_ROOMS[r] for r in rooms])
        rect = np.array([rects[:, 0].min(), rects[:, 1].min(), rects[:, 2].max(), rects[:, 3].max()])
    else:
        try:
            rect = np.asarray(rooms, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise OptionError(f"rooms must be None, room name(s) or (xmin, ymin, xmax, ymax), got {rooms}") from exc
        if rect.shape != (4,) or not (rect[2] > rect[0] and rect[3] > rect[1]):
            raise OptionError(f"rooms box must be (xmin, ymin, xmax, ymax) with min < max, got {rooms}")
    return np.array([rect[0], rect[1], -np.inf]), np.array([rect[2], rect[3], np.inf])


def load_aws_small_house(
    root: str | Path,
    rooms: None | str | Sequence[str] | Sequence[float] = None,
    mesh_kind: MeshKind = "collision",
    exclude: Sequence[str] = (),
    floor_thickness: float | None = None,
) -> Scene:
    """Compose the AWS RoboMaker small house (optionally cropped to a region).

    Args:
        root: the ``aws_small_house`` folder (``models/``, ``worlds/small_house.world``).
        rooms: None for the whole house; a name or names from :data:`AWS_ROOMS` (their
            bounding rectangle is used); or (xmin, ymin, xmax, ymax) in world metres.
            Geometry is clipped to the rectangle (objects crossing it are cut).
        mesh_kind: 'collision' (default; see module docstring) or 'visual'.
        exclude: instance or model names (short names like 'Chandelier_01' work) to leave out.
        floor_thickness: if given (m), each floor object is replaced by a closed slab of
            this thickness under the same footprint and top height. The house floor is
            only 4 cm thick: thinner than an SDF voxel at dim <= 128, and a foot pushed
            more than 4 cm down would come out on the "outside" below it.

    Returns:
        Scene with one label per instance (the world's model name, e.g.
        'SofaC_01_001'), seats estimated for sofas, chairs, stools and beds.
    """
    root = Path(root)
    world_file = root / "worlds" / "small_house.world"
    models_dir = root / "models"
    instances = parse_world(world_file)
    excluded = set(exclude)
    box = _region_box(rooms)
    parts: list[SceneMesh] = []
    models: dict[str, str] = {}
    yaws: dict[str, float] = {}
    cache: dict[str, list[tuple[SceneMesh, np.ndarray]]] = {}
    for inst in instances:
        short = _short_model_name(inst.model)
        if inst.name in excluded or short in excluded or inst.model in excluded:
            continue
        if inst.model not in cache:
            specs = parse_model_sdf(models_dir / inst.model / "model.sdf", models_dir, mesh_kind)
            cache[inst.model] = [(spec.load(), spec.model_from_mesh) for spec in specs]
        for mesh_model_units, model_from_mesh in cache[inst.model]:
            part = mesh_model_units.transformed(inst.world_from_model @ model_from_mesh).relabelled(inst.name)
            parts.append(part)
        models[inst.name] = short
        yaws[inst.name] = inst.yaw
    if not parts:
        raise OptionError(f"{world_file}: nothing left after excluding {sorted(excluded)}")
    mesh = concatenate(parts, source=str(world_file))
    if box is not None:
        from lemo_phys.scene.clip import crop_mesh

        mesh = crop_mesh(mesh, np.asarray(box[0], float), np.asarray(box[1], float))
    if floor_thickness is not None:
        mesh = _thicken_floors(mesh, models, floor_thickness)
    floor_z = _floor_height(mesh, models)
    objects = object_metadata(mesh, floor_z=floor_z, yaws=yaws, models=models)
    name = "aws_small_house" if rooms is None else f"aws_small_house:{rooms if isinstance(rooms, str) else 'region'}"
    source = {
        "dataset": "aws_small_house",
        "attribution": AWS_ATTRIBUTION,
        "licence": "MIT-0",
        "mesh_kind": mesh_kind,
        "floor_thickness_m": floor_thickness,
        "region_xy": None if box is None else [box[0][0], box[0][1], box[1][0], box[1][1]],
        "models": sorted({models[x] for x in mesh.labels}),
    }
    log.info("small house%s: %d objects, %d faces", "" if box is None else f" {rooms}", len(mesh.labels), mesh.n_faces)
    return Scene(mesh, objects, floor_z, name, source)


def _thicken_floors(mesh: SceneMesh, models: dict[str, str], thickness: float) -> SceneMesh:
    """Replace every floor object by a closed slab of ``thickness`` (m) under its footprint."""
    from lemo_phys.scene.scene import category_of

    if not np.isfinite(thickness) or thickness <= 0:
        raise OptionError(f"floor_thickness must be a positive length in metres, got {thickness}")
    parts = []
    for label in mesh.labels:
        part = mesh.select([label])
        if category_of(models.get(label, label)) == "floor":
            b = part.bounds
            part = floor_slab(b[0, :2], b[1, :2], thickness, float(b[1, 2])).relabelled(label)
        parts.append(part)
    return concatenate(parts, source=mesh.source)


def _floor_height(mesh: SceneMesh, models: dict[str, str]) -> float:
    """Top z of the floor objects (0 if none is labelled as a floor)."""
    from lemo_phys.scene.scene import category_of

    tops = []
    for label_id, label in enumerate(mesh.labels):
        if category_of(models.get(label, label)) == "floor":
            faces = mesh.faces[mesh.face_labels == label_id]
            tops.append(float(mesh.vertices[np.unique(faces), 2].max()))
    return max(tops) if tops else 0.0


# ---------------------------------------------------------------------- Poly Haven
def _polyhaven_file(root: Path, name: str) -> Path:
    for candidate in (f"{name}_1k.gltf", f"{name}.gltf", f"{name}_1k.glb", f"{name}.glb"):
        path = root / candidate
        if path.is_file():
            return path
    raise InputFileError(f"{root}: no glTF for Poly Haven asset {name!r} (looked for {name}_1k.gltf, {name}.gltf, .glb)")


def load_polyhaven(
    root: str | Path,
    names: Sequence[str],
    placements: Sequence[Sequence[float]],
    floor_margin: float = 1.0,
    floor_z: float = 0.0,
    name: str = "polyhaven_room",
) -> Scene:
    """Place Poly Haven pieces on a floor slab.

    Args:
        root: folder with ``<name>_1k.gltf`` files (Y-up, metres).
        names: asset names, e.g. ('sofa_03', 'wooden_table_02', 'painted_wooden_stool').
        placements: per asset (x, y) or (x, y, yaw): footprint centre in world metres and
            heading in radians (rotation about +z of the asset's own frame).
        floor_margin: the floor slab extends this far (m) beyond the pieces.
        floor_z: floor top height, metres.
        name: scene name.

    Returns:
        Scene labelled by asset name (repeats get '_1', '_2', ...) plus 'floor'.
    """
    root = Path(root)
    if len(names) != len(placements):
        raise OptionError(f"load_polyhaven: {len(names)} names but {len(placements)} placements")
    if not names:
        raise OptionError("load_polyhaven: no assets given")
    parts: list[SceneMesh] = []
    yaws: dict[str, float] = {}
    models: dict[str, str] = {}
    seen: dict[str, int] = {}
    for asset, place in zip(names, placements):
        values = np.asarray(place, dtype=np.float64)
        if values.shape not in ((2,), (3,)) or not np.isfinite(values).all():
            raise OptionError(f"load_polyhaven: placement of {asset!r} must be (x, y) or (x, y, yaw), got {place}")
        x, y = values[:2]
        yaw = float(values[2]) if len(values) == 3 else 0.0
        count = seen.get(asset, 0)
        seen[asset] = count + 1
        label = asset if count == 0 else f"{asset}_{count}"
        piece = load_scene_mesh(_polyhaven_file(root, asset), up="auto", label=label)
        b = piece.bounds
        centre_from_asset = np.eye(4)
        centre_from_asset[:3, 3] = [-(b[0, 0] + b[1, 0]) / 2, -(b[0, 1] + b[1, 1]) / 2, -b[0, 2]]
        c, s = math.cos(yaw), math.sin(yaw)
        world_from_centre = np.eye(4)
        world_from_centre[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        world_from_centre[:3, 3] = [x, y, floor_z]
        parts.append(piece.transformed(world_from_centre @ centre_from_asset))
        yaws[label] = yaw
        models[label] = asset
    furniture = concatenate(parts, source=str(root))
    fb = furniture.bounds
    floor = floor_slab(fb[0, :2] - floor_margin, fb[1, :2] + floor_margin, 0.1, floor_z)
    mesh = concatenate([floor, furniture], source=str(root))
    objects = object_metadata(mesh, floor_z=floor_z, yaws=yaws, models=models)
    source = {
        "dataset": "polyhaven",
        "attribution": POLYHAVEN_ATTRIBUTION,
        "licence": "CC0-1.0",
        "models": sorted(set(names)),
    }
    return Scene(mesh, objects, floor_z, name, source)
