"""Seeded primitive rooms built from watertight manifold3d solids.

World frame z-up, metres. The room's inner floor area is centred on the origin:
x in [-sx/2, sx/2], y in [-sy/2, sy/2]; the floor slab's top is at z = 0 and it extends
under the walls. Every furniture piece is a union of boxes/cylinders (one closed
manifold per object) in its local frame -- origin at the footprint centre on the floor,
local +y pointing to its front (the way a seated person faces) -- then rotated by a yaw
that is a multiple of 90 deg and placed without overlapping other pieces.

``make_room`` is deterministic for a given seed, so tests never need external data.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lemo_phys.errors import OptionError
from lemo_phys.scene.mesh import SceneMesh, concatenate
from lemo_phys.scene.scene import Scene, SceneObject, SeatRegion

log = logging.getLogger(__name__)

FURNITURE_KINDS = ("sofa", "chair", "stool", "table", "bed")
CIRCULAR_SEGMENTS = 24
MAX_PLACEMENT_TRIES = 500


@dataclass
class Piece:
    """One furniture piece in its local frame (see module docstring).

    Attributes:
        kind: one of :data:`FURNITURE_KINDS`.
        solid: the manifold3d.Manifold of the piece (metres, local frame).
        footprint: (2,) local x/y size of the footprint, metres.
        seat_height: seat top z (m) for sittable pieces, else None.
        seat_center: (2,) local xy centre of the seat rectangle (m), or None.
        seat_size: (2,) local seat rectangle size (m), or None.
        seat_area: seat surface area (m^2); None means the seat rectangle's area.
    """

    kind: str
    solid: object
    footprint: np.ndarray
    seat_height: float | None = None
    seat_center: np.ndarray | None = None
    seat_size: np.ndarray | None = None
    seat_area: float | None = None


# ---------------------------------------------------------------------- solids
def _box(lo: Sequence[float], hi: Sequence[float]):
    """An axis-aligned box solid from corner ``lo`` to ``hi`` (metres)."""
    import manifold3d

    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    if (hi_a <= lo_a).any():
        raise ValueError(f"box corners must satisfy lo < hi, got {lo_a} .. {hi_a}")
    return manifold3d.Manifold.cube(tuple(hi_a - lo_a)).translate(tuple(lo_a))


def _cylinder(center_xy: Sequence[float], z0: float, z1: float, radius: float):
    """A vertical cylinder solid (metres)."""
    import manifold3d

    return manifold3d.Manifold.cylinder(z1 - z0, radius, radius, CIRCULAR_SEGMENTS).translate(
        (float(center_xy[0]), float(center_xy[1]), z0)
    )


def _union(solids: Sequence[object]):
    import manifold3d

    return manifold3d.Manifold.batch_boolean(list(solids), manifold3d.OpType.Add)


def solid_to_mesh(solid, label: str, world_from_local: np.ndarray | None = None) -> SceneMesh:
    """Triangulate a manifold3d solid into a one-label SceneMesh (optionally transformed)."""
    out = solid.to_mesh64()
    verts = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(out.tri_verts, dtype=np.int64).reshape(-1, 3)
    mesh = SceneMesh(verts, faces, np.zeros(len(faces), np.int64), (label,), source=f"primitive:{label}")
    return mesh if world_from_local is None else mesh.transformed(world_from_local)


# ---------------------------------------------------------------------- furniture
def make_sofa(rng: np.random.Generator) -> Piece:
    """Sofa: seat block, back rest and two arm rests."""
    width = rng.uniform(1.6, 2.2)
    depth = rng.uniform(0.80, 0.95)
    seat_h = rng.uniform(0.40, 0.48)
    back_h = rng.uniform(0.75, 0.90)
    arm_h = rng.uniform(0.55, 0.65)
    arm_w, back_t = 0.15, 0.18
    x0, x1, y0, y1 = -width / 2, width / 2, -depth / 2, depth / 2
    seat = _box((x0 + arm_w, y0 + back_t, 0.0), (x1 - arm_w, y1, seat_h))
    back = _box((x0, y0, 0.0), (x1, y0 + back_t, back_h))
    arm_l = _box((x0, y0, 0.0), (x0 + arm_w, y1, arm_h))
    arm_r = _box((x1 - arm_w, y0, 0.0), (x1, y1, arm_h))
    seat_size = np.array([width - 2 * arm_w, depth - back_t])
    seat_center = np.array([0.0, y0 + back_t + seat_size[1] / 2])
    return Piece("sofa", _union([seat, back, arm_l, arm_r]), np.array([width, depth]), seat_h, seat_center, seat_size)


def make_chair(rng: np.random.Generator) -> Piece:
    """Chair: seat slab, four legs and a back panel."""
    w = rng.uniform(0.42, 0.50)
    d = rng.uniform(0.42, 0.50)
    seat_h = rng.uniform(0.43, 0.48)
    back_above = rng.uniform(0.35, 0.45)
    seat_t, leg, back_t = 0.04, 0.04, 0.04
    x0, x1, y0, y1 = -w / 2, w / 2, -d / 2, d / 2
    parts = [_box((x0, y0, seat_h - seat_t), (x1, y1, seat_h))]
    for lx in (x0, x1 - leg):
        for ly in (y0, y1 - leg):
            parts.append(_box((lx, ly, 0.0), (lx + leg, ly + leg, seat_h - seat_t + 1e-3)))
    parts.append(_box((x0, y0, seat_h - 1e-3), (x1, y0 + back_t, seat_h + back_above)))
    seat_size = np.array([w, d - back_t])
    seat_center = np.array([0.0, y0 + back_t + seat_size[1] / 2])
    return Piece("chair", _union(parts), np.array([w, d]), seat_h, seat_center, seat_size)


def make_stool(rng: np.random.Generator) -> Piece:
    """Stool: round seat on four round legs. The seat rectangle is the disc's inscribed square."""
    radius = rng.uniform(0.16, 0.20)
    seat_h = rng.uniform(0.45, 0.65)
    seat_t, leg_r = 0.04, 0.02
    parts = [_cylinder((0.0, 0.0), seat_h - seat_t, seat_h, radius)]
    off = (radius - leg_r) / math.sqrt(2.0) * 0.9
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_cylinder((sx * off, sy * off), 0.0, seat_h - seat_t + 1e-3, leg_r))
    footprint = np.array([2 * radius, 2 * radius])
    square = np.full(2, math.sqrt(2.0) * radius)
    return Piece("stool", _union(parts), footprint, seat_h, np.zeros(2), square, math.pi * radius**2)


def make_table(rng: np.random.Generator) -> Piece:
    """Table: top slab on four legs."""
    w = rng.uniform(0.9, 1.4)
    d = rng.uniform(0.6, 0.8)
    h = rng.uniform(0.72, 0.76)
    top_t, leg, inset = 0.04, 0.05, 0.04
    x0, x1, y0, y1 = -w / 2, w / 2, -d / 2, d / 2
    parts = [_box((x0, y0, h - top_t), (x1, y1, h))]
    for lx in (x0 + inset, x1 - inset - leg):
        for ly in (y0 + inset, y1 - inset - leg):
            parts.append(_box((lx, ly, 0.0), (lx + leg, ly + leg, h - top_t + 1e-3)))
    return Piece("table", _union(parts), np.array([w, d]))


def make_bed(rng: np.random.Generator) -> Piece:
    """Bed: frame, mattress and a head board at local -y."""
    w = rng.uniform(1.4, 1.8)
    length = rng.uniform(1.95, 2.10)
    frame_h = rng.uniform(0.25, 0.32)
    mattress_top = rng.uniform(0.50, 0.60)
    head_h, head_t = 1.0, 0.08
    x0, x1, y0, y1 = -w / 2, w / 2, -length / 2, length / 2
    frame = _box((x0, y0, 0.0), (x1, y1, frame_h))
    mattress = _box((x0 + 0.02, y0 + head_t, frame_h - 1e-3), (x1 - 0.02, y1 - 0.02, mattress_top))
    head = _box((x0, y0, 0.0), (x1, y0 + head_t, head_h))
    seat_size = np.array([w - 0.04, length - head_t - 0.02])
    seat_center = np.array([0.0, y0 + head_t + seat_size[1] / 2])
    return Piece("bed", _union([frame, mattress, head]), np.array([w, length]), mattress_top, seat_center, seat_size)


_MAKERS = {"sofa": make_sofa, "chair": make_chair, "stool": make_stool, "table": make_table, "bed": make_bed}


def make_piece(kind: str, rng: np.random.Generator) -> Piece:
    """One random piece of furniture of ``kind`` (see :data:`FURNITURE_KINDS`)."""
    if kind not in _MAKERS:
        raise OptionError(f"unknown furniture kind {kind!r}; choose from {', '.join(FURNITURE_KINDS)}")
    return _MAKERS[kind](rng)


# ---------------------------------------------------------------------- room
def floor_slab(
    xy_min: Sequence[float], xy_max: Sequence[float], thickness: float = 0.1, floor_z: float = 0.0
) -> SceneMesh:
    """A closed floor slab covering [xy_min, xy_max] with its top at ``floor_z`` (metres)."""
    lo = (float(xy_min[0]), float(xy_min[1]), floor_z - thickness)
    hi = (float(xy_max[0]), float(xy_max[1]), floor_z)
    return solid_to_mesh(_box(lo, hi), "floor")


def _walls(size: tuple[float, float], height: float, thickness: float) -> list[SceneMesh]:
    hx, hy, t = size[0] / 2, size[1] / 2, thickness
    boxes = {
        "wall_south": ((-hx - t, -hy - t, 0.0), (hx + t, -hy, height)),
        "wall_north": ((-hx - t, hy, 0.0), (hx + t, hy + t, height)),
        "wall_west": ((-hx - t, -hy, 0.0), (-hx, hy, height)),
        "wall_east": ((hx, -hy, 0.0), (hx + t, hy, height)),
    }
    return [solid_to_mesh(_box(lo, hi), name) for name, (lo, hi) in boxes.items()]


def _yaw_transform(yaw: float, xy: np.ndarray, floor_z: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    world_from_local = np.eye(4)
    world_from_local[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    world_from_local[:3, 3] = [xy[0], xy[1], floor_z]
    return world_from_local


def _place(
    rng: np.random.Generator,
    footprint: np.ndarray,
    inner_min: np.ndarray,
    inner_max: np.ndarray,
    taken: list[tuple[np.ndarray, np.ndarray]],
    clearance: float,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Random (yaw, centre, aabb_min, aabb_max) not overlapping ``taken`` (+ clearance)."""
    for _ in range(MAX_PLACEMENT_TRIES):
        quarter = int(rng.integers(0, 4))
        yaw = quarter * math.pi / 2
        ext = footprint if quarter % 2 == 0 else footprint[::-1]
        lo_c = inner_min + ext / 2 + clearance / 2
        hi_c = inner_max - ext / 2 - clearance / 2
        if (hi_c < lo_c).any():
            continue
        center = rng.uniform(lo_c, hi_c)
        bmin, bmax = center - ext / 2, center + ext / 2
        if all((bmin >= omax + clearance).any() or (bmax <= omin - clearance).any() for omin, omax in taken):
            return yaw, center, bmin, bmax
    raise OptionError(
        f"could not place a {footprint.round(2).tolist()} m piece without overlap after "
        f"{MAX_PLACEMENT_TRIES} tries; use a bigger room, less furniture or a smaller clearance"
    )


def make_room(
    seed: int,
    size: tuple[float, float] = (5.0, 4.0),
    furniture: Sequence[str] = ("sofa", "table", "chair"),
    wall_height: float = 2.5,
    wall_thickness: float = 0.1,
    floor_thickness: float = 0.1,
    clearance: float = 0.3,
    walls: bool = True,
    name: str | None = None,
) -> Scene:
    """A random furnished room (deterministic for ``seed``).

    Args:
        seed: random seed (furniture dimensions, yaws and positions).
        size: inner floor size (x, y) in metres, centred on the origin.
        furniture: kinds to place, in order (repeats allowed), from :data:`FURNITURE_KINDS`.
        wall_height, wall_thickness, floor_thickness: metres.
        clearance: minimum free gap between pieces, metres (half of it to the walls).
        walls: build the four walls.
        name: scene name (default ``room_<seed>``).

    Returns:
        A :class:`Scene`; labels 'floor', 'wall_*', and '<kind>_<i>' per piece. Sittable
        pieces carry their exact seat rectangle and height.
    """
    size_a = np.asarray(size, dtype=np.float64)
    if size_a.shape != (2,) or (size_a <= 0.5).any():
        raise OptionError(f"room size must be two lengths > 0.5 m, got {size}")
    rng = np.random.default_rng(seed)
    inner_min, inner_max = -size_a / 2, size_a / 2
    rim = wall_thickness if walls else 0.0
    meshes = [floor_slab(inner_min - rim, inner_max + rim, floor_thickness)]
    objects = [
        SceneObject(
            "floor",
            "floor",
            [*(inner_min - rim), -floor_thickness],
            [*(inner_max + rim), 0.0],
        )
    ]
    if walls:
        for wall in _walls((float(size_a[0]), float(size_a[1])), wall_height, wall_thickness):
            b = wall.bounds
            meshes.append(wall)
            objects.append(SceneObject(wall.labels[0], "wall", b[0], b[1]))
    taken: list[tuple[np.ndarray, np.ndarray]] = []
    counts: dict[str, int] = {}
    for kind in furniture:
        piece = make_piece(kind, rng)
        label = f"{kind}_{counts.get(kind, 0)}"
        counts[kind] = counts.get(kind, 0) + 1
        yaw, center, bmin, bmax = _place(rng, piece.footprint, inner_min, inner_max, taken, clearance)
        taken.append((bmin, bmax))
        world_from_local = _yaw_transform(yaw, center, 0.0)
        mesh = solid_to_mesh(piece.solid, label, world_from_local)
        meshes.append(mesh)
        seat = None
        seat_area = 0.0
        if piece.seat_height is not None:
            seat_xy = world_from_local[:2, :2] @ piece.seat_center + center
            seat = SeatRegion(piece.seat_height, seat_xy, piece.seat_size, yaw)
            seat_area = piece.seat_area if piece.seat_area is not None else seat.area
        b = mesh.bounds
        objects.append(
            SceneObject(label, kind, b[0], b[1], seat, model=f"primitive_{kind}", yaw=yaw, seat_area=seat_area)
        )
        log.debug("placed %s at %s yaw %.0f deg", label, center.round(2).tolist(), math.degrees(yaw))
    scene_mesh = concatenate(meshes, source=f"primitive room seed {seed}")
    return Scene(
        scene_mesh,
        objects,
        0.0,
        name or f"room_{seed}",
        {"generator": "lemo_phys.scene.primitives.make_room", "seed": seed, "licence": "generated"},
    )
