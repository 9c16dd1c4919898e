"""Which body points the fit evaluates, and how they meet the camera.

The fit never skins the whole mesh inside its optimisation loop: it evaluates one vertex
subset (:class:`FitPoints`) holding an even surface sample (depth and collision terms),
the BODY_25 vertex keypoints, the contact vertices (feet soles and gluteus) and the LEMO
markers. Visibility (which vertices face the camera and are not hidden) is computed from
the full mesh without gradients, a few times per fit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from lemo_phys.body.markers import SSM2_67, SSM2_81
from lemo_phys.body.model import POSE_CHUNK_FRAMES, BodyModel, BodyOutput, BodyParams, pose_motion
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration, PosedCamera
from lemo_phys.io.keypoints import BODY25_NAMES
from lemo_phys.io.body25 import body25_regressor, body25_sources

#: BODY_25 weights of the reprojection term (PROX: 1 for body joints; face points lower)
BODY25_WEIGHTS: dict[str, float] = {"Nose": 0.5, "REye": 0.3, "LEye": 0.3, "REar": 0.3, "LEar": 0.3}


@dataclass
class FitPoints:
    """Index bookkeeping of the evaluated vertex subset.

    Attributes:
        ids: ``(P,)`` body-model vertex ids evaluated in the loop.
        surface: ``(S,)`` positions in ``ids`` of the surface sample.
        keypoint: ``(11,)`` positions in ``ids`` of the BODY_25 vertex keypoints.
        contact: ``(C,)`` positions in ``ids`` of the contact vertices (soles + gluteus).
        contact_is_foot: ``(C,)`` bool, sole vertices among ``contact``.
        markers: ``(81,)`` positions in ``ids`` of the SSM2_81 markers.
        is_joint, joint_index: BODY_25 sources (see :func:`body25_sources`).
        weights: ``(25,)`` BODY_25 weights.
        regressed: ``(R,)`` BODY_25 indices that are vertex blends instead (the keypoint
            source's own points, :func:`lemo_phys.io.body25.body25_regressor`; empty for OpenPose).
        regressor_cols, regressor_weights: ``(R, k)`` positions in ``ids`` and weights of each
            blend (padded with weight 0).
    """

    ids: torch.Tensor
    surface: torch.Tensor
    keypoint: torch.Tensor
    contact: torch.Tensor
    contact_is_foot: torch.Tensor
    markers: torch.Tensor
    is_joint: np.ndarray
    joint_index: np.ndarray
    weights: torch.Tensor
    regressed: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.long))
    regressor_cols: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 1, dtype=torch.long))
    regressor_weights: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 1))

    @property
    def markers67(self) -> torch.Tensor:
        """``(67,)`` positions in ``ids`` of the SSM2_67 markers (the infiller's set)."""
        return self.markers[[SSM2_81.index(n) for n in SSM2_67]]


def contact_vertex_sets(model: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """``(feet, gluteus)`` contact-vertex ids of ``model`` (Anny sets or SMPL-X-style)."""
    if model.name == "anny":
        from lemo_phys.body.markers import anny_contact_sets

        sets = anny_contact_sets()
        feet = np.unique(np.concatenate([sets["left_sole"], sets["right_sole"]]))
        return feet, np.asarray(sets["gluteus"], dtype=np.int64)
    from lemo_phys.mocap.grounding import foot_sole_ids

    return np.concatenate(foot_sole_ids(model)).astype(np.int64), np.zeros(0, dtype=np.int64)


def make_fit_points(model: BodyModel, surface_stride: int = 12, keypoints_source: str = "openpose") -> FitPoints:
    """The vertex subset for ``model``: every ``surface_stride``-th vertex plus keypoint,
    contact and marker vertices (duplicates shared); BODY_25 points as ``keypoints_source``
    places them (:func:`lemo_phys.io.body25.body25_regressor`)."""
    is_joint, joint_index, vertex_id = body25_sources(model)
    kp_ids = vertex_id[~is_joint]
    feet, glut = contact_vertex_sets(model)
    marker_ids = np.asarray(model.marker_vertex_ids(SSM2_81), dtype=np.int64)
    surface_ids = np.arange(0, model.num_vertices, surface_stride, dtype=np.int64)
    blends = body25_regressor(model, keypoints_source)
    width = max([len(v) for v, _ in blends.values()], default=1)
    blend_ids = np.zeros((len(blends), width), np.int64)
    blend_w = np.zeros((len(blends), width))
    for r, (v, w) in enumerate(blends.values()):
        blend_ids[r, : len(v)], blend_w[r, : len(v)] = v, w
        blend_ids[r, len(v) :] = v[0]
    groups = [surface_ids, kp_ids, feet, glut, marker_ids, blend_ids.reshape(-1)]
    ids, inverse = np.unique(np.concatenate(groups), return_inverse=True)
    bounds = np.cumsum([0] + [len(g) for g in groups])
    pos = [torch.as_tensor(inverse[a:b], dtype=torch.long) for a, b in zip(bounds[:-1], bounds[1:])]
    weights = torch.tensor([BODY25_WEIGHTS.get(n, 1.0) for n in BODY25_NAMES], dtype=torch.float32)
    return FitPoints(
        ids=torch.as_tensor(ids, dtype=torch.long), surface=pos[0], keypoint=pos[1],
        contact=torch.cat([pos[2], pos[3]]),
        contact_is_foot=torch.cat([torch.ones(len(feet), dtype=torch.bool), torch.zeros(len(glut), dtype=torch.bool)]),
        markers=pos[4], is_joint=is_joint, joint_index=joint_index, weights=weights,
        regressed=torch.as_tensor([BODY25_NAMES.index(n) for n in blends], dtype=torch.long),
        regressor_cols=pos[5].reshape(len(blends), width), regressor_weights=torch.as_tensor(blend_w, dtype=torch.float32),
    )  # fmt: skip


def body25_points(out: BodyOutput, pts: FitPoints) -> torch.Tensor:
    """``(T, 25, 3)`` BODY_25 keypoint positions from a forward pass over ``pts.ids``."""
    T = out.joints.shape[0]
    kp = out.joints.new_empty((T, 25, 3))
    kp[:, pts.is_joint] = out.joints[:, pts.joint_index[pts.is_joint]]
    kp[:, ~pts.is_joint] = out.vertices[:, pts.keypoint]
    if len(pts.regressed):
        w = pts.regressor_weights.to(out.vertices.dtype)
        kp[:, pts.regressed] = torch.einsum("trkd,rk->trd", out.vertices[:, pts.regressor_cols], w)
    return kp


#: The fit clamps camera-frame depths to at least this (m) before projecting.
PROJECTION_MIN_DEPTH_M = 0.05


class CameraProjector:
    """The fit's colour camera: world points -> pixels, torch, differentiable
    (:class:`lemo_phys.io.camera.PosedCamera`, depths clamped at :data:`PROJECTION_MIN_DEPTH_M`).

    Args:
        intrinsics: the colour camera (with its distortion).
        T_world_camera: ``(4, 4)`` colour camera -> world.
        dtype: dtype of :attr:`p_camera_in_world` (the optical centre, world frame).
    """

    def __init__(self, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray, dtype: torch.dtype = torch.float32):
        self.camera = PosedCamera(intrinsics, T_world_camera)
        self.intrinsics = intrinsics
        self.p_camera_in_world = torch.tensor(self.camera.p_camera_in_world, dtype=dtype)

    def to_camera(self, p_world: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world -> colour-camera frame, metres."""
        return self.camera.to_camera_torch(p_world)

    def project(self, p_world: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world points -> ``(..., 2)`` pixels."""
        return self.camera.project_torch(p_world, min_z=PROJECTION_MIN_DEPTH_M)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(T, V, 3)`` unit area-weighted vertex normals of ``vertices (T, V, 3)``."""
    from scipy.sparse import csr_matrix

    v = np.asarray(vertices, dtype=np.float32)
    T, V = v.shape[:2]
    F = len(faces)
    incidence = csr_matrix((np.ones(3 * F, np.float32), (faces.T.reshape(-1), np.tile(np.arange(F), 3))), shape=(V, F))
    tri = v[:, faces]  # (T, F, 3, 3)
    fn = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])  # (T, F, 3)
    n = (incidence @ fn.transpose(1, 0, 2).reshape(F, T * 3)).reshape(V, T, 3).transpose(1, 0, 2)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def depth_hidden(
    p_world: np.ndarray,
    depth: np.ndarray,
    calibration: KinectCalibration,
    T_world_camera: np.ndarray,
    margin_m: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """Which points something nearer hides, as seen by the depth camera.

    Args:
        p_world: ``(T, P, 3)`` world points, metres.
        depth: ``(T, H_d, W_d)`` depth images, metres, 0 = no reading.
        calibration: the Kinect calibration (depth intrinsics and the depth -> colour extrinsic).
        T_world_camera: ``(4, 4)`` colour camera -> world.
        margin_m: a point is hidden when the measured depth is nearer by more than this (LEMO: 0.1 m).

    Returns:
        ``hidden (T, P)`` bool and ``measured (T, P)`` bool (a depth reading exists at the pixel).
    """
    depth_camera = PosedCamera(calibration.depth, np.asarray(T_world_camera, dtype=np.float64) @ calibration.T_color_depth)
    p = np.asarray(p_world, dtype=np.float64)
    p_depth = depth_camera.to_camera(p)
    uv = calibration.depth.project(p_depth)
    h, w = depth.shape[1:]
    ok = np.isfinite(uv).all(-1)
    u = np.where(ok, np.round(uv[..., 0]), -1).astype(np.int64)
    v = np.where(ok, np.round(uv[..., 1]), -1).astype(np.int64)
    inside = ok & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    t_idx = np.broadcast_to(np.arange(p.shape[0])[:, None], u.shape)
    d = np.zeros(u.shape, np.float32)
    d[inside] = depth[t_idx[inside], v[inside], u[inside]]
    measured = inside & (d > 0)
    hidden = measured & (d < p_depth[..., 2] - margin_m)
    return hidden, measured


def in_person_mask(p_world: np.ndarray, masks: np.ndarray, downsample: int, projector: CameraProjector) -> np.ndarray:
    """``(T, P)`` bool: the point projects onto the (downsampled) person mask of its frame."""
    with torch.no_grad():
        uv = projector.project(torch.as_tensor(np.asarray(p_world), dtype=torch.float32)).numpy()
    h, w = masks.shape[1:]
    u = np.floor(uv[..., 0] / downsample).astype(np.int64)
    v = np.floor(uv[..., 1] / downsample).astype(np.int64)
    inside = np.isfinite(uv).all(-1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    t_idx = np.broadcast_to(np.arange(uv.shape[0])[:, None], u.shape)
    out = np.zeros(u.shape, bool)
    out[inside] = masks[t_idx[inside], v[inside], u[inside]]
    return out


def full_vertices(model: BodyModel, params: BodyParams, chunk: int = POSE_CHUNK_FRAMES) -> np.ndarray:
    """``(T, V, 3)`` all vertices without gradients (chunked by :func:`pose_motion`), float32."""
    return pose_motion(model, params, all_vertices=True, chunk=chunk, dtype=np.float32)[1]


@dataclass(frozen=True)
class NormalStencil:
    """What the normals of a vertex subset need: the faces incident to those vertices and the
    vertices of those faces.

    Attributes:
        pose_ids: ``(K,)`` body-model vertex ids to pose (every vertex of an incident face).
        faces: ``(F', 3)`` the incident faces (in the mesh's order), indices into ``pose_ids``.
        rows: ``(n,)`` position in ``pose_ids`` of each vertex of the subset, in its order.
    """

    pose_ids: np.ndarray
    faces: np.ndarray
    rows: np.ndarray


def normal_stencil(faces: np.ndarray, ids: np.ndarray) -> NormalStencil:
    """The :class:`NormalStencil` of vertex ids ``ids (n,)`` on the mesh ``faces (F, 3)``.

    The area-weighted normal of a vertex sums over its incident faces only, so
    :func:`vertex_normals` on the stencil gives the same normals at ``rows`` as on the whole
    mesh, for a fraction of the vertices and faces."""
    faces = np.asarray(faces, dtype=np.int64)
    ids = np.asarray(ids, dtype=np.int64)
    wanted = np.zeros(int(max(faces.max(), ids.max())) + 1, bool)
    wanted[ids] = True
    incident = faces[wanted[faces].any(1)]
    pose_ids, local = np.unique(np.concatenate([incident.reshape(-1), ids]), return_inverse=True)
    n_f = incident.size
    return NormalStencil(pose_ids=pose_ids, faces=local[:n_f].reshape(-1, 3), rows=local[n_f:])


def stencil_vertices_normals(model: BodyModel, params: BodyParams, stencil: NormalStencil, chunk: int = POSE_CHUNK_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (T, n, 3), unit normals (T, n, 3))`` float32 of the stencil's vertex subset
    (:func:`normal_stencil`), posed without gradients (chunked by :func:`pose_motion`)."""
    posed = pose_motion(model, params, vertex_ids=stencil.pose_ids, chunk=chunk, dtype=np.float32)[1]
    normals = vertex_normals(posed, stencil.faces)
    return posed[:, stencil.rows], normals[:, stencil.rows]
