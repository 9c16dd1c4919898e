"""Convex decomposition of scene meshes for MuJoCo collision, cached by content hash.

World frame z-up, metres (no rotations are stored; MuJoCo quaternions are wxyz).

MuJoCo collides meshes as their convex hulls, so a non-convex scene (a sofa, a chair)
needs a convex decomposition. :func:`decompose_scene` works object by object (the scene's
face labels) and connected component by component: a component that is already (nearly)
convex -- walls, floors, table tops, box-shaped furniture parts -- becomes its own hull;
only the others go through CoACD (Wei et al., SIGGRAPH 2022; the ``coacd`` package).
Results are cached under ``cache_dir("convex")`` keyed by the mesh content and the
parameters, so a second call loads in milliseconds.

Mesh repair: each object's degenerate and duplicate faces are removed, vertices merged,
small (triangle/quad) holes filled and normals made consistent (trimesh). Components that
stay open become one thin hull per planar patch when small (<= 400 faces, <= 32 patches),
otherwise they are remeshed to a manifold by CoACD's preprocessing. A mesh with no solid geometry left raises
:class:`InputFileError`.

:func:`add_scene` puts the hulls into an :class:`mujoco.MjSpec` as collision geoms of the
default class ``scene_collision`` (group 3), the optional full mesh as a visual geom of
class ``scene_visual`` (group 1, no collision) and the floor plane ``floor``. Every other
scene geom name starts with ``scene/``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.paths import cache_dir
from lemo_phys.physics import CONCAVITY_THRESHOLD
from lemo_phys.scene import Scene, open_scene
from lemo_phys.scene.mesh import SceneMesh
from lemo_phys.utils.atomic import write_npz
from lemo_phys.utils.hashing import hash_arrays

log = logging.getLogger(__name__)

#: bump when the decomposition algorithm changes (invalidates the cache)
ALGORITHM_VERSION = 2
#: default classes and names used in the MJCF
SCENE_COLLISION_CLASS = "scene_collision"
SCENE_VISUAL_CLASS = "scene_visual"
#: the floor plane (the one scene geom without the "scene/" prefix, as in the retargeting worlds)
FLOOR_GEOM = "floor"
SCENE_PREFIX = "scene/"
#: a watertight component whose volume is at least this fraction of its hull's is kept as one hull
CONVEX_RATIO = 0.95
#: components whose hull is smaller than this (m^3) are kept as one hull (no decomposition)
TINY_HULL_M3 = 2e-4
#: flat (zero-thickness) components are thickened to this many metres
FLAT_THICKNESS_M = 0.01
#: open (non-watertight) components with at most this many faces become one thin hull per
#: planar patch instead of going through CoACD's (slow) manifold remeshing
OPEN_PATCH_MAX_FACES = 400
#: ... and at most this many planar patches (more: CoACD)
OPEN_PATCH_MAX_PATCHES = 32


@dataclass
class ConvexScene:
    """Convex collision hulls of a scene (world frame, metres).

    Attributes:
        hulls: list of ``(vertices (V, 3) metres, faces (F, 3) int)`` per convex hull.
        labels: the scene object label of each hull.
        source: the mesh file it came from (None for in-memory meshes).
        content_hash: cache key (mesh content + parameters).
        stats: ``hulls`` (count), ``objects``, ``components``, ``decomposed`` (components
            sent to CoACD), ``coverage`` (sum of hull volumes / sum of volumes of the
            watertight components; >= 1 means the hulls cover them), ``seconds``
            (decomposition time), ``cached`` (loaded from the cache).
    """

    hulls: list[tuple[np.ndarray, np.ndarray]]
    labels: list[str] = field(default_factory=list)
    source: Path | None = None
    content_hash: str = ""
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.hulls)


def _as_mesh(mesh: SceneMesh | Scene | str | Path) -> tuple[SceneMesh, Path | None]:
    if isinstance(mesh, Scene):
        mesh = mesh.mesh
    if isinstance(mesh, SceneMesh):
        src = Path(mesh.source) if mesh.source and Path(mesh.source).is_file() else None
        return mesh, src
    path = Path(mesh)
    return open_scene(path).mesh, path


def _cache_file(key: str) -> Path:
    return cache_dir("convex") / f"{key}.npz"


def _save(path: Path, scene: ConvexScene) -> None:
    verts = [h[0] for h in scene.hulls]
    faces = [h[1] for h in scene.hulls]
    write_npz(path, {
        "vertices": np.concatenate(verts) if verts else np.zeros((0, 3)),
        "faces": np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
        "vertex_counts": np.array([len(v) for v in verts], dtype=np.int64),
        "face_counts": np.array([len(f) for f in faces], dtype=np.int64),
        "labels": np.array(scene.labels, dtype=str),
        "stats": np.array(json.dumps(scene.stats)),
        "conventions": np.array(json.dumps({"up": "z", "units": "metres", "quaternion_order": "wxyz"})),
    })


def _load(path: Path) -> ConvexScene | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            vcount, fcount = z["vertex_counts"], z["face_counts"]
            vs = np.split(z["vertices"], np.cumsum(vcount)[:-1]) if len(vcount) else []
            fs = np.split(z["faces"], np.cumsum(fcount)[:-1]) if len(fcount) else []
            labels = [str(x) for x in z["labels"]]
            stats = json.loads(str(z["stats"]))
    except (OSError, KeyError, ValueError) as exc:
        log.warning("ignoring unreadable convex-decomposition cache %s (%s)", path, exc)
        return None
    hulls = [(v.astype(np.float64), f.astype(np.int64)) for v, f in zip(vs, fs)]
    return ConvexScene(hulls=hulls, labels=labels, stats=stats)


def _hull_of(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Convex hull ``(V, 3), (F, 3)`` of ``points``; flat point sets are thickened first."""
    import trimesh
    from scipy.spatial import ConvexHull, QhullError

    pts = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(pts) < 3:
        return None
    centred = pts - pts.mean(0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s[-1] < 1e-6 * max(s[0], 1e-12) or len(pts) < 4:
        if s[1] < 1e-9:
            return None  # a line: no area
        normal = vt[-1]
        pts = np.concatenate([pts, pts - FLAT_THICKNESS_M * normal])
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return None
    mesh = trimesh.Trimesh(pts[hull.vertices], np.searchsorted(hull.vertices, hull.simplices), process=True)
    trimesh.repair.fix_normals(mesh)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _patch_hulls(comp) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """One thin hull per planar patch (coplanar adjacent faces) of an open surface mesh,
    thickened by :data:`FLAT_THICKNESS_M` against the patch normal; None when the surface
    has more than :data:`OPEN_PATCH_MAX_PATCHES` patches (a curved or noisy surface)."""
    groups = [np.asarray(f) for f in comp.facets]
    used = np.zeros(len(comp.faces), dtype=bool)
    for g in groups:
        used[g] = True
    groups += [np.array([i]) for i in np.flatnonzero(~used)]
    if len(groups) > OPEN_PATCH_MAX_PATCHES:
        return None
    out = []
    for g in groups:
        pts = comp.vertices[np.unique(comp.faces[g])]
        normal = comp.face_normals[g[0]]
        h = _hull_of(np.concatenate([pts, pts - FLAT_THICKNESS_M * normal]))
        if h is not None:
            out.append(h)
    return out


def _hull_volume(v: np.ndarray, f: np.ndarray) -> float:
    tri = v[f]
    return float(abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0)


def decompose_scene(
    mesh: SceneMesh | Scene | str | Path,
    threshold: float = CONCAVITY_THRESHOLD,
    max_hulls: int | None = None,
    *,
    use_cache: bool = True,
    seed: int = 0,
) -> ConvexScene:
    """Convex decomposition of a scene mesh for MuJoCo collisions (cached).

    Args:
        mesh: a :class:`SceneMesh`, a :class:`~lemo_phys.scene.Scene` or a scene file
            (opened by :func:`lemo_phys.scene.open_scene`).
        threshold: CoACD concavity threshold (smaller = more, tighter hulls), in (0, 1];
            default :data:`CONCAVITY_THRESHOLD`.
        max_hulls: at most this many hulls per decomposed component (None = no limit).
        use_cache: read/write ``cache_dir("convex")/<hash>.npz``.
        seed: CoACD's random seed.

    Returns:
        :class:`ConvexScene`; ``stats`` has the hull count, volume coverage and seconds.
    """
    if not 0.0 < threshold <= 1.0:
        raise OptionError(f"threshold must be in (0, 1], got {threshold}")
    if max_hulls is not None and max_hulls < 1:
        raise OptionError(f"max_hulls must be >= 1 or None, got {max_hulls}")
    scene_mesh, source = _as_mesh(mesh)
    key = hash_arrays(
        [scene_mesh.vertices, scene_mesh.faces, scene_mesh.face_labels],
        threshold, max_hulls, seed, ALGORITHM_VERSION, CONVEX_RATIO, TINY_HULL_M3, OPEN_PATCH_MAX_FACES, OPEN_PATCH_MAX_PATCHES,
    )
    path = _cache_file(key)
    if use_cache and path.is_file():
        t0 = time.perf_counter()
        cached = _load(path)
        if cached is not None:
            cached.source, cached.content_hash = source, key
            cached.stats = {**cached.stats, "cached": True, "load_seconds": time.perf_counter() - t0}
            log.info("convex scene: %d hulls loaded from cache %s", len(cached), path)
            return cached
    result = _decompose(scene_mesh, threshold, max_hulls, seed)
    result.source, result.content_hash = source, key
    if use_cache:
        _save(path, result)
    result.stats["cached"] = False
    return result


def _decompose(scene_mesh: SceneMesh, threshold: float, max_hulls: int | None, seed: int) -> ConvexScene:
    import coacd
    import trimesh
    from tqdm import tqdm

    coacd.set_log_level("error")
    t0 = time.perf_counter()
    hulls: list[tuple[np.ndarray, np.ndarray]] = []
    labels: list[str] = []
    n_comp = n_decomposed = 0
    solid_volume = covered = 0.0
    objects = [i for i in range(len(scene_mesh.labels)) if np.any(scene_mesh.face_labels == i)]
    for i in tqdm(objects, desc="convex decomposition", unit="object", disable=len(objects) < 3):
        label = scene_mesh.labels[i]
        faces = scene_mesh.faces[scene_mesh.face_labels == i]
        obj = trimesh.Trimesh(scene_mesh.vertices, faces, process=True)
        obj.update_faces(obj.nondegenerate_faces())
        obj.update_faces(obj.unique_faces())
        obj.remove_unreferenced_vertices()
        if len(obj.faces) == 0:
            log.warning("%s: object %r has only degenerate faces; skipped", scene_mesh.source, label)
            continue
        for comp in obj.split(only_watertight=False, repair=True):
            n_comp += 1
            comp.merge_vertices()
            trimesh.repair.fix_normals(comp)
            hull = _hull_of(comp.vertices)
            if hull is None:
                log.warning("%s: a component of %r has no volume or area; skipped", scene_mesh.source, label)
                continue
            hull_vol = _hull_volume(*hull)
            watertight = bool(comp.is_watertight and comp.volume > 0)
            if watertight:
                solid_volume += float(comp.volume)
            convex = watertight and comp.volume >= CONVEX_RATIO * hull_vol
            parts = [hull] if convex or hull_vol < TINY_HULL_M3 else None
            if parts is None and not watertight and len(comp.faces) <= OPEN_PATCH_MAX_FACES:
                parts = _patch_hulls(comp)  # None when the surface is not piecewise planar
            if parts is None:
                n_decomposed += 1
                raw = coacd.run_coacd(
                    coacd.Mesh(np.asarray(comp.vertices), np.asarray(comp.faces)),
                    threshold=threshold,
                    max_convex_hull=-1 if max_hulls is None else int(max_hulls),
                    preprocess_mode="auto" if watertight else "on",
                    resolution=1000,
                    mcts_nodes=10,
                    mcts_iterations=60,
                    seed=seed,
                )
                parts = [h for h in (_hull_of(np.asarray(v)) for v, _ in raw) if h is not None] or [hull]
            if watertight:
                covered += sum(_hull_volume(*p) for p in parts)
            hulls.extend(parts)
            labels.extend([label] * len(parts))
    if not hulls:
        raise InputFileError(
            f"{scene_mesh.source}: the scene mesh has no solid geometry (all faces degenerate or collinear); "
            "check the file's units and faces"
        )
    seconds = time.perf_counter() - t0
    stats = {
        "hulls": len(hulls),
        "objects": len(objects),
        "components": n_comp,
        "decomposed": n_decomposed,
        "coverage": covered / solid_volume if solid_volume > 0 else None,
        "seconds": seconds,
    }
    log.info("convex scene: %d hulls from %d objects (%d components, %d decomposed) in %.1f s",
             len(hulls), len(objects), n_comp, n_decomposed, seconds)
    return ConvexScene(hulls=hulls, labels=labels, stats=stats)


# ---------------------------------------------------------------------- MJCF
def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name)


#: a floor hull whose top lies within this of the floor plane is that plane's surface, m
FLOOR_HULL_TOLERANCE_M = 0.02


def is_floor_hull(label: str, vertices: np.ndarray, floor_z: float) -> bool:
    """A hull of a floor object (category ``floor``) whose top is at the floor plane
    (within :data:`FLOOR_HULL_TOLERANCE_M`): the plane at ``floor_z`` stands for it."""
    from lemo_phys.scene.scene import category_of

    if category_of(label) != "floor":
        return False
    top = float(np.asarray(vertices, dtype=np.float64).reshape(-1, 3)[:, 2].max())
    return abs(top - floor_z) <= FLOOR_HULL_TOLERANCE_M


def add_scene(
    spec: mujoco.MjSpec,
    scene: ConvexScene | None,
    visual_mesh: SceneMesh | None = None,
    floor_z: float | None = 0.0,
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001),
) -> None:
    """Add the scene's collision hulls, visual mesh and floor plane to ``spec``'s world body.

    * hulls: mesh geoms ``scene/hull_<k>_<label>`` of default class ``scene_collision``
      (contype/conaffinity 1, group 3); meshes ``scene_hull_<k>``;
    * ``visual_mesh``: one mesh geom ``scene/visual`` of class ``scene_visual`` (no
      collision, group 1);
    * ``floor_z`` (metres): an infinite plane geom ``floor`` (class
      ``scene_collision``, but drawn in group 1 too); None = no plane. The plane replaces
      the scene's own floor hulls (:func:`is_floor_hull`), so the floor is in the world once
      and its contacts are counted once.
    """
    if spec.find_default(SCENE_COLLISION_CLASS) is not None:
        raise ValueError("add_scene was already called on this spec (class 'scene_collision' exists); add one scene per world")
    col = spec.add_default(SCENE_COLLISION_CLASS, spec.default)
    col.geom.contype = 1
    col.geom.conaffinity = 1
    col.geom.condim = 3
    col.geom.group = 3
    col.geom.friction = list(friction)
    col.geom.rgba = [0.5, 0.6, 0.8, 0.5]
    vis = spec.add_default(SCENE_VISUAL_CLASS, spec.default)
    vis.geom.contype = 0
    vis.geom.conaffinity = 0
    vis.geom.group = 1
    vis.geom.density = 0.0
    vis.geom.rgba = [0.8, 0.8, 0.8, 1.0]
    world = spec.worldbody
    if floor_z is not None:
        if spec.texture("scene_grid") is None:
            spec.add_texture(name="scene_grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                             rgb1=[0.35, 0.35, 0.38], rgb2=[0.45, 0.45, 0.48], width=256, height=256)
            spec.add_material(name="scene_grid", textures=["", "scene_grid"], texrepeat=[1.0, 1.0], texuniform=True)
        world.add_geom(default=col, name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[0.0, 0.0, float(floor_z)],
                       size=[0.0, 0.0, 0.05], group=1, material="scene_grid", rgba=[1.0, 1.0, 1.0, 1.0])
    if scene is not None:
        replaced = []
        for k, (v, f) in enumerate(scene.hulls):
            label = scene.labels[k] if k < len(scene.labels) else "object"
            if floor_z is not None and is_floor_hull(label, v, float(floor_z)):
                replaced.append(label)  # the plane is this surface: one support per physical surface
                continue
            mesh_name = f"scene_hull_{k:04d}"
            spec.add_mesh(name=mesh_name, uservert=np.asarray(v, dtype=np.float64).reshape(-1).tolist(),
                          userface=np.asarray(f, dtype=np.int32).reshape(-1).tolist())
            world.add_geom(default=col, name=f"{SCENE_PREFIX}hull_{k:04d}_{_safe(label)}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name)
        if replaced:
            log.info("floor plane at z = %.3f m replaces the scene's floor hulls (%s)", float(floor_z), ", ".join(sorted(set(replaced))))
    if visual_mesh is not None:
        m = spec.add_mesh(name="scene_visual", uservert=visual_mesh.vertices.reshape(-1).tolist(),
                          userface=visual_mesh.faces.astype(np.int32).reshape(-1).tolist())
        m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        world.add_geom(default=vis, name=f"{SCENE_PREFIX}visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="scene_visual")
