"""Offscreen rendering of a posed body in a static scene, seen by a Kinect v2.

Per recording the camera is fixed, so the scene is ray cast **once** (Embree through
``embreex``; trimesh's pure-Python ray tracer as a slow fallback): its z-depth and a shaded
colour image in the colour camera, and its z-depth in the depth camera. Per frame only the
body is drawn, by one of two backends:

* ``raster`` (default): a vectorised numpy z-buffer rasteriser (back faces culled,
  perspective-correct depth, Gouraud-shaded skin) over the body's image bounding box. Exact
  for pinhole cameras; a calibration with lens distortion switches to ``embree``.
* ``embree``: one ray per pixel of the body's bounding box against an Embree BVH of the
  posed body, rebuilt every frame (exact for any distortion; slower, ~30–60 ms per frame
  just to build the BVH through embreex's Python-level loops).

Body pixels in front of the scene make the person mask; the depth image is the nearer of
body and scene; colour is the scene image with the shaded body composited over it.

Conventions: camera frames are OpenCV's (x right, y down, z forward); ``T_world_camera``
maps colour-camera points to the world; ``T_world_depth = T_world_camera @ T_color_depth``.
Depths are z-depths (along the optical axis) in metres, ``inf`` (internally) or ``0`` (in
returned depth images) where nothing is hit. Pixel ``(u, v)`` = (column, row), centre of the
top-left pixel at (0, 0).

Occlusion of points (markers, joints, keypoints) is LEMO's rule: a point is occluded when
the scene's depth along the ray through it is nearer than the point's own depth by more
than ``occlusion_margin_m`` (0.1 m). Self-occlusion by the body is not counted.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration, PosedCamera
from lemo_phys.scene.raycast import MeshRaycaster
from lemo_phys.scene.scene import Scene

log = logging.getLogger(__name__)

#: base RGB of scene object categories (Lambert-shaded, varied a little per object)
CATEGORY_RGB: dict[str, tuple[int, int, int]] = {
    "floor": (168, 156, 140), "carpet": (150, 60, 55), "wall": (214, 210, 200), "sofa": (80, 100, 150),
    "chair": (150, 100, 60), "stool": (140, 110, 70), "table": (175, 135, 95), "bed": (200, 200, 215),
    "cabinet": (120, 90, 70), "decor": (190, 170, 80), "other": (140, 140, 140),
}  # fmt: skip
SKIN_RGB: tuple[int, int, int] = (224, 186, 158)
BACKGROUND_RGB: tuple[int, int, int] = (28, 28, 32)
NEAR_M = 0.05
_MAX_CANDIDATES = 4_000_000


@dataclass(frozen=True)
class RenderConfig:
    """Rendering settings.

    Attributes:
        color_scale: 1 renders colour and mask at the calibration's full size; 2 renders them
            at half size and upsamples (colour bilinear, mask nearest) - faster, softer edges.
        occlusion_margin_m: LEMO's occlusion margin (metres), see the module docstring.
        body_backend: ``"raster"`` (numpy z-buffer) or ``"embree"`` (ray cast per pixel).
        ambient: ambient share of the Lambert shading (0..1).
        bbox_margin_px: pixels added around the body's projected bounding box.
    """

    color_scale: int = 1
    occlusion_margin_m: float = 0.1
    body_backend: Literal["raster", "embree"] = "raster"
    ambient: float = 0.35
    bbox_margin_px: int = 2

    def __post_init__(self) -> None:
        if self.color_scale not in (1, 2):
            raise ConfigError(f"color_scale must be 1 or 2, got {self.color_scale!r}")
        if self.body_backend not in ("raster", "embree"):
            raise ConfigError(f"body_backend must be 'raster' or 'embree', got {self.body_backend!r}")
        if not self.occlusion_margin_m >= 0:
            raise ConfigError(f"occlusion_margin_m must be >= 0, got {self.occlusion_margin_m!r}")


# --------------------------------------------------------------------------- cameras
def scaled_intrinsics(intrinsics: CameraIntrinsics, scale: int) -> CameraIntrinsics:
    """The same camera rendered at ``1/scale`` of its size (pixel centres kept consistent)."""
    if scale == 1:
        return intrinsics
    K = intrinsics.K.copy()
    K[0, 0] /= scale
    K[1, 1] /= scale
    K[0, 2] = (K[0, 2] + 0.5) / scale - 0.5
    K[1, 2] = (K[1, 2] + 0.5) / scale - 0.5
    width, height = -(-intrinsics.width // scale), -(-intrinsics.height // scale)
    return CameraIntrinsics(K=K, dist=intrinsics.dist.copy(), width=width, height=height)


class CameraView:
    """A posed camera (:class:`lemo_phys.io.camera.PosedCamera`) as the renderer uses it:
    a pinhole fast path and cached per-pixel world rays.

    Attributes:
        camera: the posed camera.
        R: ``(3, 3)`` ``R_world_camera`` (camera axes in the world).
        center: ``(3,)`` ``p_camera_in_world``, metres.
    """

    def __init__(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> None:
        self.camera = PosedCamera(intrinsics, T_world_cam)
        self.intrinsics = intrinsics
        self.T_world_cam = self.camera.T_world_camera
        self.R = self.camera.R_world_camera
        self.center = self.camera.p_camera_in_world.copy()
        self.width, self.height = intrinsics.width, intrinsics.height
        self.pinhole = not np.any(intrinsics.dist != 0)
        self._rays: np.ndarray | None = None

    def to_camera(self, points_w: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points -> camera frame (metres)."""
        return self.camera.to_camera(points_w)

    def project(self, points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (N, 2) px, z (N,) m)`` of world points (uv NaN behind the camera)."""
        p = self.to_camera(points_w).reshape(-1, 3)
        return self.project_camera(p), p[:, 2]

    def project_camera(self, p: np.ndarray) -> np.ndarray:
        """``(N, 2)`` pixels of camera-frame points ``(N, 3)`` (NaN behind the camera)."""
        if not self.pinhole:
            return self.intrinsics.project(p)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0.0, 1.0 / z, np.nan)
        K = self.intrinsics.K
        return np.column_stack([K[0, 0] * p[:, 0] * inv + K[0, 2], K[1, 1] * p[:, 1] * inv + K[1, 2]])

    def rays(self) -> np.ndarray:
        """``(H, W, 3)`` float32 world ray directions with camera-frame z = 1 (so a ray's
        parameter ``t`` is the z-depth)."""
        if self._rays is None:
            if self.pinhole:
                K = self.intrinsics.K
                u = (np.arange(self.width) - K[0, 2]) / K[0, 0]
                v = (np.arange(self.height) - K[1, 2]) / K[1, 1]
                xy = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=2)
            else:
                xy = self.intrinsics.pixel_grid_rays()
            d = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], axis=2)
            self._rays = np.ascontiguousarray((d @ self.R.T).astype(np.float32))
        return self._rays

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """``(N,)`` whether pixel coordinates fall inside the image (pixel-centre bounds)."""
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= -0.5) & (uv[:, 0] < self.width - 0.5)
            & (uv[:, 1] >= -0.5) & (uv[:, 1] < self.height - 0.5)
        )  # fmt: skip


# --------------------------------------------------------------------------- rasteriser
@dataclass
class BodyPixels:
    """Body pixels of one camera inside a window ``(u0, v0, u1, v1)`` (end-exclusive).

    ``pix`` are flat indices into the window (row-major, width ``u1 - u0``), ``z`` the body
    z-depth (m), ``face`` the body triangle and ``bary`` ``(M, 3)`` barycentric weights.
    """

    window: tuple[int, int, int, int]
    pix: np.ndarray
    z: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    def rows_cols(self) -> tuple[np.ndarray, np.ndarray]:
        u0, v0, u1, _ = self.window
        r, c = np.divmod(self.pix, max(u1 - u0, 1))
        return r + v0, c + u0


def body_window(uv: np.ndarray, width: int, height: int, margin: int) -> tuple[int, int, int, int] | None:
    """Integer pixel window covering projected points ``uv (N, 2)``; None when off-image."""
    lo_f, hi_f = np.fmin.reduce(uv, axis=0), np.fmax.reduce(uv, axis=0)  # NaNs (behind the camera) ignored
    if not (np.isfinite(lo_f).all() and np.isfinite(hi_f).all()):
        return None
    lo = np.floor(lo_f).astype(int) - margin
    hi = np.ceil(hi_f).astype(int) + margin + 1
    u0, v0 = max(lo[0], 0), max(lo[1], 0)
    u1, v1 = min(hi[0], width), min(hi[1], height)
    if u1 <= u0 or v1 <= v0:
        return None
    return int(u0), int(v0), int(u1), int(v1)


def rasterize(
    uv: np.ndarray, z: np.ndarray, faces: np.ndarray, window: tuple[int, int, int, int], front: np.ndarray | None = None
) -> BodyPixels:
    """Z-buffer the triangles ``faces`` of vertices at pixels ``uv (V, 2)`` and depths ``z (V,)``.

    Pixel centres inside a triangle (edges inclusive) get its perspective-correct depth
    (``1/z`` interpolated in screen space); the nearest triangle wins. Triangles with a
    vertex nearer than :data:`NEAR_M` or outside ``front`` (a per-face mask, e.g. back-face
    culling) are skipped. Vectorised over triangles and candidate pixels.
    """
    u0, v0, u1, v1 = window
    w_win = u1 - u0
    near = z > NEAR_M
    keep = near[faces[:, 0]] & near[faces[:, 1]] & near[faces[:, 2]]
    if front is not None:
        keep &= front
    fid = np.flatnonzero(keep)
    f = faces[fid]
    x = np.column_stack([uv[f[:, 0], 0], uv[f[:, 1], 0], uv[f[:, 2], 0]])
    y = np.column_stack([uv[f[:, 0], 1], uv[f[:, 1], 1], uv[f[:, 2], 1]])
    x_lo, x_hi = np.minimum(np.minimum(x[:, 0], x[:, 1]), x[:, 2]), np.maximum(np.maximum(x[:, 0], x[:, 1]), x[:, 2])
    y_lo, y_hi = np.minimum(np.minimum(y[:, 0], y[:, 1]), y[:, 2]), np.maximum(np.maximum(y[:, 0], y[:, 1]), y[:, 2])
    xmin = np.maximum(np.ceil(x_lo), u0).astype(np.int64)
    xmax = np.minimum(np.floor(x_hi), u1 - 1).astype(np.int64)
    ymin = np.maximum(np.ceil(y_lo), v0).astype(np.int64)
    ymax = np.minimum(np.floor(y_hi), v1 - 1).astype(np.int64)
    bw, bh = xmax - xmin + 1, ymax - ymin + 1
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    ok = (bw > 0) & (bh > 0) & (np.abs(area) > 1e-12)
    fid, x, y, xmin, ymin, bw, bh, area = fid[ok], x[ok], y[ok], xmin[ok], ymin[ok], bw[ok], bh[ok], area[ok]
    # barycentric weights of vertices 1 and 2 are affine in the pixel: w_k = base_k + a_k col + b_k row
    # for the pixel (xmin + col, ymin + row); w_0 = 1 - w_1 - w_2
    inv_area = 1.0 / area
    a1, b1 = (y[:, 2] - y[:, 0]) * inv_area, (x[:, 0] - x[:, 2]) * inv_area
    a2, b2 = (y[:, 0] - y[:, 1]) * inv_area, (x[:, 1] - x[:, 0]) * inv_area
    dx0, dy0 = xmin - x[:, 0], ymin - y[:, 0]
    base1, base2 = a1 * dx0 + b1 * dy0, a2 * dx0 + b2 * dy0
    pbase = (ymin - v0) * w_win + (xmin - u0)
    table = np.stack([base1, a1, b1, base2, a2, b2])
    iz0 = 1.0 / z[faces[fid, 0]]
    d1, d2 = 1.0 / z[faces[fid, 1]] - iz0, 1.0 / z[faces[fid, 2]] - iz0
    counts = bw * bh
    zbuf = np.full((v1 - v0) * w_win, np.inf)
    parts: list[tuple[np.ndarray, ...]] = []
    # chunk the triangles so the candidate arrays stay bounded
    csum = np.cumsum(counts)
    start_tri = 0
    eps = -1e-9
    while start_tri < len(fid):
        base = csum[start_tri - 1] if start_tri else 0
        stop_tri = int(np.searchsorted(csum, base + _MAX_CANDIDATES, side="right"))
        stop_tri = max(stop_tri, start_tri + 1)
        sl = slice(start_tri, stop_tri)
        cnt = counts[sl]
        n = int(cnt.sum())
        offs = np.arange(n) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        row, col = np.divmod(offs, np.repeat(bw[sl], cnt))
        tb = np.repeat(table[:, sl], cnt, axis=1)
        w1 = tb[0] + tb[1] * col + tb[2] * row
        w2 = tb[3] + tb[4] * col + tb[5] * row
        inside = np.flatnonzero((w1 >= eps) & (w2 >= eps) & (w1 + w2 <= 1.0 - eps))
        t_in = np.repeat(np.arange(start_tri, stop_tri), cnt)[inside]
        w1, w2 = w1[inside], w2[inside]
        izc = iz0[t_in] + w1 * d1[t_in] + w2 * d2[t_in]
        zc = 1.0 / izc
        pid = pbase[t_in] + row[inside] * w_win + col[inside]
        np.minimum.at(zbuf, pid, zc)
        parts.append((pid, zc, t_in, w1, w2))
        start_tri = stop_tri
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return BodyPixels(window, empty, np.zeros(0), empty, np.zeros((0, 3)))
    pid, zc, t_in, w1, w2 = (np.concatenate([p[k] for p in parts]) for k in range(5))
    win = np.flatnonzero(zc <= zbuf[pid])
    # one winner per pixel (ties: the last candidate)
    owner = np.full(zbuf.shape[0], -1, dtype=np.int64)
    owner[pid[win]] = win
    sel = owner[owner >= 0]
    t_sel, zs = t_in[sel], zc[sel]
    # perspective-correct barycentrics (weights of the vertices in 3D)
    b1 = w1[sel] * (iz0[t_sel] + d1[t_sel]) * zs
    b2 = w2[sel] * (iz0[t_sel] + d2[t_sel]) * zs
    bary = np.column_stack([1.0 - b1 - b2, b1, b2])
    return BodyPixels(window, pid[sel], zs, fid[t_sel], bary)


# --------------------------------------------------------------------------- renderer
@dataclass
class FrameImages:
    """One rendered frame (un-mirrored, true pinhole images).

    Attributes:
        color: ``(H, W, 3)`` uint8 RGB at the calibration's colour size.
        mask: ``(H, W)`` bool person mask (body pixels in front of the scene).
        depth: ``(H_d, W_d)`` float32 clean z-depth of the depth camera, metres, 0 = no return.
        depth_person: ``(H_d, W_d)`` bool, depth pixels showing the body.
        depth_ghost: ``(H_d, W_d)`` bool, scene depth pixels that land on the person mask
            when mapped into the colour image (the depth camera, 5 cm beside the colour
            camera, sees background there that the colour camera sees behind the body);
            PROX's point cloud would take them for the person.
    """

    color: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    depth_person: np.ndarray
    depth_ghost: np.ndarray


@dataclass
class PointVisibility:
    """Visibility of points in the colour camera (LEMO's occlusion rule).

    Attributes:
        uv: ``(P, 2)`` colour-image pixel coordinates (NaN behind the camera).
        z: ``(P,)`` point z-depth in the colour camera, metres.
        scene_z: ``(P,)`` z-depth of the first scene surface on the ray through the point
            (inf when the ray hits nothing).
        in_view: ``(P,)`` in front of the camera and inside the colour image.
        occluded: ``(P,)`` ``scene_z < z - margin`` (for points in front of the camera).
    """

    uv: np.ndarray
    z: np.ndarray
    scene_z: np.ndarray
    in_view: np.ndarray
    occluded: np.ndarray


def _label_colors(scene: Scene) -> np.ndarray:
    """``(L, 3)`` float RGB per scene label: category colour with a small per-object variation."""
    category = {o.label: o.category for o in scene.objects}
    out = np.zeros((len(scene.mesh.labels), 3))
    for i, label in enumerate(scene.mesh.labels):
        base = np.array(CATEGORY_RGB.get(category.get(label, "other"), CATEGORY_RGB["other"]), dtype=np.float64)
        jitter = ((zlib.crc32(label.encode()) >> np.array([0, 8, 16])) & 0xFF) / 255.0 - 0.5
        out[i] = np.clip(base + 24.0 * jitter, 0, 255)
    return out


class SceneRenderer:
    """Renders frames of a body in ``scene`` from a fixed Kinect (see the module docstring).

    Args:
        scene: the scene (world frame, z up, metres).
        calibration: Kinect colour + depth cameras.
        T_world_camera: ``(4, 4)`` colour camera -> world.
        body_faces: ``(F, 3)`` triangles of the body mesh.
        config: :class:`RenderConfig`.
    """

    def __init__(
        self,
        scene: Scene,
        calibration: KinectCalibration,
        T_world_camera: np.ndarray,
        body_faces: np.ndarray,
        config: RenderConfig = RenderConfig(),
        raycaster: MeshRaycaster | None = None,
    ) -> None:
        self.config = config
        self.calibration = calibration
        self.T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        self.T_world_depth = self.T_world_camera @ calibration.T_color_depth
        self.color_full = CameraView(calibration.color, self.T_world_camera)
        self.color_view = CameraView(scaled_intrinsics(calibration.color, config.color_scale), self.T_world_camera)
        self.depth_view = CameraView(calibration.depth, self.T_world_depth)
        self.body_faces = np.ascontiguousarray(body_faces, dtype=np.int64)
        self.scene = scene
        self.raycaster = raycaster if raycaster is not None else MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
        backend = config.body_backend
        if backend == "raster" and not (self.color_view.pinhole and self.depth_view.pinhole):
            log.info("calibration has lens distortion: rendering the body by ray casting (embree backend)")
            backend = "embree"
        self.body_backend = backend
        self._face_normals = self._scene_face_normals()
        self._label_rgb = _label_colors(scene)
        self.scene_depth_color, self.scene_rgb = self._render_scene(self.color_view, shade=True)
        self.scene_depth_depth, _ = self._render_scene(self.depth_view, shade=False)
        self._incidence = None

    # ---- static scene ------------------------------------------------------------------
    def _scene_face_normals(self) -> np.ndarray:
        tri = self.scene.mesh.triangles
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def _render_scene(self, view: CameraView, shade: bool) -> tuple[np.ndarray, np.ndarray | None]:
        rays = view.rays().reshape(-1, 3)
        t, face, _ = self.raycaster.first_hit(view.center, rays)
        depth = t.astype(np.float32).reshape(view.height, view.width)
        if not shade:
            return depth, None
        rgb = np.empty((rays.shape[0], 3), dtype=np.float64)
        rgb[:] = BACKGROUND_RGB
        hit = face >= 0
        d = rays[hit] / np.linalg.norm(rays[hit], axis=1, keepdims=True)
        n = self._face_normals[face[hit]]
        lam = np.abs((n * d).sum(axis=1))
        up = np.abs(n[:, 2])
        a = self.config.ambient
        shade_f = a + (1.0 - a) * (0.75 * lam + 0.25 * up)
        rgb[hit] = self._label_rgb[self.scene.mesh.face_labels[face[hit]]] * shade_f[:, None]
        return depth, np.clip(rgb, 0, 255).astype(np.uint8).reshape(view.height, view.width, 3)

    # ---- body --------------------------------------------------------------------------
    def _face_geometry(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(first corner (F, 3), area-weighted normal (F, 3))`` of the body triangles."""
        F = self.body_faces
        a = vertices[F[:, 0]]
        return a, np.cross(vertices[F[:, 1]] - a, vertices[F[:, 2]] - a)

    def _vertex_normals(self, vertices: np.ndarray, face_normals: np.ndarray | None = None) -> np.ndarray:
        if self._incidence is None:
            from scipy.sparse import csr_matrix

            F = self.body_faces
            rows = F.reshape(-1)
            cols = np.repeat(np.arange(F.shape[0]), 3)
            self._incidence = csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(vertices.shape[0], F.shape[0]))
        fn = self._face_geometry(vertices)[1] if face_normals is None else face_normals
        vn = self._incidence @ fn
        return vn / np.maximum(np.sqrt(np.einsum("ij,ij->i", vn, vn))[:, None], 1e-12)

    def _body_pixels(
        self, view: CameraView, vertices: np.ndarray, faces_geom: tuple[np.ndarray, np.ndarray] | None = None
    ) -> BodyPixels | None:
        p_cam = view.to_camera(vertices)
        uv, z = view.project_camera(p_cam), p_cam[:, 2]
        window = body_window(uv, view.width, view.height, self.config.bbox_margin_px)
        if window is None:
            return None
        if self.body_backend == "raster":
            a, fn = faces_geom if faces_geom is not None else self._face_geometry(vertices)
            front = np.einsum("ij,ij->i", fn, a - view.center) < 0.0
            return rasterize(uv, z, self.body_faces, window, front)
        u0, v0, u1, v1 = window
        rays = np.ascontiguousarray(view.rays()[v0:v1, u0:u1].reshape(-1, 3))
        rc = MeshRaycaster(vertices, self.body_faces)
        t, face, buv = rc.first_hit(view.center, rays)
        pix = np.flatnonzero(face >= 0)
        bary = np.stack([1.0 - buv[pix, 0] - buv[pix, 1], buv[pix, 0], buv[pix, 1]], axis=1)
        return BodyPixels(window, pix, t[pix], face[pix], bary)

    def render(self, vertices: np.ndarray) -> FrameImages:
        """Render one frame of the body with world vertices ``(V, 3)`` metres."""
        vertices = np.asarray(vertices, dtype=np.float64)
        cv = self.color_view
        color = self.scene_rgb.copy()
        mask = np.zeros((cv.height, cv.width), dtype=bool)
        geom = self._face_geometry(vertices)
        px = self._body_pixels(cv, vertices, geom)
        if px is not None and px.pix.size:
            rows, cols = px.rows_cols()
            vis = px.z < self.scene_depth_color[rows, cols]
            rows, cols = rows[vis], cols[vis]
            mask[rows, cols] = True
            # Gouraud shading: Lambert (head light + a light from above) at the vertices,
            # interpolated with the perspective-correct barycentrics
            vn = self._vertex_normals(vertices, geom[1])
            to_cam = cv.center - vertices
            to_cam /= np.sqrt(np.einsum("ij,ij->i", to_cam, to_cam))[:, None]
            lam = np.clip(np.einsum("ij,ij->i", vn, to_cam), 0.0, 1.0)
            a = self.config.ambient
            shade_v = a + (1.0 - a) * (0.8 * lam + 0.2 * np.clip(vn[:, 2], 0.0, 1.0))
            f = self.body_faces[px.face[vis]]
            bw = px.bary[vis]
            shade = shade_v[f[:, 0]] * bw[:, 0] + shade_v[f[:, 1]] * bw[:, 1] + shade_v[f[:, 2]] * bw[:, 2]
            color[rows, cols] = (np.clip(shade, 0.0, 1.0)[:, None] * np.array(SKIN_RGB, dtype=np.float64)).astype(np.uint8)
        if self.config.color_scale != 1:
            size = (self.color_full.width, self.color_full.height)
            color = cv2.resize(color, size, interpolation=cv2.INTER_LINEAR)
            mask = cv2.resize(mask.view(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        dv = self.depth_view
        depth = self.scene_depth_depth.copy()
        depth_person = np.zeros(depth.shape, dtype=bool)
        pd = self._body_pixels(dv, vertices, geom)
        if pd is not None and pd.pix.size:
            rows, cols = pd.rows_cols()
            nearer = pd.z < depth[rows, cols]
            rows, cols = rows[nearer], cols[nearer]
            depth[rows, cols] = pd.z[nearer]
            depth_person[rows, cols] = True
        depth[~np.isfinite(depth)] = 0.0
        ghost = np.zeros(depth.shape, dtype=bool)
        if pd is not None and pd.pix.size:
            ghost = self._ghosts(depth, depth_person, mask, pd.window)
        return FrameImages(color=color, mask=mask, depth=depth, depth_person=depth_person, depth_ghost=ghost)

    def _ghosts(self, depth: np.ndarray, person: np.ndarray, mask: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """Scene depth pixels near the person that map onto person-mask pixels (see :class:`FrameImages`)."""
        pad = 16
        u0, v0, u1, v1 = window
        u0, v0 = max(u0 - pad, 0), max(v0 - pad, 0)
        u1, v1 = min(u1 + pad, depth.shape[1]), min(v1 + pad, depth.shape[0])
        sub = depth[v0:v1, u0:u1]
        cand = (sub > 0) & ~person[v0:v1, u0:u1]
        rr, cc = np.nonzero(cand)
        out = np.zeros(depth.shape, dtype=bool)
        if rr.size == 0:
            return out
        rr, cc = rr + v0, cc + u0
        z = depth[rr, cc].astype(np.float64)
        rays = self.calibration.depth.pixel_grid_rays()
        p_d = np.column_stack([rays[rr, cc, 0] * z, rays[rr, cc, 1] * z, z])
        T = self.calibration.T_color_depth_projection
        uv = np.round(self.calibration.color.project(p_d @ T[:3, :3].T + T[:3, 3]))
        W, H = self.calibration.color.width, self.calibration.color.height
        ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        hit = np.zeros(rr.shape[0], dtype=bool)
        hit[ok] = mask[uv[ok, 1].astype(np.intp), uv[ok, 0].astype(np.intp)]
        out[rr[hit], cc[hit]] = True
        return out

    # ---- points ------------------------------------------------------------------------
    def point_visibility(self, points_w: np.ndarray) -> PointVisibility:
        """Visibility of world points ``(P, 3)`` in the (full-size) colour camera."""
        view = self.color_full
        p = view.to_camera(points_w).reshape(-1, 3)
        z = p[:, 2]
        uv = view.intrinsics.project(p)
        front = z > NEAR_M
        scene_z = np.full(z.shape, np.inf)
        if front.any():
            # ray through the point, scaled so its camera-frame z component is 1: t = z-depth
            d_cam = p[front] / z[front, None]
            t, _, _ = self.raycaster.first_hit(view.center, d_cam @ view.R.T)
            scene_z[front] = t
        occluded = front & (scene_z < z - self.config.occlusion_margin_m)
        in_view = front & view.in_image(uv)
        return PointVisibility(uv=uv, z=z, scene_z=scene_z, in_view=in_view, occluded=occluded)


def depth_camera_pose(calibration: KinectCalibration, T_world_camera: np.ndarray) -> np.ndarray:
    """``T_world_depth = T_world_camera @ T_color_depth`` (4, 4)."""
    return np.asarray(T_world_camera, dtype=np.float64) @ calibration.T_color_depth


__all__ = [
    "BodyPixels",
    "CameraView",
    "FrameImages",
    "MeshRaycaster",
    "PointVisibility",
    "RenderConfig",
    "SceneRenderer",
    "body_window",
    "depth_camera_pose",
    "rasterize",
    "scaled_intrinsics",
]
