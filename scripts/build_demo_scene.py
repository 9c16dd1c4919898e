#!/usr/bin/env python
"""Build the compact demo scene shipped as lemo_phys/data/scenes/demo_room.{ply,json}.

Source: the AWS RoboMaker small house in ../shared/data/scenes/aws_small_house (MIT-0).
We crop the west part of its open living area (region 'living_room_west':
x -2.3..2.7 m, y -3.4..4.6 m): L-shaped sofa, coffee table, two chairs with a side table,
carpets, lamps and a few small items on the floor slab. The collision meshes are used
(closed, low-poly: ~1.3k faces), so no decimation is needed; if trimesh's quadric
decimation is available it is not applied either, because it would open the closed parts.
The house's wall mesh is left out: its only pieces in this region are two overhead beams
(>= 2.2 m) that are open surfaces once cropped. The 4 cm floor is replaced by a closed
0.2 m slab with the same top (z = 0), so SDF grids of any resolution see a solid floor.

Usage::

    .venv/bin/python scripts/build_demo_scene.py [--shared ../shared] [--out lemo_phys/data/scenes/demo_room.ply]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from lemo_phys.errors import InputFileError
from lemo_phys.paths import PACKAGE_DATA_DIR, shared_dir
from lemo_phys.scene.compose import AWS_ATTRIBUTION, AWS_ROOMS, load_aws_small_house
from lemo_phys.scene.mesh import SceneMesh
from lemo_phys.scene.scene import Scene
from lemo_phys.utils.logs import setup_logging

log = logging.getLogger("build_demo_scene")

REGION = "living_room_west"
EXCLUDE = ("HouseWallB_01",)
FLOOR_THICKNESS_M = 0.2
MAX_BYTES = 1_500_000
REQUIRED_CATEGORIES = ("sofa", "table", "chair", "floor")

#: RGBA per category, for viewers.
CATEGORY_COLOURS = {
    "floor": (190, 170, 140, 255),
    "carpet": (150, 60, 60, 255),
    "sofa": (70, 110, 160, 255),
    "chair": (160, 110, 60, 255),
    "table": (120, 80, 50, 255),
    "other": (180, 180, 180, 255),
}


def coloured(scene: Scene) -> SceneMesh:
    """The scene mesh with per-object vertex colours by category."""
    mesh = scene.mesh
    colours = np.tile(np.array(CATEGORY_COLOURS["other"], np.uint8), (mesh.n_vertices, 1))
    for obj in scene.objects:
        rgba = np.array(CATEGORY_COLOURS.get(obj.category, CATEGORY_COLOURS["other"]), np.uint8)
        verts = np.unique(mesh.faces[mesh.face_labels == mesh.label_id(obj.label)])
        colours[verts] = rgba
    return SceneMesh(mesh.vertices, mesh.faces, mesh.face_labels, mesh.labels, colours, mesh.source)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shared", type=Path, default=shared_dir(), help="the ../shared folder")
    parser.add_argument("--out", type=Path, default=PACKAGE_DATA_DIR / "scenes" / "demo_room.ply")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args()
    setup_logging(args.verbose)
    if args.shared is None:
        raise SystemExit("../shared is not present; pass --shared")
    root = args.shared / "data" / "scenes" / "aws_small_house"
    scene = load_aws_small_house(
        root, rooms=REGION, mesh_kind="collision", exclude=EXCLUDE, floor_thickness=FLOOR_THICKNESS_M
    )
    categories = {o.category for o in scene.objects}
    missing = [c for c in REQUIRED_CATEGORIES if c not in categories]
    if missing:
        raise InputFileError(f"demo region {REGION} lacks {missing}")
    scene.mesh = coloured(scene)
    scene.name = "demo_room"
    scene.source.update(
        {
            "region": REGION,
            "region_xy": list(AWS_ROOMS[REGION]),
            "excluded": list(EXCLUDE),
            "floor": f"FloorB_01 replaced by a closed {FLOOR_THICKNESS_M} m slab, top at z = 0",
            "decimation": "none (collision meshes are low-poly and closed)",
            "attribution": AWS_ATTRIBUTION,
            "built_by": "scripts/build_demo_scene.py",
        }
    )
    ply, meta = scene.save(args.out)
    size = ply.stat().st_size + meta.stat().st_size
    if size > MAX_BYTES:
        raise RuntimeError(f"demo scene is {size} bytes, over the {MAX_BYTES} byte budget")
    log.info("wrote %s and %s: %d bytes, %d faces, %d objects", ply, meta.name, size, scene.mesh.n_faces, len(scene.objects))
    for obj in scene.objects:
        seat = "" if obj.seat is None else f" seat h={obj.seat.height:.3f} m size={np.round(obj.seat.size, 2).tolist()}"
        log.info("  %-22s %-7s %s .. %s%s", obj.label, obj.category, obj.bbox_min.round(2), obj.bbox_max.round(2), seat)


if __name__ == "__main__":
    main()
