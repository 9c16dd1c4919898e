"""Signed distance grids of scenes in the PROX format, with differentiable lookup.

Grid layout (PROX): ``grid[i, j, k]`` is the signed distance (metres, negative inside)
at the node ``min + (i, j, k) * (max - min) / (dim - 1)`` of the world frame; nodes span
the box [min, max] exactly (``align_corners=True``), so voxels may be anisotropic.
On disk: ``<name>.json`` ``{"min": [3], "max": [3], "dim": D}``, ``<name>_sdf.npy``
(D^3 float32, stored (D, D, D) here; flat files are accepted) and optionally
``<name>_normals.npy`` (D^3 x 3).

How :func:`build_sdf` computes the grid
---------------------------------------
*Unsigned distance* (exact near the surface, bounded error far away):

1. Triangles are split by longest-edge bisection until no edge exceeds 16 voxels
   (this bounds the bounding-box work of step 2; distances are unchanged).
2. Band: for every (sub)triangle, the exact point-triangle distance (Ericson's Voronoi
   region test, float64) is evaluated at all nodes in its bounding box grown by the band
   width ``B = max(band_voxels * h_min, |h| / 2)`` (h = the voxel sides; nodes farther
   than B from the triangle's plane are skipped first) and min-reduced into the grid,
   keeping the argmin triangle. Every node closer than B to the surface gets its *exact*
   distance: its nearest triangle's grown box contains it.
3. Far field (nodes at distance >= B): a Euclidean distance transform of the band mask
   gives each far node p its closest band node q, and p takes the exact distance (float32,
   relative to the grid origin: ~1e-7 of the box size) to q's nearest triangle:
   ``d_true <= d_grid < d_true + sqrt(3) * h_max``
   (``info["far_error_bound_m"]``). Then closest-triangle propagation (each far node
   tries its 6 neighbours' triangles, repeated from the nodes that changed, up to 16
   sweeps) removes nearly all of that error: on the demo room at dim 128, 99.98 % of
   5000 sampled nodes match brute force to 1e-5 m and the worst is 0.05 mm (tests check
   a primitive room).

*Sign* (robust for open, overlapping and non-manifold meshes): exact axis-aligned ray
casting along the grid lines. For each of the 3 axes, every grid line is intersected
with all triangles (2-D point-in-triangle on the projection, float64; lines are offset by
~1e-4 voxel to avoid hitting edges exactly) and the crossings are counted from both
ends of the line, giving 6 estimates per node. ``sign_method="winding"`` (default) sums
signed crossings (+1 entering, -1 leaving an outward-oriented surface): a node votes
"inside" when the winding number is >= 1, which is correct inside overlapping closed
parts (furniture made of intersecting boxes) where parity fails. ``"parity"`` counts
crossings and votes inside when odd; it ignores face orientation. A node is inside when
at least 4 of the 6 votes say so, so a hole (missing face) or a miscounted crossing
only flips the votes of rays passing through it. Surfaces that bound no volume (a single
scanned floor sheet) have no inside: points below such a floor come out positive.

Normals are the normalised central-difference gradient of the grid (zero where the
gradient vanishes).

Lookup (:meth:`SceneSDF.query`, torch, differentiable w.r.t. the points): trilinear
interpolation with ``grid_sample(align_corners=True)``. ``grid_sample`` reads the last
coordinate dimension as (x -> W, y -> H, z -> D) of a (N, C, D, H, W) input; the grid is
stored [x, y, z] like PROX, so the normalised coordinates are reordered to [z, y, x] as
PROX does. Points outside the box get the value at the nearest box point plus the
distance to the box (1-Lipschitz continuation; the gradient there points away from the
box) and the normal of that border point.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.paths import cache_dir
from lemo_phys.scene.mesh import SceneMesh
from lemo_phys.utils.atomic import write_bytes, write_json
from lemo_phys.utils.hashing import hash_arrays

if TYPE_CHECKING:
    import torch
    import trimesh

log = logging.getLogger(__name__)

SignMethod = Literal["winding", "parity"]
SIGN_METHODS: tuple[str, ...] = ("winding", "parity")

#: Bump when the grid values the builder produces change (invalidates caches).
SDF_ALGO_VERSION = 1
#: Sub-triangle longest edge, in voxels (band work vs. bounding-box waste).
SUBDIVIDE_VOXELS = 16.0
#: (triangle, node) pairs evaluated per vectorised chunk.
PAIR_CHUNK = 1_000_000
#: Maximum closest-triangle propagation sweeps over the far field (each: 6 directions).
PROPAGATION_PASSES = 16
#: Far-field nodes per vectorised chunk.
NODE_CHUNK = 1_000_000
#: Line offsets (fractions of a voxel) for the sign rays of each axis, (u, v) per axis.
_RAY_JITTER = ((1.31e-4, 2.17e-4), (1.73e-4, 1.19e-4), (2.03e-4, 1.57e-4))
#: Votes (out of 6) needed to call a node inside.
INSIDE_VOTES = 4
#: torch intra-op threads while building. The kernels run on many ~1e5-element chunks;
#: on the 2-core dev machine, shared with other jobs, 1 thread was 2.6x faster than 2
#: (OpenMP threads stall when a core is busy). Restored afterwards.
BUILD_TORCH_THREADS = 1


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# ---------------------------------------------------------------------- container
@dataclass(eq=False)
class SceneSDF:
    """A signed distance grid (PROX layout, see module docstring).

    Attributes:
        grid: (D, D, D) float32 signed distance in metres, indexed [x, y, z].
        min: (3,) world position of node [0, 0, 0], metres.
        max: (3,) world position of node [D-1, D-1, D-1], metres.
        normals: optional (D, D, D, 3) float32 unit gradient of ``grid``.
        info: build parameters, timings and the stated far-field error bound.
    """

    grid: np.ndarray
    min: np.ndarray
    max: np.ndarray
    normals: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)
    _torch: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = field(
        default_factory=dict, init=False, repr=False
    )

    def __post_init__(self) -> None:
        self.grid = np.ascontiguousarray(self.grid, dtype=np.float32)
        self.min = np.asarray(self.min, dtype=np.float64).reshape(3)
        self.max = np.asarray(self.max, dtype=np.float64).reshape(3)
        d = self.grid.shape[0]
        if self.grid.ndim != 3 or self.grid.shape != (d, d, d) or d < 2:
            raise ValueError(f"SDF grid must have shape (D, D, D) with D >= 2, got {self.grid.shape}")
        if not (self.max > self.min).all():
            raise ValueError(f"SDF box must have min < max, got {self.min} .. {self.max}")
        if self.normals is not None:
            self.normals = np.ascontiguousarray(self.normals, dtype=np.float32)
            if self.normals.shape != (d, d, d, 3):
                raise ValueError(f"SDF normals must have shape ({d}, {d}, {d}, 3), got {self.normals.shape}")

    @property
    def dim(self) -> int:
        """Nodes per axis D."""
        return int(self.grid.shape[0])

    @property
    def spacing(self) -> np.ndarray:
        """(3,) node spacing per axis, metres."""
        return (self.max - self.min) / (self.dim - 1)

    def node_positions(self, axis: int) -> np.ndarray:
        """(D,) world coordinates of the nodes along ``axis`` (0=x, 1=y, 2=z), metres."""
        return self.min[axis] + np.arange(self.dim) * self.spacing[axis]

    def ensure_normals(self) -> np.ndarray:
        """The normal grid, computing it from the SDF gradient if absent."""
        if self.normals is None:
            self.normals = grid_normals(self.grid, self.spacing)
        return self.normals

    # ------------------------------------------------------------------ torch query
    def _tensors(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        import torch

        key = (dtype, device)
        if key not in self._torch:
            grid_t = torch.as_tensor(self.grid, dtype=dtype, device=device)[None, None]  # (1,1,Dx,Dy,Dz)
            normals_t = torch.as_tensor(self.ensure_normals(), dtype=dtype, device=device)
            normals_t = normals_t.permute(3, 0, 1, 2)[None].contiguous()  # (1,3,Dx,Dy,Dz)
            self._torch[key] = (grid_t, normals_t)
        return self._torch[key]

    def _grid_coords(self, points: torch.Tensor):
        """Flattened points, their distance to the grid box and ``grid_sample`` coordinates."""
        import torch

        if points.shape[-1] != 3:
            raise ValueError(f"SDF query points must have shape (..., 3), got {tuple(points.shape)}")
        dtype = points.dtype if points.dtype in (torch.float32, torch.float64) else torch.float32
        pts = points.to(dtype).reshape(-1, 3)
        lo = torch.as_tensor(self.min, dtype=dtype, device=pts.device)
        hi = torch.as_tensor(self.max, dtype=dtype, device=pts.device)
        inside_box = torch.maximum(torch.minimum(pts, hi), lo)
        offset = pts - inside_box
        sq = (offset * offset).sum(dim=-1)
        positive = sq > 0
        dist_to_box = torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))), torch.zeros_like(sq))
        unit = (inside_box - lo) / (hi - lo) * 2.0 - 1.0
        # grid stored [x, y, z] -> grid_sample dims (D=x, H=y, W=z): coordinates (z, y, x)
        coords = unit[:, [2, 1, 0]].view(1, -1, 1, 1, 3)
        return pts, dist_to_box, coords

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance at world ``points`` ``(..., 3)`` (metres, negative inside): the first
        output of :meth:`query` without the normals, at a third of the cost; differentiable."""
        import torch.nn.functional as F

        pts, dist_to_box, coords = self._grid_coords(points)
        grid_t, _ = self._tensors(pts.dtype, pts.device)
        sdf = F.grid_sample(grid_t, coords, mode="bilinear", padding_mode="border", align_corners=True)
        return (sdf.view(-1) + dist_to_box).view(points.shape[:-1])

    def query(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distance and unit normal at world ``points``; differentiable w.r.t. points.

        Args:
            points: (..., 3) world positions, metres (float32 or float64, any device).

        Returns:
            sdf: (...) signed distance, metres (negative inside).
            normals: (..., 3) unit outward normals (interpolated normal grid, renormalised;
                zero where undefined). Outside the box: the border node values plus the
                distance to the box, and the border normal.
        """
        import torch
        import torch.nn.functional as F

        pts, dist_to_box, coords = self._grid_coords(points)
        grid_t, normals_t = self._tensors(pts.dtype, pts.device)
        sdf = F.grid_sample(grid_t, coords, mode="bilinear", padding_mode="border", align_corners=True)
        sdf = sdf.view(-1) + dist_to_box
        nrm = F.grid_sample(normals_t, coords, mode="bilinear", padding_mode="border", align_corners=True)
        nrm = nrm.view(3, -1).transpose(0, 1)
        length = nrm.norm(dim=-1, keepdim=True)
        nrm = torch.where(length > 1e-8, nrm / length.clamp_min(1e-8), torch.zeros_like(nrm))
        return sdf.view(points.shape[:-1]), nrm.view(*points.shape[:-1], 3)

    # ------------------------------------------------------------------ numpy query
    def query_numpy(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Non-differentiable :meth:`query` for numpy (..., 3) points; float64 results."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape[-1] != 3:
            raise ValueError(f"SDF query points must have shape (..., 3), got {pts.shape}")
        flat = pts.reshape(-1, 3)
        q = np.clip(flat, self.min, self.max)
        dist_to_box = np.linalg.norm(flat - q, axis=1)
        sdf = _trilinear(self.grid, self.min, self.spacing, q) + dist_to_box
        nrm = _trilinear(self.ensure_normals(), self.min, self.spacing, q)
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = np.where(length > 1e-8, nrm / np.maximum(length, 1e-8), 0.0)
        return sdf.reshape(pts.shape[:-1]), nrm.reshape(pts.shape)

    # ------------------------------------------------------------------ files
    def save_prox(self, directory: str | Path, name: str) -> Path:
        """Write ``<name>.json``, ``<name>_sdf.npy`` (+ ``<name>_normals.npy``) atomically.

        The JSON is written last, so a reader that finds it finds complete arrays.
        Returns the JSON path.
        """
        directory = Path(directory)
        write_bytes(directory / f"{name}_sdf.npy", _npy_bytes(self.grid))
        if self.normals is not None:
            write_bytes(directory / f"{name}_normals.npy", _npy_bytes(self.normals))
        meta = {"min": self.min.tolist(), "max": self.max.tolist(), "dim": self.dim}
        extra = {k: v for k, v in self.info.items() if k not in meta and _jsonable(v)}
        if extra:
            meta["lemo_phys"] = extra
        return write_json(directory / f"{name}.json", meta)


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _trilinear(values: np.ndarray, lo: np.ndarray, spacing: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of (D, D, D[, C]) ``values`` at (N, 3) points inside the box."""
    d = values.shape[0]
    f = (q - lo) / spacing
    i0 = np.clip(np.floor(f).astype(np.int64), 0, d - 2)
    t = np.clip(f - i0, 0.0, 1.0)
    out = 0.0
    for dx in (0, 1):
        wx = t[:, 0] if dx else 1.0 - t[:, 0]
        for dy in (0, 1):
            wy = t[:, 1] if dy else 1.0 - t[:, 1]
            for dz in (0, 1):
                wz = t[:, 2] if dz else 1.0 - t[:, 2]
                w = wx * wy * wz
                v = values[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz].astype(np.float64)
                out = out + (w[:, None] * v if v.ndim == 2 else w * v)
    return np.asarray(out)


def grid_normals(grid: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """(D, D, D, 3) float32 unit central-difference gradient of ``grid`` (zero where flat)."""
    grads = np.gradient(grid.astype(np.float32), *[float(s) for s in spacing])
    g = np.stack(grads, axis=-1)
    length = np.linalg.norm(g, axis=-1, keepdims=True)
    np.divide(g, length, out=g, where=length > 1e-12)
    g[np.broadcast_to(length <= 1e-12, g.shape)] = 0.0
    return g.astype(np.float32)


def load_prox(directory: str | Path, name: str) -> SceneSDF:
    """Read a PROX SDF: ``<name>.json`` + ``<name>_sdf.npy`` (+ optional ``<name>_normals.npy``).

    The npy may be flat (D^3,) or (D, D, D); normals flat (D^3, 3) or (D, D, D, 3).
    """
    directory = Path(directory)
    json_path = directory / f"{name}.json"
    sdf_path = directory / f"{name}_sdf.npy"
    if not json_path.is_file():
        raise InputFileError(f"{json_path}: no such SDF description file")
    try:
        meta = json.loads(json_path.read_text(encoding="utf-8"))
        lo = np.asarray(meta["min"], dtype=np.float64).reshape(3)
        hi = np.asarray(meta["max"], dtype=np.float64).reshape(3)
        dim = int(meta["dim"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputFileError(f"{json_path}: expected JSON with 'min' [3], 'max' [3] and 'dim' ({exc})") from exc
    if dim < 2 or not np.isfinite(lo).all() or not np.isfinite(hi).all() or not (hi > lo).all():
        raise InputFileError(f"{json_path}: invalid SDF box min={lo.tolist()} max={hi.tolist()} dim={dim}")
    grid = _load_npy(sdf_path, dim**3, (dim, dim, dim))
    normals = None
    normals_path = directory / f"{name}_normals.npy"
    if normals_path.is_file():
        normals = _load_npy(normals_path, 3 * dim**3, (dim, dim, dim, 3))
    info = meta.get("lemo_phys", {}) if isinstance(meta.get("lemo_phys"), dict) else {}
    try:
        return SceneSDF(grid, lo, hi, normals, dict(info))
    except ValueError as exc:
        raise InputFileError(f"{json_path}: {exc}") from exc


def _load_npy(path: Path, size: int, shape: tuple[int, ...]) -> np.ndarray:
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputFileError(f"{path}: cannot read npy ({exc})") from exc
    if arr.size != size:
        raise InputFileError(f"{path}: expected {size} values for shape {shape}, got {arr.size} (shape {arr.shape})")
    arr = arr.reshape(shape).astype(np.float32, copy=False)
    if not np.isfinite(arr).all():
        raise InputFileError(f"{path}: contains NaN or infinite values")
    return arr


# ---------------------------------------------------------------------- geometry kernels
def point_triangle_distance(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, dtype: type = np.float64
) -> np.ndarray:
    """Exact Euclidean distance (N,) from points p (N, 3) to triangles (a, b, c) (N, 3 each).

    Ericson, Real-Time Collision Detection, 5.1.5 (Voronoi-region test), evaluated in
    ``dtype`` (float64 default) with torch on the CPU (about 2.5x faster than the numpy
    equivalent, single-threaded). Triangles must not be degenerate (zero area).
    """
    import torch

    with torch.no_grad():
        tp, ta, tb, tc = (torch.from_numpy(np.ascontiguousarray(x, dtype=dtype)) for x in (p, a, b, c))
        return _point_triangle_distance_torch(tp, ta, tb, tc).numpy().astype(np.float64)


def _point_triangle_distance_torch(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    import torch

    ab = b - a
    ac = c - a
    ap = p - a
    bp = p - b
    cp = p - c
    d1 = (ab * ap).sum(1)
    d2 = (ac * ap).sum(1)
    d3 = (ab * bp).sum(1)
    d4 = (ac * bp).sum(1)
    d5 = (ab * cp).sum(1)
    d6 = (ac * cp).sum(1)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    denom = 1.0 / (va + vb + vc)
    s = vb * denom  # face region: closest = a + s * ab + t * ac
    t = vc * denom
    # regions in reverse priority, so that earlier ones (vertices, then edges) win
    d43, d56 = d4 - d3, d5 - d6
    m = (va <= 0) & (d43 >= 0) & (d56 >= 0)  # edge BC
    w = d43 / (d43 + d56)
    s, t = torch.where(m, 1.0 - w, s), torch.where(m, w, t)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)  # edge AC
    s, t = torch.where(m, 0.0, s), torch.where(m, d2 / (d2 - d6), t)
    m = (d6 >= 0) & (d5 <= d6)  # vertex C
    s, t = torch.where(m, 0.0, s), torch.where(m, 1.0, t)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)  # edge AB
    s, t = torch.where(m, d1 / (d1 - d3), s), torch.where(m, 0.0, t)
    m = (d3 >= 0) & (d4 <= d3)  # vertex B
    s, t = torch.where(m, 1.0, s), torch.where(m, 0.0, t)
    m = (d1 <= 0) & (d2 <= 0)  # vertex A
    s, t = torch.where(m, 0.0, s), torch.where(m, 0.0, t)
    # keep the point on the triangle even when rounding misclassifies a sliver, so the
    # result never underestimates the distance (and never is NaN)
    s = torch.nan_to_num(s, nan=0.0, posinf=1.0, neginf=0.0).clamp(0.0, 1.0)
    t = torch.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0).clamp(0.0, 1.0)
    t = torch.minimum(t, 1.0 - s)
    closest = a + s[:, None] * ab + t[:, None] * ac
    return (p - closest).norm(dim=1)


def subdivide_triangles(tri: np.ndarray, max_edge: float) -> np.ndarray:
    """Longest-edge bisection of (T, 3, 3) triangles until every edge is <= ``max_edge``."""
    done: list[np.ndarray] = []
    todo = tri
    for _ in range(64):
        edges = np.stack(
            [
                np.linalg.norm(todo[:, 1] - todo[:, 0], axis=1),
                np.linalg.norm(todo[:, 2] - todo[:, 1], axis=1),
                np.linalg.norm(todo[:, 0] - todo[:, 2], axis=1),
            ],
            axis=1,
        )
        long_ = edges.max(axis=1) > max_edge
        done.append(todo[~long_])
        todo = todo[long_]
        if len(todo) == 0:
            break
        k = edges[long_].argmax(axis=1)  # edge k joins corner k and corner (k+1)%3
        rows = np.arange(len(todo))
        p0 = todo[rows, k]
        p1 = todo[rows, (k + 1) % 3]
        p2 = todo[rows, (k + 2) % 3]
        mid = 0.5 * (p0 + p1)
        todo = np.concatenate([np.stack([p0, mid, p2], axis=1), np.stack([mid, p1, p2], axis=1)])
    else:
        raise ValueError("triangle subdivision did not converge (degenerate input?)")
    return np.concatenate(done)


def _ragged_ranges(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, local) for a ragged expansion: owner i repeated counts[i] times, local 0..counts[i]-1."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(starts, counts)
    return owner, local


def _chunks_by_count(counts: np.ndarray, limit: int) -> Iterator[slice]:
    """Consecutive slices whose summed counts stay near ``limit`` (at least one item each)."""
    cum = np.cumsum(counts)
    start = 0
    n = len(counts)
    while start < n:
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + limit, side="right"))
        stop = max(stop, start + 1)
        yield slice(start, min(stop, n))
        start = stop


# ---------------------------------------------------------------------- unsigned distance
def _band_distance(
    tri: np.ndarray,
    lo: np.ndarray,
    spacing: np.ndarray,
    dim: int,
    band: float,
    out: np.ndarray,
    nearest: np.ndarray,
) -> int:
    """Exact distances < ``band`` min-reduced into flat ``out`` (D^3,), the argmin triangle
    into ``nearest`` (D^3,); returns the number of (triangle, node) pairs evaluated."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    i0 = np.clip(np.ceil((tri.min(axis=1) - band - lo) / spacing), 0, dim - 1).astype(np.int64)
    i1 = np.clip(np.floor((tri.max(axis=1) + band - lo) / spacing), 0, dim - 1).astype(np.int64)
    n = np.maximum(i1 - i0 + 1, 0)
    counts = n.prod(axis=1)
    evaluated = 0
    for sl in _chunks_by_count(counts, PAIR_CHUNK):
        owner, local = _ragged_ranges(counts[sl])
        if len(owner) == 0:
            continue
        nn = n[sl][owner]
        rem, iz = np.divmod(local, nn[:, 2])
        ix, iy = np.divmod(rem, nn[:, 1])
        idx = i0[sl][owner] + np.stack([ix, iy, iz], axis=1)
        p = lo + idx * spacing
        plane = np.abs(np.einsum("ij,ij->i", p - a[sl][owner], normal[sl][owner]))
        keep = plane < band
        p, idx, owner = p[keep], idx[keep], owner[keep]
        d = point_triangle_distance(p, a[sl][owner], b[sl][owner], c[sl][owner])
        near = d < band
        flat = (idx[near, 0] * dim + idx[near, 1]) * dim + idx[near, 2]
        d, owner = d[near], owner[near] + sl.start
        np.minimum.at(out, flat, d)
        won = d == out[flat]
        nearest[flat[won]] = owner[won]
        evaluated += len(near)
    return evaluated


def _far_distance(
    tri: np.ndarray,
    lo: np.ndarray,
    spacing: np.ndarray,
    dim: int,
    band: float,
    dist: np.ndarray,
    nearest: np.ndarray,
    passes: int,
) -> int:
    """Fill the nodes of flat ``dist`` that are >= ``band`` from the surface; returns their count.

    Each far node p first takes the exact distance to the nearest triangle of its closest
    band node q (Euclidean distance transform). Since dist(p, T_q) <= |p - q| + d(q) and
    some band node lies within d(p) - B + h*sqrt(3) of p, d(p) <= result < d(p) + h*sqrt(3).
    Then ``passes`` sweeps let every far node try the nearest triangles of its 6
    neighbours where they differ from its own (closest-triangle propagation), which
    removes most of the remaining error near Voronoi boundaries.
    """
    from scipy.ndimage import distance_transform_edt

    in_band = (dist < band).reshape(dim, dim, dim)
    if not in_band.any():
        raise OptionError("build_sdf: no grid node lies near the surface (dim too small?)")
    far = np.flatnonzero(~in_band.reshape(-1))
    if len(far) == 0:
        return 0
    indices = distance_transform_edt(~in_band, sampling=spacing, return_distances=False, return_indices=True)
    source = np.ravel_multi_index(tuple(indices.reshape(3, -1)[:, far]), (dim, dim, dim))
    del indices
    nearest[far] = nearest[source]
    del source
    tri_rel = (tri - lo).astype(np.float32)  # far field in float32, relative to the grid origin
    for start in range(0, len(far), NODE_CHUNK):
        flat = far[start : start + NODE_CHUNK]
        dist[flat] = _node_triangle_distance(flat, nearest[flat], tri_rel, lo, spacing, dim)
    far_mask = ~in_band
    # sweep 1: every far node against all 6 neighbours (whole-grid slices)
    updated = np.zeros((dim, dim, dim), dtype=bool)
    for axis in range(3):
        for step in (1, -1):
            _propagate_dense(dist, nearest, far_mask, updated, tri_rel, lo, spacing, dim, axis, step)
    # later sweeps: only the neighbours of nodes that changed in the previous sweep
    dirty = np.flatnonzero(updated)
    for _ in range(passes - 1):
        if len(dirty) == 0:
            break
        dirty = _propagate_sparse(dirty, dist, nearest, far_mask.reshape(-1), tri_rel, lo, spacing, dim)
    return len(far)


def _node_triangle_distance(
    flat: np.ndarray, tri_ids: np.ndarray, tri_rel: np.ndarray, lo: np.ndarray, spacing: np.ndarray, dim: int
) -> np.ndarray:
    """Distances (N,) from grid nodes (flat indices) to triangles ``tri_rel[tri_ids]``.

    ``tri_rel`` holds the triangles relative to the grid origin ``lo`` in float32: the far
    field is computed in float32 (2x faster; errors ~1e-7 of the box size, below the
    float32 grid's own rounding), the band in float64.
    """
    rem, iz = np.divmod(flat, dim)
    ix, iy = np.divmod(rem, dim)
    p = (np.stack([ix, iy, iz], axis=1) * spacing).astype(np.float32)
    t = tri_rel[tri_ids]
    return point_triangle_distance(p, t[:, 0], t[:, 1], t[:, 2], dtype=np.float32)


def _propagate_dense(
    dist: np.ndarray,
    nearest: np.ndarray,
    far_mask: np.ndarray,
    updated: np.ndarray,
    tri_rel: np.ndarray,
    lo: np.ndarray,
    spacing: np.ndarray,
    dim: int,
    axis: int,
    step: int,
) -> None:
    """Far nodes try the nearest triangle of their neighbour at +step along ``axis``
    (where it differs from their own); improved nodes are marked in ``updated``."""
    ids = nearest.reshape(dim, dim, dim)
    target = [slice(None)] * 3
    neighbour = [slice(None)] * 3
    target[axis] = slice(0, dim - 1) if step == 1 else slice(1, dim)
    neighbour[axis] = slice(1, dim) if step == 1 else slice(0, dim - 1)
    tgt, nbr = tuple(target), tuple(neighbour)
    try_it = far_mask[tgt] & (ids[nbr] != ids[tgt])
    if not try_it.any():
        return
    coords = np.stack(np.nonzero(try_it), axis=1)
    if step == -1:
        coords[:, axis] += 1  # target slice starts at 1
    flat = np.ravel_multi_index(tuple(coords.T), (dim, dim, dim))
    stride = dim ** (2 - axis)
    cand = nearest[flat + step * stride]
    _try_candidates(flat, cand, dist, nearest, tri_rel, lo, spacing, dim, updated.reshape(-1))


def _propagate_sparse(
    dirty: np.ndarray,
    dist: np.ndarray,
    nearest: np.ndarray,
    far_flat: np.ndarray,
    tri_rel: np.ndarray,
    lo: np.ndarray,
    spacing: np.ndarray,
    dim: int,
) -> np.ndarray:
    """One sweep from the changed nodes ``dirty`` (flat) to their 6 neighbours; returns
    the flat indices improved in this sweep."""
    updated = np.zeros(dim**3, dtype=bool)
    coords = np.stack(np.unravel_index(dirty, (dim, dim, dim)), axis=1)
    for axis in range(3):
        stride = dim ** (2 - axis)
        for step in (1, -1):
            ok = (coords[:, axis] + step >= 0) & (coords[:, axis] + step < dim)
            source = dirty[ok]
            target = source + step * stride
            keep = far_flat[target] & (nearest[source] != nearest[target])
            if keep.any():
                _try_candidates(target[keep], nearest[source[keep]], dist, nearest, tri_rel, lo, spacing, dim, updated)
    return np.flatnonzero(updated)


def _try_candidates(
    flat: np.ndarray,
    cand: np.ndarray,
    dist: np.ndarray,
    nearest: np.ndarray,
    tri_rel: np.ndarray,
    lo: np.ndarray,
    spacing: np.ndarray,
    dim: int,
    updated: np.ndarray,
) -> None:
    """Give nodes ``flat`` triangle ``cand`` where it is closer; mark them in ``updated``."""
    d = _node_triangle_distance(flat, cand, tri_rel, lo, spacing, dim)
    better = d < dist[flat]
    if not better.any():
        return
    flat, d, cand = flat[better], d[better], cand[better]
    # a node may be offered several candidates in one call: keep its closest
    order = np.lexsort((d, flat))
    first = np.ones(len(order), dtype=bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    pick = order[first]
    dist[flat[pick]] = d[pick]
    nearest[flat[pick]] = cand[pick]
    updated[flat[pick]] = True


# ---------------------------------------------------------------------- sign
def _inside_votes(
    tri: np.ndarray, lo: np.ndarray, spacing: np.ndarray, dim: int, method: str
) -> np.ndarray:
    """(D, D, D) uint8 count (0..6) of ray estimates that call each node inside."""
    votes = np.zeros((dim, dim, dim), dtype=np.uint8)
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        jitter = np.array(_RAY_JITTER[axis])
        p2 = tri[:, :, [u, v]]  # (T, 3, 2)
        e01 = p2[:, 1] - p2[:, 0]
        e02 = p2[:, 2] - p2[:, 0]
        area2 = e01[:, 0] * e02[:, 1] - e01[:, 1] * e02[:, 0]
        scale = np.abs(e01).max(axis=1) * np.abs(e02).max(axis=1)
        keep = np.abs(area2) > 1e-12 * np.maximum(scale, 1e-30)
        t2, t3, area2 = p2[keep], tri[keep], area2[keep]
        lo_uv = lo[[u, v]]
        h_uv = spacing[[u, v]]
        j0 = np.clip(np.ceil((t2.min(axis=1) - lo_uv) / h_uv - jitter), 0, dim - 1).astype(np.int64)
        j1 = np.clip(np.floor((t2.max(axis=1) - lo_uv) / h_uv - jitter), -1, dim - 1).astype(np.int64)
        n = np.maximum(j1 - j0 + 1, 0)
        counts = n[:, 0] * n[:, 1]
        acc = np.zeros(dim * dim * (dim + 1), dtype=np.int32)
        for sl in _chunks_by_count(counts, PAIR_CHUNK):
            owner, local = _ragged_ranges(counts[sl])
            if len(owner) == 0:
                continue
            jj_, kk_ = np.divmod(local, n[sl][owner, 1])
            jj = j0[sl][owner, 0] + jj_
            kk = j0[sl][owner, 1] + kk_
            q = lo_uv + (np.stack([jj, kk], axis=1) + jitter) * h_uv
            tt = t2[sl][owner]
            ar = area2[sl][owner]
            # edge functions: e_k = cross(P_{k+1} - P_k, Q - P_k); w_{k+2} = e_k / area2
            e = [
                (tt[:, (k + 1) % 3, 0] - tt[:, k, 0]) * (q[:, 1] - tt[:, k, 1])
                - (tt[:, (k + 1) % 3, 1] - tt[:, k, 1]) * (q[:, 0] - tt[:, k, 0])
                for k in range(3)
            ]
            sgn = np.sign(ar)
            hit = (e[0] * sgn >= 0) & (e[1] * sgn >= 0) & (e[2] * sgn >= 0)
            if not hit.any():
                continue
            w2, w0, w1 = (e[0][hit] / ar[hit], e[1][hit] / ar[hit], e[2][hit] / ar[hit])
            t3h = t3[sl][owner[hit]]
            t_axis = w0 * t3h[:, 0, axis] + w1 * t3h[:, 1, axis] + w2 * t3h[:, 2, axis]
            first = np.clip(np.floor((t_axis - lo[axis]) / spacing[axis]).astype(np.int64) + 1, 0, dim)
            step = -sgn[hit].astype(np.int32) if method == "winding" else np.ones(int(hit.sum()), np.int32)
            np.add.at(acc, (jj[hit] * dim + kk[hit]) * (dim + 1) + first, step)
        acc3 = acc.reshape(dim, dim, dim + 1)
        from_lo = np.cumsum(acc3, axis=2, dtype=np.int32)[:, :, :dim]  # crossings before each node
        total = acc3.sum(axis=2, dtype=np.int32)[:, :, None]
        if method == "winding":
            inside_lo = from_lo >= 1
            inside_hi = (from_lo - total) >= 1
        else:
            inside_lo = (from_lo % 2) == 1
            inside_hi = ((total - from_lo) % 2) == 1
        # array dims are (u, v, axis) -> reorder to (x, y, z)
        order = np.argsort([u, v, axis])
        votes += inside_lo.transpose(order).astype(np.uint8)
        votes += inside_hi.transpose(order).astype(np.uint8)
    return votes


# ---------------------------------------------------------------------- builder
def _triangles_of(mesh: SceneMesh | trimesh.Trimesh | tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(F, 3, 3) float64 triangles of a SceneMesh, a trimesh.Trimesh or a (vertices, faces) pair."""
    if isinstance(mesh, SceneMesh):
        return mesh.triangles
    if isinstance(mesh, tuple) and len(mesh) == 2:
        vertices, faces = (np.asarray(x) for x in mesh)
        return SceneMesh(vertices, faces, np.zeros(len(faces), np.int64), ("mesh",)).triangles
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    raise TypeError(f"build_sdf needs a SceneMesh, trimesh.Trimesh or (vertices, faces), got {type(mesh).__name__}")


def build_sdf(
    mesh: SceneMesh | trimesh.Trimesh | tuple[np.ndarray, np.ndarray],
    dim: int = 128,
    padding: float = 0.2,
    sign_method: SignMethod = "winding",
    normals: bool = True,
    band_voxels: float = 2.0,
) -> SceneSDF:
    """Signed distance grid of ``mesh`` (see the module docstring for the method).

    Args:
        mesh: SceneMesh (or trimesh.Trimesh, or (vertices, faces)), world frame, metres.
        dim: nodes per axis D (grid D^3).
        padding: margin (m) added around the mesh bounds on every side.
        sign_method: 'winding' (signed crossings, default) or 'parity'.
        normals: also compute the (D, D, D, 3) normal grid.
        band_voxels: width of the exact band, in voxels (largest side).

    Returns:
        A :class:`SceneSDF`; ``info`` holds timings and ``far_error_bound_m``.
    """
    if dim < 4 or dim > 1024:
        raise OptionError(f"SDF dim must be in 4..1024, got {dim}")
    if not np.isfinite(padding) or padding < 0:
        raise OptionError(f"SDF padding must be >= 0 metres, got {padding}")
    if sign_method not in SIGN_METHODS:
        raise OptionError(f"sign_method must be one of {SIGN_METHODS}, got {sign_method!r}")
    t_start = time.perf_counter()
    tri = _triangles_of(mesh)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    extent = float((tri.reshape(-1, 3).max(axis=0) - tri.reshape(-1, 3).min(axis=0)).max())
    tri = tri[area2 > 1e-12 * max(extent, 1e-9) ** 2]
    if len(tri) == 0:
        raise InputFileError("build_sdf: the mesh has no non-degenerate triangles")
    pts = tri.reshape(-1, 3)
    lo = pts.min(axis=0) - padding
    hi = pts.max(axis=0) + padding
    flat_axes = hi - lo <= 1e-9
    lo[flat_axes] -= 1e-3
    hi[flat_axes] += 1e-3
    spacing = (hi - lo) / (dim - 1)
    h = float(spacing.max())
    # exact band: band_voxels of the finest spacing, but at least half a cell diagonal so
    # that every surface point has a band node in its cell (needed by the far-field bound)
    band = max(band_voxels * float(spacing.min()), 0.5 * float(np.linalg.norm(spacing)) * (1 + 1e-6))

    sub = subdivide_triangles(tri, SUBDIVIDE_VOXELS * h)
    dist = np.full(dim**3, np.inf, dtype=np.float64)
    nearest = np.full(dim**3, -1, dtype=np.int64)
    t0 = time.perf_counter()
    with _torch_threads(BUILD_TORCH_THREADS):
        pairs = _band_distance(sub, lo, spacing, dim, band, dist, nearest)
        t1 = time.perf_counter()
        n_far = _far_distance(sub, lo, spacing, dim, band, dist, nearest, PROPAGATION_PASSES)
    del nearest
    t2 = time.perf_counter()
    votes = _inside_votes(tri, lo, spacing, dim, sign_method)
    t3 = time.perf_counter()
    grid = dist.reshape(dim, dim, dim)
    inside = votes >= INSIDE_VOTES
    grid[inside] *= -1.0
    normal_grid = grid_normals(grid, spacing) if normals else None
    t4 = time.perf_counter()
    info = {
        "algo_version": SDF_ALGO_VERSION,
        "sign_method": sign_method,
        "padding": padding,
        "band_m": band,
        "far_error_bound_m": float(h * np.sqrt(3.0)),
        "n_triangles": int(len(tri)),
        "n_subtriangles": int(len(sub)),
        "band_pairs": int(pairs),
        "far_nodes": int(n_far),
        "inside_fraction": float(inside.mean()),
        "ambiguous_nodes": int(((votes > 0) & (votes < 6)).sum()),
        "seconds": {
            "band": t1 - t0,
            "far": t2 - t1,
            "sign": t3 - t2,
            "normals": t4 - t3,
            "total": t4 - t_start,
        },
    }
    log.info(
        "SDF %d^3 of %d triangles in %.2f s (band %.2f, far %.2f, sign %.2f, normals %.2f)",
        dim,
        len(tri),
        t4 - t_start,
        t1 - t0,
        t2 - t1,
        t3 - t2,
        t4 - t3,
    )
    return SceneSDF(grid.astype(np.float32), lo, hi, normal_grid, info)


def sdf_cache_key(
    mesh: SceneMesh, dim: int, padding: float, sign_method: str, normals: bool, band_voxels: float
) -> str:
    """Content hash of (vertices, faces, dim, padding, options, algorithm version)."""
    return hash_arrays(
        [mesh.vertices, mesh.faces], dim, float(padding), sign_method, bool(normals), float(band_voxels), SDF_ALGO_VERSION
    )


def cached_sdf(
    mesh: SceneMesh,
    dim: int = 128,
    padding: float = 0.2,
    sign_method: SignMethod = "winding",
    normals: bool = True,
    band_voxels: float = 2.0,
    directory: str | Path | None = None,
) -> SceneSDF:
    """:func:`build_sdf` cached by content hash under ``cache_dir("sdf")`` (PROX files).

    ``info["cache"]`` is 'hit' or 'miss' and ``info["cache_key"]`` the hash. A cache
    entry that cannot be read is rebuilt with a warning.
    """
    key = sdf_cache_key(mesh, dim, padding, sign_method, normals, band_voxels)
    folder = Path(directory) if directory is not None else cache_dir("sdf")
    if (folder / f"{key}.json").is_file():
        try:
            sdf = load_prox(folder, key)
        except InputError as exc:
            log.warning("SDF cache entry %s is unreadable (%s); rebuilding it", key, exc)
        else:
            if normals and sdf.normals is None:
                log.warning("SDF cache entry %s lacks normals; rebuilding it", key)
            else:
                sdf.info.update(cache="hit", cache_key=key)
                log.debug("SDF cache hit %s", folder / key)
                return sdf
    sdf = build_sdf(mesh, dim=dim, padding=padding, sign_method=sign_method, normals=normals, band_voxels=band_voxels)
    sdf.info.update(cache_key=key)
    sdf.save_prox(folder, key)
    sdf.info["cache"] = "miss"
    return sdf
