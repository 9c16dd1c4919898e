"""Pinhole cameras with OpenCV's 5-coefficient lens distortion, and PROX calibration files.

Camera frame: OpenCV's (x right, y down, z forward), metres. Pixel ``(u, v)``: ``u`` along
image columns (right), ``v`` along rows (down); the centre of the top-left pixel is
``(0, 0)`` (OpenCV's convention, which PROX uses too).

Distortion model (OpenCV's ``k1 k2 p1 p2 k3``), for a point with normalised undistorted
coordinates ``x = X/Z``, ``y = Y/Z`` and ``r2 = x^2 + y^2``::

    radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx,   v = fy y_d + cy

PROX calibration files (``calibration/Color.json`` and ``calibration/IR.json``) hold, per
camera: ``camera_mtx`` (3x3 K), ``k`` (distortion, OpenCV order), ``f`` ([fx, fy]),
``c`` ([cx, cy]), ``view_mtx`` (3x4 ``[R | t]``), ``R`` (Rodrigues vector) and ``T`` (3).
How PROX uses the extrinsic keys (read from its ``projection_utils.py``):

* IR ``view_mtx`` = ``T_ir_ref``: maps a point of a common *reference* frame into the IR
  (depth) camera. PROX applies its inverse to depth-camera points:
  ``p_ref = R^T (p_ir - t)``.
* Colour ``view_mtx`` = ``T_color_ref``: maps reference-frame points into the colour
  camera (used for the final point cloud).
* Colour ``R``/``T`` = the same reference->colour transform as a Rodrigues vector and a
  translation, used by ``cv2.projectPoints`` to find each depth point's colour pixel.
* IR ``R``/``T`` are not used by PROX.

Hence the depth->colour extrinsic is ``T_color_depth = T_color_ref @ inv(T_ir_ref)``
(:class:`KinectCalibration`). Files written here use the IR camera as the reference frame:
IR ``view_mtx = [I | 0]`` and colour ``view_mtx = T_color_depth[:3]``, which is the special
case the formula above reduces to. Image sizes are not PROX keys; this module writes extra
``width``/``height`` keys (ignored by PROX's code) and falls back to a stated default size
only where the caller passes one (Kinect v2 sizes in :meth:`KinectCalibration.from_prox_dir`).
"""

from __future__ import annotations

import functools
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
import torch
from numpy.typing import ArrayLike

from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.utils.atomic import write_json

log = logging.getLogger(__name__)

_ArrayT = TypeVar("_ArrayT", np.ndarray, torch.Tensor)

DIST_NAMES: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3")
"""Order of the distortion coefficients in :attr:`CameraIntrinsics.dist` (OpenCV's)."""

KINECT_COLOR_SIZE: tuple[int, int] = (1920, 1080)
"""Kinect v2 colour image ``(width, height)`` in pixels."""

KINECT_DEPTH_SIZE: tuple[int, int] = (512, 424)
"""Kinect v2 depth / IR image ``(width, height)`` in pixels."""

KINECT_BASELINE_M: float = 0.052
"""Approximate distance between the Kinect v2 IR and colour optical centres, metres."""

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
"""Iterate ``cv2.undistortPoints`` to convergence (its default stops after 5 iterations)."""

_ROTATION_TOLERANCE = 1e-3
"""Largest allowed ``|R^T R - I|`` entry for a rotation read from a file."""


# --------------------------------------------------------------------------------------
# Distortion
# --------------------------------------------------------------------------------------


def _distort_xy(x: _ArrayT, y: _ArrayT, dist: np.ndarray | torch.Tensor) -> tuple[_ArrayT, _ArrayT]:
    """OpenCV's distortion on normalised coordinates; works for numpy arrays and tensors."""
    k1, k2, p1, p2, k3 = (dist[i] for i in range(5))
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    x_d = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    y_d = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    return x_d, y_d


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply lens distortion to normalised undistorted image coordinates.

    Args:
        xy: ``(..., 2)`` normalised coordinates ``(X/Z, Y/Z)``, unitless.
        dist: ``(5,)`` distortion ``k1 k2 p1 p2 k3``.

    Returns:
        ``(..., 2)`` normalised *distorted* coordinates (``(u - cx)/fx``, ``(v - cy)/fy``).
    """
    xy = np.asarray(xy, dtype=np.float64)
    x_d, y_d = _distort_xy(xy[..., 0], xy[..., 1], np.asarray(dist, dtype=np.float64))
    return np.stack([x_d, y_d], axis=-1)


def undistort_normalized(xy_distorted: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Invert :func:`distort_normalized` (``cv2.undistortPoints``, iterated to convergence).

    Args:
        xy_distorted: ``(..., 2)`` normalised distorted coordinates.
        dist: ``(5,)`` distortion ``k1 k2 p1 p2 k3``.

    Returns:
        ``(..., 2)`` normalised undistorted coordinates ``(X/Z, Y/Z)``.
    """
    xy_distorted = np.asarray(xy_distorted, dtype=np.float64)
    flat = xy_distorted.reshape(-1, 1, 2)
    if flat.shape[0] == 0:
        return xy_distorted.copy()
    xy = cv2.undistortPoints(
        flat, np.eye(3), np.asarray(dist, dtype=np.float64), criteria=_UNDISTORT_CRITERIA
    )
    return xy.reshape(xy_distorted.shape)


# --------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------


def _parse_K(K: ArrayLike) -> np.ndarray:
    """Check and convert a 3x3 camera matrix; raises :class:`OptionError` with the reason."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise OptionError(f"camera matrix must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise OptionError("camera matrix contains NaN or infinite values")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], rtol=0.0, atol=1e-9) or abs(K[1, 0]) > 1e-9:
        raise OptionError(f"camera matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if abs(K[0, 1]) > 1e-9:
        raise OptionError(f"camera matrix has skew {K[0, 1]}; OpenCV's model (used here) has none")
    if K[0, 0] <= 0.0 or K[1, 1] <= 0.0:
        raise OptionError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K


def _parse_dist(dist: ArrayLike) -> np.ndarray:
    """Convert a distortion list to ``(5,)`` ``k1 k2 p1 p2 k3``.

    OpenCV accepts 0, 4, 5, 8, 12 or 14 coefficients; 0 means none and 4 means ``k3 = 0``
    (OpenCV's own reading, not a guess). Longer lists are accepted only when the extra
    (rational / thin-prism / tilt) coefficients are all zero, since this model lacks them.
    """
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(dist)):
        raise OptionError("distortion coefficients contain NaN or infinite values")
    n = dist.size
    if n == 0:
        return np.zeros(5)
    if n == 4:
        return np.concatenate([dist, [0.0]])
    if n == 5:
        return dist.copy()
    if n in (8, 12, 14):
        if np.any(dist[5:] != 0.0):
            raise OptionError(
                f"distortion has {n} coefficients with non-zero k4.. terms {dist[5:].tolist()}; "
                "only OpenCV's 5-coefficient model (k1 k2 p1 p2 k3) is supported"
            )
        return dist[:5].copy()
    raise OptionError(f"distortion must have 0, 4, 5, 8, 12 or 14 coefficients, got {n}")


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """A pinhole camera with OpenCV's 5-coefficient distortion.

    Attributes:
        K: ``(3, 3)`` camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        dist: ``(5,)`` distortion ``k1 k2 p1 p2 k3`` (see :data:`DIST_NAMES`).
        width: image width, pixels.
        height: image height, pixels.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _parse_K(self.K))
        object.__setattr__(self, "dist", _parse_dist(self.dist))
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or int(value) <= 0:
                raise OptionError(f"image {name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        self.K.setflags(write=False)
        self.dist.setflags(write=False)

    # ---- convenience -----------------------------------------------------------------
    @property
    def fx(self) -> float:
        """Focal length along u, pixels."""
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        """Focal length along v, pixels."""
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        """Principal point u, pixels."""
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        """Principal point v, pixels."""
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    def isclose(self, other: CameraIntrinsics, atol: float = 1e-9) -> bool:
        """Whether two cameras have the same size and (within ``atol``) K and distortion."""
        return (
            self.size == other.size
            and np.allclose(self.K, other.K, rtol=0.0, atol=atol)
            and np.allclose(self.dist, other.dist, rtol=0.0, atol=atol)
        )

    # ---- projection ------------------------------------------------------------------
    def project(self, p_point_in_camera: np.ndarray) -> np.ndarray:
        """Project camera-frame points to distorted pixel coordinates.

        Matches ``cv2.projectPoints`` with zero extrinsics.

        Args:
            p_point_in_camera: ``(..., 3)`` points in this camera's frame, metres.

        Returns:
            ``(..., 2)`` pixel coordinates ``(u, v)``; NaN for points with ``z <= 0``.
        """
        p = np.asarray(p_point_in_camera, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        z = p[..., 2]
        in_front = z > 0.0
        safe_z = np.where(in_front, z, 1.0)
        x_d, y_d = _distort_xy(p[..., 0] / safe_z, p[..., 1] / safe_z, self.dist)
        uv = np.stack([self.fx * x_d + self.cx, self.fy * y_d + self.cy], axis=-1)
        uv[~in_front] = np.nan
        return uv

    def project_torch(self, p_point_in_camera: torch.Tensor, min_z: float = 1e-6) -> torch.Tensor:
        """Differentiable :meth:`project` (same distortion model) in torch.

        Args:
            p_point_in_camera: ``(..., 3)`` tensor of camera-frame points, metres.
            min_z: depths are clamped to at least this (metres) so gradients stay finite;
                results for points with ``z < min_z`` are therefore not meaningful.

        Returns:
            ``(..., 2)`` tensor of pixel coordinates, same dtype and device as the input.
        """
        K = torch.tensor(self.K.copy(), dtype=p_point_in_camera.dtype, device=p_point_in_camera.device)
        dist = torch.tensor(self.dist.copy(), dtype=p_point_in_camera.dtype, device=p_point_in_camera.device)
        return project_points_torch(p_point_in_camera, K, dist, min_z=min_z)

    def pixels_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Undistort pixels to normalised camera coordinates ``(X/Z, Y/Z)``.

        Args:
            uv: ``(N, 2)`` distorted pixel coordinates.

        Returns:
            ``(N, 2)`` normalised undistorted coordinates (``cv2.undistortPoints``).
        """
        uv = np.asarray(uv, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"pixel coordinates must have shape (N, 2), got {uv.shape}")
        if uv.shape[0] == 0:
            return np.zeros((0, 2))
        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
        return xy.reshape(-1, 2)

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Back-project pixels with known z-depth to camera-frame points.

        Args:
            uv: ``(N, 2)`` distorted pixel coordinates.
            depth: ``(N,)`` z-depth (distance along the optical axis, not along the ray), metres.

        Returns:
            ``(N, 3)`` points in this camera's frame, metres.
        """
        depth = np.asarray(depth, dtype=np.float64).reshape(-1)
        xy = self.pixels_to_normalized(uv)
        if depth.shape[0] != xy.shape[0]:
            raise ValueError(f"got {xy.shape[0]} pixels but {depth.shape[0]} depths")
        return np.concatenate([xy * depth[:, None], depth[:, None]], axis=1)

    def pixel_grid_rays(self) -> np.ndarray:
        """Normalised undistorted coordinates of every pixel centre (cached per camera).

        Returns:
            ``(height, width, 2)`` array ``(X/Z, Y/Z)``; read-only.
        """
        return _pixel_grid_rays(self.K.tobytes(), self.dist.tobytes(), self.width, self.height)

    # ---- PROX files ------------------------------------------------------------------
    @classmethod
    def from_prox_json(
        cls, path: str | os.PathLike[str], default_size: tuple[int, int] | None = None
    ) -> CameraIntrinsics:
        """Read the intrinsics of a PROX calibration file (``Color.json`` / ``IR.json``).

        Args:
            path: the JSON file.
            default_size: ``(width, height)`` used when the file has no ``width``/``height``
                keys (genuine PROX files have none). Without it such a file is an error.
        """
        return read_prox_camera_json(path, default_size=default_size).intrinsics

    def to_prox_json(
        self,
        path: str | os.PathLike[str],
        T_camera_reference: np.ndarray | None = None,
        T_camera_reference_projection: np.ndarray | None = None,
    ) -> Path:
        """Write this camera as a PROX calibration file (atomically).

        Args:
            path: destination JSON.
            T_camera_reference: ``(4, 4)`` or ``(3, 4)`` reference->camera transform written
                as ``view_mtx``; identity when omitted.
            T_camera_reference_projection: transform written as ``R`` (Rodrigues) and ``T``;
                defaults to ``T_camera_reference``.
        """
        return write_prox_camera_json(path, self, T_camera_reference, T_camera_reference_projection)


@functools.lru_cache(maxsize=8)
def _pixel_grid_rays(K_bytes: bytes, dist_bytes: bytes, width: int, height: int) -> np.ndarray:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    dist = np.frombuffer(dist_bytes, dtype=np.float64)
    v, u = np.mgrid[0:height, 0:width]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
    x_d, y_d = _distort_xy(xy[:, 0], xy[:, 1], dist)
    error_px = np.hypot(K[0, 0] * x_d + K[0, 2] - uv[:, 0], K[1, 1] * y_d + K[1, 2] - uv[:, 1])
    n_bad = int(np.count_nonzero(~(error_px < 0.01)))
    if n_bad:
        log.warning(
            "%d of %d pixels of a %dx%d camera cannot be undistorted (the distortion %s is not "
            "invertible there; worst re-projection error %.3g px); their rays are approximate",
            n_bad, uv.shape[0], width, height, dist.tolist(), float(np.nanmax(error_px)),
        )
    rays = xy.reshape(height, width, 2)
    rays.setflags(write=False)
    return rays


def project_points_torch(
    p_point_in_camera: torch.Tensor, K: torch.Tensor, dist: torch.Tensor, min_z: float = 1e-6
) -> torch.Tensor:
    """Differentiable pinhole projection with OpenCV's 5-coefficient distortion.

    Differentiable with respect to the points, ``K`` and ``dist`` alike.

    Args:
        p_point_in_camera: ``(..., 3)`` camera-frame points, metres.
        K: ``(3, 3)`` camera matrix (skew ignored, as in OpenCV).
        dist: ``(5,)`` distortion ``k1 k2 p1 p2 k3``.
        min_z: z is clamped to at least this, metres (keeps gradients finite).

    Returns:
        ``(..., 2)`` pixel coordinates.
    """
    if p_point_in_camera.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {tuple(p_point_in_camera.shape)}")
    z = p_point_in_camera[..., 2].clamp(min=min_z)
    x = p_point_in_camera[..., 0] / z
    y = p_point_in_camera[..., 1] / z
    x_d, y_d = _distort_xy(x, y, dist)
    u = K[0, 0] * x_d + K[0, 2]
    v = K[1, 1] * y_d + K[1, 2]
    return torch.stack([u, v], dim=-1)


# --------------------------------------------------------------------------------------
# Rigid transforms read from files
# --------------------------------------------------------------------------------------


def check_rigid_transform(T: ArrayLike, what: str, error: type[InputError] = InputFileError) -> np.ndarray:
    """Validate a rigid transform given as 3x4 or 4x4 (nested lists accepted).

    Args:
        T: the matrix.
        what: where it came from, used in the error message (``"<file>: key 'view_mtx'"``).
        error: the class raised: :class:`InputFileError` (the default) for a matrix read
            from a file, :class:`OptionError` for one the user passed as an argument.

    Returns:
        ``(4, 4)`` float64 homogeneous transform.

    Raises:
        InputError: (``error``) wrong shape, NaN, a bottom row other than ``[0, 0, 0, 1]``,
            or a rotation part that is not orthonormal with determinant +1 (tolerance 1e-3).
    """
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{what}: not a numeric matrix ({exc})") from None
    if M.shape not in ((3, 4), (4, 4)):
        raise error(f"{what}: expected a 3x4 or 4x4 matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise error(f"{what}: contains NaN or infinite values")
    if M.shape == (4, 4) and not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise error(f"{what}: bottom row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > _ROTATION_TOLERANCE or np.linalg.det(R) <= 0.0:
        raise error(
            f"{what}: rotation part is not a proper rotation (|R^T R - I| = {err:.2e}, "
            f"det = {np.linalg.det(R):.4f})"
        )
    out = np.eye(4)
    out[:3, :] = M[:3, :]
    return out


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a ``(4, 4)`` rigid transform (``R^T``, ``-R^T t``)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T_b_a: np.ndarray, p_point_in_a: np.ndarray) -> np.ndarray:
    """Apply a ``(4, 4)`` transform to ``(N, 3)`` points: ``p_b = R p_a + t``."""
    return p_point_in_a @ T_b_a[:3, :3].T + T_b_a[:3, 3]


# --------------------------------------------------------------------------------------
# Posed cameras
# --------------------------------------------------------------------------------------


class PosedCamera:
    """A camera placed in the world: its intrinsics and ``T_world_camera``.

    World points are taken to the camera frame by ``T_camera_world = invert_rigid(T_world_camera)``
    (``p_point_in_camera = R p_point_in_world + t``) and projected by the intrinsics, in
    numpy (:meth:`to_camera`, :meth:`project`) or torch (:meth:`to_camera_torch`,
    :meth:`project_torch`, differentiable in the points) with the same numbers.

    Args:
        intrinsics: the camera.
        T_world_camera: ``(4, 4)``: maps camera-frame points to the world.

    Raises:
        ValueError: ``T_world_camera`` is not ``(4, 4)`` (a programming error).
    """

    def __init__(self, intrinsics: CameraIntrinsics, T_world_camera: ArrayLike) -> None:
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_camera must be (4, 4), got {T.shape}")
        self.intrinsics = intrinsics
        self.T_world_camera = T
        self.T_camera_world = invert_rigid(T)
        self._torch: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def R_world_camera(self) -> np.ndarray:
        """``(3, 3)`` camera axes in the world frame (columns x right, y down, z forward)."""
        return self.T_world_camera[:3, :3]

    @property
    def p_camera_in_world(self) -> np.ndarray:
        """``(3,)`` optical centre in the world frame, metres."""
        return self.T_world_camera[:3, 3]

    def to_camera(self, p_point_in_world: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points -> camera frame, metres (float64)."""
        return transform_points(self.T_camera_world, np.asarray(p_point_in_world, dtype=np.float64))

    def project(self, p_point_in_world: np.ndarray) -> np.ndarray:
        """``(..., 2)`` distorted pixels of ``(..., 3)`` world points (NaN behind the camera)."""
        return self.intrinsics.project(self.to_camera(p_point_in_world))

    def to_camera_torch(self, p_point_in_world: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`to_camera`: ``(..., 3)`` tensor, same dtype and device."""
        key = (p_point_in_world.dtype, p_point_in_world.device)
        if key not in self._torch:
            R = torch.as_tensor(self.T_camera_world[:3, :3], dtype=key[0], device=key[1])
            t = torch.as_tensor(self.T_camera_world[:3, 3], dtype=key[0], device=key[1])
            self._torch[key] = (R, t)
        R, t = self._torch[key]
        return p_point_in_world @ R.T + t

    def project_torch(self, p_point_in_world: torch.Tensor, min_z: float = 1e-6) -> torch.Tensor:
        """Differentiable :meth:`project` (depths clamped to at least ``min_z`` metres,
        see :meth:`CameraIntrinsics.project_torch`)."""
        return self.intrinsics.project_torch(self.to_camera_torch(p_point_in_world), min_z=min_z)


def project_world_points(p_point_in_world: np.ndarray, T_world_camera: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """``(..., 2)`` distorted pixels of ``(..., 3)`` world points (NaN behind the camera):
    :meth:`PosedCamera.project`."""
    return PosedCamera(intrinsics, T_world_camera).project(p_point_in_world)


def _rt_to_matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """``(4, 4)`` transform from a Rodrigues vector ``(3,)`` and translation ``(3,)``."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    T[:3, 3] = tvec
    return T


def _matrix_to_rvec(T: np.ndarray) -> np.ndarray:
    """Rodrigues vector ``(3,)`` of the rotation part of a ``(4, 4)`` transform."""
    return cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].reshape(3)


# --------------------------------------------------------------------------------------
# PROX camera JSON
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ProxCameraJson:
    """Everything in one PROX calibration file.

    Attributes:
        intrinsics: the camera.
        T_camera_reference: ``(4, 4)`` from ``view_mtx``: reference frame -> this camera.
        T_camera_reference_projection: ``(4, 4)`` from ``R`` (Rodrigues) and ``T``.
    """

    intrinsics: CameraIntrinsics
    T_camera_reference: np.ndarray
    T_camera_reference_projection: np.ndarray


def _load_json(path: Path) -> Any:
    if not path.is_file():
        raise InputFileError(f"{path}: file not found")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: malformed JSON ({exc})") from None


def _key_array(data: dict[str, Any], key: str, path: Path, size: int | None = None) -> np.ndarray:
    """Fetch ``data[key]`` as a float array; with ``size``, flatten and check the count."""
    if key not in data:
        raise InputFileError(f"{path}: missing key '{key}'")
    try:
        arr = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(f"{path}: key '{key}' is not a numeric array: {data[key]!r}") from None
    if size is not None:
        arr = arr.reshape(-1)
        if arr.size != size:
            raise InputFileError(f"{path}: key '{key}' must have {size} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise InputFileError(f"{path}: key '{key}' contains NaN or infinite values")
    return arr


def _image_size(data: dict[str, Any], path: Path, default_size: tuple[int, int] | None) -> tuple[int, int]:
    has_w, has_h = "width" in data, "height" in data
    if has_w != has_h:
        raise InputFileError(f"{path}: has only one of the keys 'width' and 'height'")
    if has_w:
        return (data["width"], data["height"])
    if default_size is None:
        raise InputFileError(f"{path}: no 'width'/'height' keys and no default image size given")
    log.debug("%s: no width/height keys; using %dx%d", path, *default_size)
    return default_size


def read_prox_camera_json(
    path: str | os.PathLike[str], default_size: tuple[int, int] | None = None
) -> ProxCameraJson:
    """Read one PROX calibration file (``calibration/Color.json`` or ``IR.json``).

    Matrices may be nested lists; ``R`` may be a Rodrigues 3-vector or a 3x3 matrix.
    ``f``/``c`` are optional; when present and different from ``camera_mtx`` a warning is
    logged and ``camera_mtx`` is used (PROX's code uses ``camera_mtx`` only).

    Raises:
        InputFileError: missing file or key, malformed JSON, wrong shapes, NaN; the message
            names the file and the key.
    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict):
        raise InputFileError(f"{path}: expected a JSON object, got {type(data).__name__}")
    K_raw = _key_array(data, "camera_mtx", path)
    if K_raw.shape != (3, 3):
        raise InputFileError(f"{path}: key 'camera_mtx' must be 3x3, got shape {K_raw.shape}")
    dist_raw = _key_array(data, "k", path)
    width, height = _image_size(data, path, default_size)
    try:
        K = _parse_K(K_raw)
    except InputError as exc:
        raise InputFileError(f"{path}: key 'camera_mtx': {exc}") from None
    try:
        dist = _parse_dist(dist_raw)
    except InputError as exc:
        raise InputFileError(f"{path}: key 'k': {exc}") from None
    try:
        intrinsics = CameraIntrinsics(K=K, dist=dist, width=width, height=height)
    except InputError as exc:
        raise InputFileError(f"{path}: {exc}") from None
    _check_f_c(data, intrinsics, path)

    view = _key_array(data, "view_mtx", path)
    T_camera_reference = check_rigid_transform(view, f"{path}: key 'view_mtx'")
    T_projection = _read_rt(data, path)
    return ProxCameraJson(intrinsics, T_camera_reference, T_projection)


def _check_f_c(data: dict[str, Any], intrinsics: CameraIntrinsics, path: Path) -> None:
    for key, expected in (("f", (intrinsics.fx, intrinsics.fy)), ("c", (intrinsics.cx, intrinsics.cy))):
        if key in data:
            value = _key_array(data, key, path, size=2)
            if not np.allclose(value, expected, rtol=0.0, atol=1e-6):
                log.warning(
                    "%s: key '%s' = %s disagrees with camera_mtx %s; using camera_mtx (as PROX does)",
                    path, key, value.tolist(), list(expected),
                )


def _read_rt(data: dict[str, Any], path: Path) -> np.ndarray:
    R = _key_array(data, "R", path)
    T = _key_array(data, "T", path, size=3)
    if R.size == 3:
        M = _rt_to_matrix(R.reshape(3), T)
        return M
    if R.shape == (3, 3):
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = T
        return check_rigid_transform(M, f"{path}: keys 'R'/'T'")
    raise InputFileError(f"{path}: key 'R' must be a Rodrigues 3-vector or a 3x3 matrix, got shape {R.shape}")


def write_prox_camera_json(
    path: str | os.PathLike[str],
    intrinsics: CameraIntrinsics,
    T_camera_reference: np.ndarray | None = None,
    T_camera_reference_projection: np.ndarray | None = None,
) -> Path:
    """Write a PROX calibration file atomically (see :meth:`CameraIntrinsics.to_prox_json`)."""
    path = Path(path)
    T_view = (
        np.eye(4) if T_camera_reference is None else check_rigid_transform(T_camera_reference, "view_mtx", OptionError)
    )
    T_proj = (
        T_view
        if T_camera_reference_projection is None
        else check_rigid_transform(T_camera_reference_projection, "R/T", OptionError)
    )
    payload = {
        "camera_mtx": intrinsics.K.tolist(),
        "k": intrinsics.dist.tolist(),
        "f": [intrinsics.fx, intrinsics.fy],
        "c": [intrinsics.cx, intrinsics.cy],
        "view_mtx": T_view[:3, :].tolist(),
        "R": _matrix_to_rvec(T_proj).tolist(),
        "T": T_proj[:3, 3].tolist(),
        "width": intrinsics.width,
        "height": intrinsics.height,
    }
    return write_json(path, payload)


# --------------------------------------------------------------------------------------
# Kinect colour + depth pair
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class KinectCalibration:
    """Colour and depth (IR) cameras of one Kinect and the extrinsic between them.

    Attributes:
        color: colour camera intrinsics.
        depth: depth / IR camera intrinsics.
        T_color_depth: ``(4, 4)``: maps depth-camera points to colour-camera points
            (``p_point_in_color = R p_point_in_depth + t``); from the ``view_mtx`` keys.
        T_color_depth_projection: ``(4, 4)``: the same extrinsic as PROX uses it to find a
            depth point's colour pixel (from colour ``R``/``T``). Equal to ``T_color_depth``
            for consistent files; defaults to it.
    """

    color: CameraIntrinsics
    depth: CameraIntrinsics
    T_color_depth: np.ndarray
    T_color_depth_projection: np.ndarray | None = None

    def __post_init__(self) -> None:
        T = check_rigid_transform(self.T_color_depth, "T_color_depth", OptionError)
        object.__setattr__(self, "T_color_depth", T)
        if self.T_color_depth_projection is None:
            T_proj = T.copy()
        else:
            T_proj = check_rigid_transform(self.T_color_depth_projection, "T_color_depth_projection", OptionError)
        object.__setattr__(self, "T_color_depth_projection", T_proj)

    def isclose(self, other: KinectCalibration, atol: float = 1e-9) -> bool:
        """Whether both cameras and both extrinsics agree within ``atol``."""
        assert self.T_color_depth_projection is not None and other.T_color_depth_projection is not None
        return (
            self.color.isclose(other.color, atol)
            and self.depth.isclose(other.depth, atol)
            and np.allclose(self.T_color_depth, other.T_color_depth, rtol=0.0, atol=atol)
            and np.allclose(self.T_color_depth_projection, other.T_color_depth_projection, rtol=0.0, atol=atol)
        )

    @classmethod
    def from_prox_dir(
        cls,
        calib_dir: str | os.PathLike[str],
        color_size: tuple[int, int] = KINECT_COLOR_SIZE,
        depth_size: tuple[int, int] = KINECT_DEPTH_SIZE,
    ) -> KinectCalibration:
        """Read ``<calib_dir>/Color.json`` and ``<calib_dir>/IR.json``.

        ``T_color_depth = T_color_ref @ inv(T_ir_ref)`` from the two ``view_mtx`` keys, and
        ``T_color_depth_projection`` likewise from colour ``R``/``T`` (see the module doc).
        A warning is logged when the two disagree by more than 1 mm or 1e-3 rad.

        Args:
            calib_dir: the ``calibration`` folder.
            color_size, depth_size: ``(width, height)`` for files without size keys
                (genuine PROX files); Kinect v2 sizes by default.
        """
        calib_dir = Path(calib_dir)
        color_file = calib_dir / "Color.json"
        ir_file = calib_dir / "IR.json"
        color = read_prox_camera_json(color_file, default_size=color_size)
        ir = read_prox_camera_json(ir_file, default_size=depth_size)
        T_ref_ir = invert_rigid(ir.T_camera_reference)
        T_color_depth = color.T_camera_reference @ T_ref_ir
        T_projection = color.T_camera_reference_projection @ T_ref_ir
        _warn_if_extrinsics_differ(T_color_depth, T_projection, color_file)
        return cls(color.intrinsics, ir.intrinsics, T_color_depth, T_projection)

    def to_prox_dir(self, calib_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
        """Write ``Color.json`` and ``IR.json`` (IR camera = reference frame), atomically."""
        calib_dir = Path(calib_dir)
        color_path = write_prox_camera_json(
            calib_dir / "Color.json", self.color, self.T_color_depth, self.T_color_depth_projection
        )
        ir_path = write_prox_camera_json(calib_dir / "IR.json", self.depth)
        return color_path, ir_path


def _warn_if_extrinsics_differ(T_view: np.ndarray, T_projection: np.ndarray, path: Path) -> None:
    d_t = float(np.linalg.norm(T_view[:3, 3] - T_projection[:3, 3]))
    d_R = float(np.linalg.norm(cv2.Rodrigues(T_view[:3, :3] @ T_projection[:3, :3].T)[0]))
    if d_t > 1e-3 or d_R > 1e-3:
        log.warning(
            "%s: 'view_mtx' and 'R'/'T' differ by %.4f m / %.4f rad; point clouds use view_mtx "
            "for 3D and R/T to look up colour pixels, exactly as PROX does",
            path, d_t, d_R,
        )


def default_kinect_calibration() -> KinectCalibration:
    """Nominal Kinect v2 calibration (approximate; use a recording's own files when present).

    Colour 1920x1080, fx = fy = 1060, (cx, cy) = (960, 540); depth/IR 512x424, fx = fy = 365,
    (cx, cy) = (256, 212); no distortion. The colour optical centre sits 0.052 m along the
    depth camera's +x axis, so ``T_color_depth`` = identity rotation, ``t = (-0.052, 0, 0)``.
    """
    color = CameraIntrinsics(
        K=np.array([[1060.0, 0.0, 960.0], [0.0, 1060.0, 540.0], [0.0, 0.0, 1.0]]),
        dist=np.zeros(5),
        width=KINECT_COLOR_SIZE[0],
        height=KINECT_COLOR_SIZE[1],
    )
    depth = CameraIntrinsics(
        K=np.array([[365.0, 0.0, 256.0], [0.0, 365.0, 212.0], [0.0, 0.0, 1.0]]),
        dist=np.zeros(5),
        width=KINECT_DEPTH_SIZE[0],
        height=KINECT_DEPTH_SIZE[1],
    )
    T_color_depth = np.eye(4)
    T_color_depth[0, 3] = -KINECT_BASELINE_M
    return KinectCalibration(color=color, depth=depth, T_color_depth=T_color_depth)
