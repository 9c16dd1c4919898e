"""3D scenes: labelled meshes, primitive rooms, composed house scenes and SDF grids.

World frame everywhere: z up, metres, right-handed.

* :mod:`lemo_phys.scene.mesh` -- :class:`SceneMesh`, :func:`load_scene_mesh` (PLY/OBJ/glTF/DAE).
* :mod:`lemo_phys.scene.scene` -- :class:`Scene`, :class:`SceneObject`, :class:`SeatRegion`;
  :func:`open_scene`, the one way to open a scene file (its floor height, SDF on demand).
* :mod:`lemo_phys.scene.primitives` -- :func:`make_room` (seeded, watertight furniture).
* :mod:`lemo_phys.scene.compose` -- AWS small house and Poly Haven scenes.
* :mod:`lemo_phys.scene.sdf` -- :class:`SceneSDF` (PROX format), :func:`build_sdf`, :func:`cached_sdf`.

:func:`load_demo_scene` reads the compact demo room shipped in ``lemo_phys/data/scenes``.
"""

from __future__ import annotations

from pathlib import Path

from lemo_phys.paths import PACKAGE_DATA_DIR
from lemo_phys.scene.mesh import SceneMesh, concatenate, load_scene_mesh
from lemo_phys.scene.scene import Scene, SceneObject, SeatRegion, estimate_seat, load_scene, open_scene

#: The shipped demo room (PLY + JSON sidecar), built by scripts/build_demo_scene.py.
DEMO_SCENE_PLY: Path = PACKAGE_DATA_DIR / "scenes" / "demo_room.ply"


def load_demo_scene() -> Scene:
    """The demo living room (AWS small house crop: sofa, coffee table, chairs, floor).

    Needs no external data. Raises :class:`FileNotFoundError` (a broken installation) if the
    packaged files are missing.
    """
    if not DEMO_SCENE_PLY.is_file():
        raise FileNotFoundError(
            f"{DEMO_SCENE_PLY}: demo scene is missing from the installation; "
            "rebuild it with scripts/build_demo_scene.py"
        )
    return load_scene(DEMO_SCENE_PLY)


__all__ = [
    "DEMO_SCENE_PLY",
    "Scene",
    "SceneMesh",
    "SceneObject",
    "SeatRegion",
    "concatenate",
    "estimate_seat",
    "load_demo_scene",
    "load_scene",
    "load_scene_mesh",
    "open_scene",
]
