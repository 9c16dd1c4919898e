"""Camera-to-scan registration: ``T_world_camera`` of a static RGB-D camera from its depth
frames and the room scan (when a capture has no ``cam2world``).

1. **Background**: the per-pixel median depth of up to :attr:`RegistrationConfig.n_frames`
   frames spread evenly over the recording (a moving person leaves the median; a pixel whose
   depth agrees with its median in fewer than ``stable_fraction`` of the sampled frames is
   dropped), back-projected with the depth intrinsics and moved into the colour camera
   (``T_color_depth``), then thinned to one point per ``voxel_m`` cube.
2. **Floor**: RANSAC planes whose upward normal is within ``max_tilt_deg`` of the image's
   up direction (``-y`` of the camera) and which lie below the camera; the lowest one with
   enough support is the floor. It fixes the camera's pitch, roll and height above the floor.
3. **Coarse search** over the remaining yaw and floor-plane position: the scan's floor height
   is measured from the scan (the lowest large area of upward-facing triangles), the cloud is
   put at that height, and every yaw on a ``360 / n_yaws`` degree grid and every camera
   position on a ``search_step_m`` grid over the scan's floor plan (outside the scan's
   solid parts) is scored by the truncated mean distance of a subset of the cloud to the scan
   (a Euclidean distance transform of the voxelised scan).
4. **ICP**: the ``n_refine`` best distinct hypotheses are refined by point-to-plane ICP over all
   six degrees of freedom (nearest samples of the scan surface, a correspondence gate that
   shrinks from ``icp_gate_m`` to ``icp_final_gate_m``, Huber weights of scale ``huber_m``:
   robust to furniture that is in the room but not in the scan, and to the person); the one
   with the smallest residual wins.
5. **Residual**: the median point-to-mesh distance (metres) of the background points under the
   result, the same over the points off the floor (a floor matches any scan's floor) and the
   fraction of those within ``inlier_m``. When either median exceeds ``max_residual_m`` or the
   inlier fraction is under ``min_inlier_fraction`` the registration did not converge:
   :class:`RegistrationError`.

Frames: the cloud is in the *colour* camera (OpenCV axes); the result is the PROX
``cam2world`` (colour camera -> scan world, z up, metres).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.io.camera import KinectCalibration, transform_points

log = logging.getLogger(__name__)


class RegistrationError(InputError):
    """The depth frames could not be registered to the scan (too few background points, no
    floor, or a residual above the threshold): a wrong scan, a scan not in metres, or a view
    the scan does not cover. Give ``--cam2world`` instead."""


@dataclass(frozen=True)
class RegistrationConfig:
    """Camera-to-scan registration settings (defaults chosen on the unit-test room and two
    tuning recordings, ``docs/prepare.md``).

    Attributes:
        n_frames: frames sampled evenly over the recording for the background median (30).
        stable_tol_m: a sample agrees with its pixel's median within this, plus 1 % of the depth (0.03).
        stable_fraction: fraction of a pixel's samples that must agree with its median (0.6).
        min_depth_m: nearer depths are ignored (0.3).
        min_free_samples: with the person left out of the samples, a pixel needs at least this
            many samples outside the person (3).
        exclude_person: ``prepare`` leaves the person (BlazePose's segmentation and keypoint
            hull on each sampled frame, :mod:`lemo_phys.prepare.person_region`) out of the
            background (True; skipped with a warning when MediaPipe is missing).
        voxel_m: the cloud keeps one point per cube of this side (0.04).
        min_points: fewest thinned background points accepted (500).
        floor_inlier_m: RANSAC plane inlier distance (0.02).
        floor_iterations: RANSAC hypotheses per plane (200).
        max_tilt_deg: largest angle between the floor normal and the image's up direction (45).
        min_floor_fraction: a floor candidate needs this fraction of the cloud (0.05).
        grid_m: voxel size of the scan's distance transform for the coarse search (0.05).
        n_yaws: yaws tried, evenly over 360 degrees (36: every 10 degrees).
        search_step_m: spacing of the camera positions tried on the floor plan (0.2).
        n_search_points: cloud points scored per hypothesis (600).
        truncate_m: distances are capped at this in the coarse score (0.25).
        n_refine: distinct coarse hypotheses refined by ICP (6).
        n_icp_points: cloud points the hypotheses are refined with (3000); the best is then
            refined with all points.
        sample_spacing_m: spacing of the scan-surface samples ICP matches against (0.02).
        icp_iterations: most ICP iterations per correspondence gate (20).
        icp_gate_m: initial correspondence gate (0.3); halved, once the steps are small, down to
            ``icp_final_gate_m`` (0.05).
        huber_m: Huber scale of the point-to-plane residuals (0.02).
        front_faces_only: ICP ignores matches on scan triangles facing away from the camera
            (True; e.g. the far side of a thin wall); skipped when fewer than 30 % of the matches
            face the camera (a scan with inconsistent normals).
        inlier_m: a point within this of the scan is an inlier (0.05).
        max_residual_m: largest accepted median point-to-mesh distance (0.03).
        min_inlier_fraction: smallest accepted inlier fraction (0.5).
        ambiguity_margin: a second pose (more than 10 cm or 5 degrees away) whose inlier
            fraction comes within this of the best one's makes the view ambiguous (0.05).
        allow_ambiguous: accept an ambiguous view with a warning (False: RegistrationError;
            on the 16 recordings of the tuning and test suites the one ambiguous view was
            registered 1.5 m / 90 degrees off at a 1.2 mm residual, so the residual cannot
            vouch for it).
        seed: random seed (RANSAC, subsets).
    """

    n_frames: int = 30
    stable_tol_m: float = 0.03
    stable_fraction: float = 0.6
    min_depth_m: float = 0.3
    min_free_samples: int = 3
    exclude_person: bool = True
    voxel_m: float = 0.04
    min_points: int = 500
    floor_inlier_m: float = 0.02
    floor_iterations: int = 200
    max_tilt_deg: float = 45.0
    min_floor_fraction: float = 0.05
    grid_m: float = 0.05
    n_yaws: int = 36
    search_step_m: float = 0.2
    n_search_points: int = 600
    truncate_m: float = 0.25
    n_refine: int = 6
    n_icp_points: int = 3000
    sample_spacing_m: float = 0.02
    icp_iterations: int = 20
    icp_gate_m: float = 0.3
    icp_final_gate_m: float = 0.05
    huber_m: float = 0.02
    front_faces_only: bool = True
    inlier_m: float = 0.05
    max_residual_m: float = 0.03
    min_inlier_fraction: float = 0.5
    ambiguity_margin: float = 0.05
    allow_ambiguous: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("n_frames", "min_free_samples", "min_points", "floor_iterations", "n_yaws", "n_search_points", "n_refine", "n_icp_points", "icp_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        for name in ("stable_tol_m", "voxel_m", "floor_inlier_m", "grid_m", "search_step_m", "truncate_m",
                     "sample_spacing_m", "icp_gate_m", "icp_final_gate_m", "huber_m", "inlier_m", "max_residual_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number of metres, got {value!r}")
        for name in ("stable_fraction", "min_floor_fraction", "min_inlier_fraction", "ambiguity_margin"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ConfigError(f"{name} must be in [0, 1], got {value!r}")
        if not 0 < self.max_tilt_deg < 90:
            raise ConfigError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg!r}")
        if self.icp_final_gate_m > self.icp_gate_m:
            raise ConfigError("icp_final_gate_m must not exceed icp_gate_m")


def default_config() -> RegistrationConfig:
    """The default :class:`RegistrationConfig`."""
    return RegistrationConfig()


@dataclass(frozen=True)
class Registration:
    """A registered camera.

    Attributes:
        T_world_camera: ``(4, 4)`` colour camera -> scan world (PROX ``cam2world``).
        residual_m: median point-to-mesh distance of the background points, metres.
        structure_residual_m: the same over the points off the floor (walls, furniture), metres.
        inlier_fraction: fraction of the points off the floor within ``inlier_m`` of the scan
            (the floor matches any scan's floor, so it is left out here).
        n_points: thinned background points used.
        n_structure_points: points off the floor the residuals were measured on (at most 3000).
        camera_height_m: the camera's height above the floor found in the depth, metres.
        runner_up_inlier_fraction: inlier fraction of the best other solution (more than
            10 cm or 5 degrees away; NaN when there is none): close to ``inlier_fraction``
            means an ambiguous view (a symmetric room).
        seconds: wall time of the registration.
    """

    T_world_camera: np.ndarray
    residual_m: float
    structure_residual_m: float
    inlier_fraction: float
    n_points: int
    n_structure_points: int
    camera_height_m: float
    runner_up_inlier_fraction: float
    seconds: float

    def to_json(self) -> dict:
        """JSON-ready dict (``T_world_camera`` as a nested list)."""
        return {
            "T_world_camera": np.asarray(self.T_world_camera).tolist(),
            "residual_m": self.residual_m,
            "structure_residual_m": self.structure_residual_m,
            "inlier_fraction": self.inlier_fraction,
            "n_points": self.n_points,
            "n_structure_points": self.n_structure_points,
            "camera_height_m": self.camera_height_m,
            "runner_up_inlier_fraction": None if math.isnan(self.runner_up_inlier_fraction) else self.runner_up_inlier_fraction,
            "seconds": self.seconds,
        }


# ------------------------------------------------------------------------------ background
def background_depth(
    read_depth: Callable[[int], np.ndarray],
    n_frames: int,
    config: RegistrationConfig = RegistrationConfig(),
    exclude: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """``(H_d, W_d)`` float32 static background depth (metres, 0 = none) from sampled frames.

    Args:
        read_depth: frame index -> ``(H_d, W_d)`` depth in metres (0 = no measurement).
        n_frames: frames in the recording; ``config.n_frames`` of them, evenly spread, are read.
        exclude: ``(frame index, depth) -> (H_d, W_d)`` bool pixels to leave out of that
            frame's sample (the person, :class:`~lemo_phys.prepare.person_region.PersonExcluder`).
            A pixel's median and agreement are then taken over its samples not left out, and a
            pixel with fewer than ``min_free_samples`` of those is dropped.
    """
    idx = np.unique(np.round(np.linspace(0, n_frames - 1, min(config.n_frames, n_frames))).astype(int))
    stack = np.stack([np.asarray(read_depth(int(i)), dtype=np.float32) for i in idx])
    kept = np.ones(stack.shape, bool)
    if exclude is not None:
        for k, i in enumerate(idx):
            kept[k] = ~np.asarray(exclude(int(i), stack[k]), dtype=bool)
    valid = (stack > 0) & kept
    med = valid_median(stack, valid)  # pixels never measured: 0
    agree = valid & (np.abs(stack - med[None]) <= config.stable_tol_m + 0.01 * med[None])
    n_kept = kept.sum(axis=0)
    stable = (agree.sum(axis=0) >= config.stable_fraction * n_kept) & (n_kept >= min(config.min_free_samples, len(idx)))
    return np.where(stable & (med >= config.min_depth_m), med, 0.0).astype(np.float32)


def valid_median(stack: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(H, W)`` float32 median over axis 0 of ``stack`` ``(N, H, W)`` taken over the ``valid``
    samples only (the mean of the two middle ones for an even count; 0 where none is valid):
    ``np.nanmedian`` of the masked stack, by one sort instead of its per-pixel masked path
    (2.5 s -> ~0.3 s for 30 Kinect frames)."""
    ordered = np.sort(np.where(valid, stack, np.inf).astype(np.float32), axis=0)  # invalid samples last
    n = valid.sum(axis=0)
    lo = np.take_along_axis(ordered, np.maximum(n - 1, 0)[None] // 2, axis=0)[0]
    hi = np.take_along_axis(ordered, (n // 2)[None], axis=0)[0]
    med = np.where(n % 2 == 1, lo, 0.5 * (lo + hi))
    return np.where(n > 0, med, 0.0).astype(np.float32)


def depth_cloud(depth_m: np.ndarray, calibration: KinectCalibration) -> np.ndarray:
    """``(N, 3)`` points of the measured depth pixels in the colour camera frame, metres."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    rays = calibration.depth.pixel_grid_rays()
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u]
    p_depth = np.column_stack([rays[v, u] * z[:, None], z])
    return transform_points(calibration.T_color_depth, p_depth)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point (the mean) per occupied cube of side ``voxel_m``."""
    if len(points) == 0:
        return points.reshape(0, 3)
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inverse, points)
    return out / counts[:, None]


# ----------------------------------------------------------------------------------- floor
def point_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """``(N, 3)`` unit normals of a cloud: the least-variance direction of each point's ``k``
    nearest neighbours (sign arbitrary)."""
    from scipy.spatial import cKDTree

    k = min(k, len(points))
    _, nb = cKDTree(points).query(points, k=k)
    local = points[nb] - points[nb].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    return vecs[:, :, 0]


def _best_plane(points: np.ndarray, seeds: np.ndarray, normals: np.ndarray, up_hint: np.ndarray,
                config: RegistrationConfig) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC over planes through seed points along their normals; refined by least squares."""
    d = -np.einsum("ij,ij->i", normals, points[seeds])
    best, best_count = 0, -1
    for start in range(0, len(seeds), 64):
        dist = np.abs(points @ normals[start:start + 64].T + d[start:start + 64])
        counts = (dist < config.floor_inlier_m).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best, best_count = start + j, int(counts[j])
    n, d_best = normals[best], d[best]
    for _ in range(2):  # least-squares refinement on the inliers
        inliers = np.abs(points @ n + d_best) < config.floor_inlier_m
        centre = points[inliers].mean(axis=0)
        _, _, vt = np.linalg.svd(points[inliers] - centre, full_matrices=False)
        n = vt[2] * (1.0 if vt[2] @ up_hint >= 0 else -1.0)
        d_best = -float(n @ centre)
    return n, d_best, np.abs(points @ n + d_best) < config.floor_inlier_m


def fit_floor(points_camera: np.ndarray, config: RegistrationConfig = RegistrationConfig()) -> tuple[np.ndarray, float, np.ndarray]:
    """The floor plane in the colour camera frame.

    Plane hypotheses are the points whose local normal is within ``max_tilt_deg`` of the
    image's up direction, taken with that normal (RANSAC, ``floor_iterations`` per plane);
    up to four such planes are found in turn (each removing its inliers); among those below the
    camera holding ``min_floor_fraction`` of the points, the floor is the best-supported one, or
    the lowest plane parallel to it (within 3 degrees) when that lies more than 10 cm below it.

    Returns:
        ``(n_up (3,), height_m, inliers (N,) bool)``: the floor's unit normal pointing up
        (towards the camera), the camera's height above it and the points on it.

    Raises:
        RegistrationError: no near-horizontal plane below the camera with enough support.
    """
    rng = np.random.default_rng(config.seed)
    up_hint = np.array([0.0, -1.0, 0.0])  # image up: -y of an OpenCV camera
    cos_tilt = math.cos(math.radians(config.max_tilt_deg))
    normals = point_normals(points_camera)
    normals *= np.where(normals @ up_hint < 0, -1.0, 1.0)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, points_camera)
    level = (normals @ up_hint >= cos_tilt) & (offsets > 0)  # horizontal-ish, below the camera
    candidates: list[tuple[np.ndarray, float, np.ndarray]] = []
    for _ in range(4):
        pool = np.flatnonzero(level)
        if len(pool) < 3:
            break
        seeds = rng.choice(pool, size=min(config.floor_iterations, len(pool)), replace=False)
        n, d, inliers = _best_plane(points_camera, seeds, normals[seeds], up_hint, config)
        level &= ~inliers
        if n @ up_hint >= cos_tilt and d > 0 and inliers.sum() >= config.min_floor_fraction * len(points_camera):
            candidates.append((n, d, inliers))
    if not candidates:
        raise RegistrationError(
            f"camera-to-scan registration: no floor in the depth (no plane within {config.max_tilt_deg:g} deg of the "
            f"image's up direction below the camera holds {100 * config.min_floor_fraction:g} % of the "
            f"{len(points_camera)} background points); is the camera upright and the floor in view?"
        )
    # the best-supported plane, unless a parallel one (within 3 deg) lies clearly (10 cm) below
    # it: a floor seen only in part beside a large table or bed
    n, d, inliers = max(candidates, key=lambda c: int(c[2].sum()))
    for cand in sorted(candidates, key=lambda c: -c[1]):
        if cand[1] > d + 0.1 and cand[0] @ n > math.cos(math.radians(3.0)):
            n, d, inliers = cand
            break
    return n, float(d), inliers


def scan_floor_z(vertices: np.ndarray, faces: np.ndarray, bin_m: float = 0.02) -> float:
    """Height (m) of the scan's floor: the lowest height band holding at least 30 % of the
    largest band's area of upward-facing triangles (normal within 18 degrees of +z)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    up = (area2 > 0) & (cross[:, 2] > 0.95 * area2)
    if not up.any():
        raise RegistrationError("camera-to-scan registration: the scan has no upward-facing floor triangles")
    z = tri[up, :, 2].mean(axis=1)
    bins = np.floor((z - z.min()) / bin_m).astype(int)
    area = np.bincount(bins, weights=area2[up] / 2)
    first = int(np.flatnonzero(area >= 0.3 * area.max())[0])
    sel = bins == first
    return float(np.average(z[sel], weights=area2[up][sel]))


# ------------------------------------------------------------------------------------ scan
class ScanSurface:
    """The scan as seen by the registration: surface samples with normals (for ICP), a
    distance transform (for the coarse search) and the mesh (for point-to-mesh residuals)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, config: RegistrationConfig = RegistrationConfig()) -> None:
        import trimesh
        from scipy import ndimage
        from scipy.spatial import cKDTree

        self.mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)
        self.floor_z = scan_floor_z(self.mesh.vertices, self.mesh.faces)
        rng = np.random.default_rng(config.seed)
        area = float(self.mesh.area)
        count = int(min(2_000_000, max(10_000, area / config.sample_spacing_m**2)))
        self.samples, face_idx = trimesh.sample.sample_surface(self.mesh, count, seed=int(rng.integers(1 << 31)))
        self.normals = np.asarray(self.mesh.face_normals)[face_idx]
        self.tree = cKDTree(self.samples)
        lo, hi = self.mesh.bounds
        cell = config.grid_m
        size = np.ceil((hi - lo) / cell).astype(int) + 1
        while np.prod(size.astype(np.float64)) > 3e7:  # a very large scan: coarser grid
            cell *= 1.5
            size = np.ceil((hi - lo) / cell).astype(int) + 1
        self.grid_lo, self.cell = lo, cell
        ijk = np.floor((self.samples - lo) / cell).astype(int)
        occupied = np.ones(tuple(size), bool)
        occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = False
        self.distance = ndimage.distance_transform_edt(occupied, sampling=cell).astype(np.float32)
        self.grid_size = size

    def grid_distance(self, points: np.ndarray, truncate_m: float) -> np.ndarray:
        """Approximate distance (m) to the scan, capped at ``truncate_m`` (also outside the grid)."""
        ijk = np.floor((points - self.grid_lo) / self.cell).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < self.grid_size), axis=-1)
        ijk = np.where(inside[..., None], ijk, 0)
        d = self.distance[ijk[..., 0], ijk[..., 1], ijk[..., 2]]
        return np.where(inside, np.minimum(d, truncate_m), truncate_m)

    def point_to_mesh_m(self, points: np.ndarray) -> np.ndarray:
        """Exact distance (m) of each point to the scan's triangles."""
        import trimesh

        _, dist, _ = trimesh.proximity.closest_point(self.mesh, points)
        return np.asarray(dist)


# ----------------------------------------------------------------------------- alignment
def _rot_z(yaw_rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.zeros(np.shape(yaw_rad) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def _floor_frame(n_up: np.ndarray) -> np.ndarray:
    """Rotation (camera -> levelled frame): ``n_up`` -> +z, the camera's forward -> +x."""
    z = n_up / np.linalg.norm(n_up)
    f = np.array([0.0, 0.0, 1.0])
    x = f - (f @ z) * z
    if np.linalg.norm(x) < 1e-6:  # looking straight down: use the image's right
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _coarse_search(pts: np.ndarray, cam_z: float, scan: ScanSurface, config: RegistrationConfig) -> list[tuple[float, float, float, float]]:
    """Best distinct ``(score_m, yaw_rad, x_m, y_m)`` for levelled points ``pts`` (camera at
    ``(0, 0, cam_z)``): world = ``Rz(yaw) p + (x, y, 0)``; the camera stays in free space.

    The camera positions lie on the distance grid (a step of whole cells), so a position's
    shift is an integer offset of the grid indices.
    """
    step = max(1, int(round(config.search_step_m / scan.cell)))
    size = scan.grid_size
    ii, jj = np.meshgrid(np.arange(0, size[0], step), np.arange(0, size[1], step), indexing="ij")
    off = np.column_stack([ii.ravel(), jj.ravel()])
    cam_xy = scan.grid_lo[:2] + off * scan.cell
    free = scan.grid_distance(np.column_stack([cam_xy, np.full(len(cam_xy), cam_z)]), 1.0) > 0.1
    off, cam_xy = off[free], cam_xy[free]
    if len(off) == 0:
        return []
    flat = np.minimum(scan.distance, config.truncate_m).ravel()
    yaws = np.arange(config.n_yaws) * (2 * np.pi / config.n_yaws)
    scores = np.empty((len(yaws), len(off)), np.float32)
    for iy, yaw in enumerate(yaws):
        # camera at grid cell ``off``: x/y index = floor((Rz p) / cell) + off; z index from the grid's bottom
        base = np.floor((pts @ _rot_z(yaw).T - [0.0, 0.0, scan.grid_lo[2]]) / scan.cell).astype(np.int64)
        k = base[:, 2]
        k_ok = (k >= 0) & (k < size[2])
        for start in range(0, len(off), 512):
            o = off[start:start + 512]
            i = base[None, :, 0] + o[:, None, 0]
            j = base[None, :, 1] + o[:, None, 1]
            ok = k_ok[None] & (i >= 0) & (i < size[0]) & (j >= 0) & (j < size[1])
            lin = (np.clip(i, 0, size[0] - 1) * size[1] + np.clip(j, 0, size[1] - 1)) * size[2] + np.clip(k, 0, size[2] - 1)[None]
            scores[iy, start:start + 512] = np.where(ok, flat[lin], config.truncate_m).mean(axis=1)
    order = np.argsort(scores, axis=None)
    picked: list[tuple[float, float, float, float]] = []
    for flat_index in order:
        iy, ixy = np.unravel_index(flat_index, scores.shape)
        yaw, (x, y) = float(yaws[iy]), cam_xy[ixy]
        if any(np.hypot(x - px, y - py) < 0.5 and abs((yaw - pyaw + np.pi) % (2 * np.pi) - np.pi) < np.radians(25)
               for _, pyaw, px, py in picked):
            continue
        picked.append((float(scores[iy, ixy]), yaw, float(x), float(y)))
        if len(picked) >= config.n_refine:
            break
    return picked


def _icp(points: np.ndarray, T: np.ndarray, scan: ScanSurface, config: RegistrationConfig, gate_m: float | None = None) -> tuple[np.ndarray, float]:
    """Robust point-to-plane ICP of ``points`` (source frame) starting at ``T`` (source -> world).

    Gauss-Newton steps with Huber weights; at each correspondence gate (``gate_m``, default
    ``icp_gate_m``, halved down to ``icp_final_gate_m``) it iterates until the step is below
    0.1 mm and 1e-4 rad or ``icp_iterations`` steps. Returns the transform and its score: the
    mean point-to-plane distance (m) of all points, capped at the last gate (a point without a
    match, or matched to a surface facing away, counts as the gate).
    """
    T = T.copy()
    gate = config.icp_gate_m if gate_m is None else gate_m
    gates = [gate]
    while gates[-1] > config.icp_final_gate_m * (1 + 1e-9):
        gates.append(max(config.icp_final_gate_m, gates[-1] / 2))
    for gate in gates:
        for _ in range(config.icp_iterations):
            world = transform_points(T, points)
            dist, idx = scan.tree.query(world, distance_upper_bound=gate)
            ok = np.isfinite(dist)
            if ok.sum() < 6:
                return T, np.inf
            p, q, n = world[ok], scan.samples[idx[ok]], scan.normals[idx[ok]]
            if config.front_faces_only:  # a surface seen from behind: the point went through a thin wall
                front = np.einsum("ij,ij->i", n, T[:3, 3] - q) > 0
                if front.sum() >= 0.3 * len(front):
                    p, q, n = p[front], q[front], n[front]
            r = np.einsum("ij,ij->i", n, p - q)
            a = np.abs(r)
            w = np.where(a <= config.huber_m, 1.0, config.huber_m / np.maximum(a, 1e-12))
            J = np.concatenate([np.cross(p, n), n], axis=1)  # d r / d(omega, t) for p -> p + omega x p + t
            H = (J * w[:, None]).T @ J + 1e-9 * np.eye(6)
            delta = -np.linalg.solve(H, (J * w[:, None]).T @ r)
            omega, t = delta[:3], delta[3:]
            angle = float(np.linalg.norm(omega))
            step = np.eye(4)
            if angle > 1e-12:
                k = omega / angle
                K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                step[:3, :3] = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
            step[:3, 3] = t
            T = step @ T
            if angle < 1e-4 and np.linalg.norm(t) < 1e-4:
                break
    # the score over all points: unmatched (or back-facing) points count as the gate
    world = transform_points(T, points)
    dist, idx = scan.tree.query(world, distance_upper_bound=gate)
    ok = np.isfinite(dist)
    r = np.full(len(points), gate)
    n = scan.normals[idx[ok]]
    r_ok = np.abs(np.einsum("ij,ij->i", n, world[ok] - scan.samples[idx[ok]]))
    if config.front_faces_only:
        r_ok = np.where(np.einsum("ij,ij->i", n, T[:3, 3] - scan.samples[idx[ok]]) > 0, r_ok, gate)
    r[ok] = np.minimum(r_ok, gate)
    return T, float(r.mean())


def register_cloud(points_camera: np.ndarray, scan: ScanSurface, config: RegistrationConfig = RegistrationConfig()) -> Registration:
    """Register background points (colour camera frame) to the scan (see the module docstring).

    Raises:
        RegistrationError: too few points, no floor, or a residual above the thresholds.
    """
    t0 = time.perf_counter()
    pts = voxel_downsample(np.asarray(points_camera, dtype=np.float64), config.voxel_m)
    if len(pts) < config.min_points:
        raise RegistrationError(
            f"camera-to-scan registration: only {len(pts)} background depth points ({config.voxel_m * 100:g} cm cubes), "
            f"{config.min_points} needed; the depth frames see too little of the room (give --cam2world FILE)"
        )
    rng = np.random.default_rng(config.seed)
    n_up, height_m, floor_in = fit_floor(pts, config)
    if (~floor_in).sum() < config.min_points // 5:
        raise RegistrationError(
            f"camera-to-scan registration: only {(~floor_in).sum()} background points off the floor "
            f"({config.min_points // 5} needed): the view shows too little besides the floor to place it in the scan "
            "(give --cam2world FILE)"
        )
    R0 = _floor_frame(n_up)
    levelled = pts @ R0.T + np.array([0.0, 0.0, height_m + scan.floor_z])
    off_floor = levelled[~floor_in]
    focus_src = off_floor if len(off_floor) >= 0.2 * config.n_search_points else levelled
    focus = focus_src[rng.choice(len(focus_src), size=min(config.n_search_points, len(focus_src)), replace=False)]
    hypotheses = _coarse_search(focus, height_m + scan.floor_z, scan, config)
    if not hypotheses:
        raise RegistrationError("camera-to-scan registration: the scan has no free space for a camera at "
                                f"{height_m:.2f} m above its floor (is the scan in metres?)")
    subset = pts if len(pts) <= config.n_icp_points else pts[rng.choice(len(pts), config.n_icp_points, replace=False)]
    solutions = []
    for score, yaw, x, y in hypotheses:
        T0 = np.eye(4)
        T0[:3, :3] = _rot_z(yaw) @ R0
        T0[:3, 3] = [x, y, height_m + scan.floor_z]
        T, cost = _icp(subset, T0, scan, config)
        solutions.append((cost, T, score))
        log.debug("registration hypothesis yaw %.0f deg at (%.2f, %.2f) m: coarse %.3f m -> ICP %.4f m",
                  np.degrees(yaw), x, y, score, cost)
    solutions.sort(key=lambda s: s[0])
    best_T, _ = _icp(pts, solutions[0][1], scan, config, gate_m=2 * config.icp_final_gate_m)
    check = _subset(pts, 3000, rng)
    structure = _subset(pts[~floor_in], 3000, rng)  # the floor matches any scan's floor: judged apart
    residual_m = float(np.median(scan.point_to_mesh_m(transform_points(best_T, check))))
    dist = scan.point_to_mesh_m(transform_points(best_T, structure))
    structure_m, inlier = float(np.median(dist)), float(np.mean(dist < config.inlier_m))
    runner_up = float("nan")
    for _, T, _ in solutions[1:]:
        moved = np.linalg.norm(T[:3, 3] - best_T[:3, 3]) > 0.1
        turned = np.degrees(_rotation_angle(T[:3, :3].T @ best_T[:3, :3])) > 5
        if moved or turned:
            runner_up = float(np.mean(scan.point_to_mesh_m(transform_points(T, structure)) < config.inlier_m))
            break
    seconds = time.perf_counter() - t0
    result = Registration(best_T, residual_m, structure_m, inlier, len(pts), len(structure), height_m, runner_up, seconds)
    if residual_m > config.max_residual_m or structure_m > config.max_residual_m or inlier < config.min_inlier_fraction:
        raise RegistrationError(
            f"camera-to-scan registration did not converge: median distance of the background to the scan "
            f"{100 * residual_m:.1f} cm, of the background off the floor {100 * structure_m:.1f} cm (at most "
            f"{100 * config.max_residual_m:g} cm accepted), {100 * inlier:.0f} % of the points off the floor within "
            f"{100 * config.inlier_m:g} cm (at least {100 * config.min_inlier_fraction:g} % needed); is the scan this "
            "room, in metres, covering the view? Otherwise give --cam2world FILE"
        )
    if runner_up >= inlier - config.ambiguity_margin:
        text = (f"a second camera pose, {100 * np.linalg.norm(T[:3, 3] - best_T[:3, 3]):.0f} cm / "
                f"{np.degrees(_rotation_angle(T[:3, :3].T @ best_T[:3, :3])):.0f} deg away, fits almost as well "
                f"({100 * runner_up:.0f} % vs {100 * inlier:.0f} % of the points off the floor within {100 * config.inlier_m:g} cm)")
        if not config.allow_ambiguous:
            raise RegistrationError(
                f"camera-to-scan registration is ambiguous: {text}; the room looks alike from both poses (symmetric, or "
                "a person standing still hides what tells them apart). Give --cam2world FILE, or a capture whose first "
                "frames show more of the room"
            )
        log.warning("camera-to-scan registration: %s: the view may be ambiguous; check the cam2world", text)
    log.info("camera-to-scan registration: residual %.1f mm (median point-to-scan; off the floor %.1f mm, %.0f %% within "
             "%.0f cm), camera %.2f m above the floor, %d points, %.1f s", 1000 * residual_m, 1000 * structure_m,
             100 * inlier, 100 * config.inlier_m, height_m, len(pts), seconds)
    return result


def _subset(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]


def _rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def register_depth(
    read_depth: Callable[[int], np.ndarray],
    n_frames: int,
    calibration: KinectCalibration,
    vertices: np.ndarray,
    faces: np.ndarray,
    config: RegistrationConfig = RegistrationConfig(),
    exclude: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> Registration:
    """``T_world_camera`` of a static camera from its depth frames and the scan.

    Args:
        read_depth: frame index -> ``(H_d, W_d)`` depth, metres (0 = no measurement).
        n_frames: frames in the recording.
        calibration: colour/depth intrinsics and ``T_color_depth``.
        vertices, faces: the scan (world frame, z up, metres).
        exclude: per-frame pixels to leave out of the background (the person), see
            :func:`background_depth`.

    Raises:
        RegistrationError: the frames cannot be registered (message says why).
    """
    depth = background_depth(read_depth, n_frames, config, exclude)
    cloud = depth_cloud(depth, calibration)
    scan = ScanSurface(vertices, faces, config)
    return register_cloud(cloud, scan, config)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """``(translation_m, rotation_deg)`` between two ``T_world_camera``."""
    t = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return t, float(np.degrees(_rotation_angle(T_est[:3, :3].T @ T_true[:3, :3])))


__all__ = [
    "Registration",
    "RegistrationConfig",
    "RegistrationError",
    "ScanSurface",
    "background_depth",
    "default_config",
    "depth_cloud",
    "fit_floor",
    "point_normals",
    "pose_error",
    "register_cloud",
    "register_depth",
    "scan_floor_z",
    "voxel_downsample",
]
