"""The Anny body model backend (default; Apache-2.0 code, CC0 assets, offline).

Which joints are optimised
--------------------------
Anny's rig has 104 bones (fingers, toes, twist bones, eyes). lemo-phys drives the 21
bones below with 3-DoF rotations and keeps all others at their rest orientation
(fingers, face and eyes fixed; twist bones follow their parent). The names and order
match SMPL's 21 body joints so priors, mappings and reports share one vocabulary:

==================  ===============================================
joint               Anny bone(s)
==================  ===============================================
left/right_hip      upperleg01.L/R
spine1              spine04
left/right_knee     lowerleg01.L/R
spine2              spine02
left/right_ankle    foot.L/R
spine3              spine01
left/right_foot     toe1-1 … toe5-1 .L/R (one rotation shared by the five toes)
neck                neck01
left/right_collar   clavicle.L/R
head                head
left/right_shoulder upperarm01.L/R
left/right_elbow    lowerarm01.L/R
left/right_wrist    wrist.L/R
==================  ===============================================

Shape parameters (``betas``) are Anny's six phenotype values in [0, 1]: gender, age,
muscle, weight, height, proportions (0.5 = average). Local changes are not used.

Anny's rest pose is an A-pose, z-up, facing -y, left side at +x, pelvis near the origin.
"""

from __future__ import annotations

import logging
import os
from typing import Sequence

import numpy as np
import torch

from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyOutput, BodyParams
from lemo_phys.body.rotations import axis_angle_to_matrix
from lemo_phys.errors import MissingModelFilesError, OptionError
from lemo_phys.paths import cache_dir

log = logging.getLogger(__name__)

#: optimised joint -> Anny bones it rotates (the first is the joint's own bone)
ANNY_JOINT_BONES: dict[str, tuple[str, ...]] = {
    "left_hip": ("upperleg01.L",),
    "right_hip": ("upperleg01.R",),
    "spine1": ("spine04",),
    "left_knee": ("lowerleg01.L",),
    "right_knee": ("lowerleg01.R",),
    "spine2": ("spine02",),
    "left_ankle": ("foot.L",),
    "right_ankle": ("foot.R",),
    "spine3": ("spine01",),
    "left_foot": tuple(f"toe{i}-1.L" for i in range(1, 6)),
    "right_foot": tuple(f"toe{i}-1.R" for i in range(1, 6)),
    "neck": ("neck01",),
    "left_collar": ("clavicle.L",),
    "right_collar": ("clavicle.R",),
    "head": ("head",),
    "left_shoulder": ("upperarm01.L",),
    "right_shoulder": ("upperarm01.R",),
    "left_elbow": ("lowerarm01.L",),
    "right_elbow": ("lowerarm01.R",),
    "left_wrist": ("wrist.L",),
    "right_wrist": ("wrist.R",),
}
ANNY_JOINT_NAMES: tuple[str, ...] = tuple(ANNY_JOINT_BONES)
#: canonical joint -> Anny bones whose rest heads (averaged) give its position
ANNY_CANONICAL_HEADS: dict[str, tuple[str, ...]] = {"pelvis": ("root",), **ANNY_JOINT_BONES}
ANNY_BETA_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")


def _anny_cache_dir() -> str:
    path = cache_dir("anny")
    return str(path)


def _anny_cache_built(cache: str) -> bool:
    """True when Anny's model-data cache has been built in ``cache`` (its compact model file)."""
    from pathlib import Path

    return any(Path(cache).glob("v*/build_compact_model_data_*.safetensors"))


def build_anny(dtype: torch.dtype = torch.float32):
    """Construct Anny's torch module with its cache under the lemo-phys cache dir.

    The first construction on a machine builds ~800 MB of cached model data (about a
    minute); later ones load it in under a second.
    """
    os.environ.setdefault("ANNY_CACHE_DIR", _anny_cache_dir())
    try:
        import anny
        from anny.paths import set_anny_cache_path
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise MissingModelFilesError(
            "the 'anny' package is not installed: run scripts/setup or `pip install anny`"
        ) from exc
    set_anny_cache_path(os.environ["ANNY_CACHE_DIR"])
    if _anny_cache_built(os.environ["ANNY_CACHE_DIR"]):
        log.debug("loading Anny from its cache in %s", os.environ["ANNY_CACHE_DIR"])
    else:
        log.info("loading Anny (first use on this machine builds its cache, ~1 min, ~800 MB in %s)", os.environ["ANNY_CACHE_DIR"])
    from lemo_phys.utils.logs import init_warp_quietly

    init_warp_quietly()  # Anny's skinning imports Warp: no banner / CUDA warning unless -v
    model = anny.Anny(rig="anny", topology="anny", local_changes="none", phenotypes="default")
    return model.to(dtype).eval()


#: frames per skinning product of the one-shape path (:meth:`AnnyBody._skin_nodes`); a fixed
#: block keeps a frame's rounding independent of the call's frame count. 1150 vertices x 100
#: frames, one thread, forward / forward + backward: 8-frame blocks 3.2 / 7.9 ms, one product
#: over all frames 1.8 / 5.5 ms (frame-count dependent), one product per frame 13-16 / 42-73 ms
SKIN_BLOCK_FRAMES = 8
#: fewest vertex rows of one such product: MKL takes another kernel (other rounding) for a handful
#: of rows (1 and 3 rows differed from the same rows of a 13718-row product; 17 and more did not)
SKIN_MIN_ROWS = 32


class AnnyBody(BodyModel):
    """Anny backend of :class:`BodyModel` (see the module docstring)."""

    name = "anny"

    def __init__(self, dtype: torch.dtype = torch.float32, anny_module: torch.nn.Module | None = None) -> None:
        super().__init__()
        self.anny = anny_module if anny_module is not None else build_anny(dtype)
        for p in self.anny.parameters():
            p.requires_grad_(False)
        self.dtype = dtype
        bone_labels: list[str] = list(self.anny.bone_labels)
        self.bone_labels = tuple(bone_labels)
        self.bone_parents = tuple(int(p) for p in self.anny.bone_parents)
        self.bone_parents_t = torch.tensor([max(p, 0) for p in self.bone_parents])
        index = {b: i for i, b in enumerate(bone_labels)}
        self.joint_names = ANNY_JOINT_NAMES
        self.beta_names = ANNY_BETA_NAMES
        if list(self.anny.phenotype_labels) != list(ANNY_BETA_NAMES):
            raise MissingModelFilesError(
                f"this Anny version exposes phenotypes {self.anny.phenotype_labels}, expected {ANNY_BETA_NAMES}; "
                "install the version pinned by lemo-phys (scripts/setup)"
            )
        # Which optimised joint (1-based; 0 = none) rotates each bone.
        bone_joint = torch.zeros(len(bone_labels), dtype=torch.long)
        for j, bones in enumerate(ANNY_JOINT_BONES.values()):
            for b in bones:
                bone_joint[index[b]] = j + 1
        self.register_buffer("_bone_joint", bone_joint, persistent=False)
        # Part (0 = root/pelvis, j+1 = optimised joint j) of every bone: nearest driven ancestor.
        part = []
        for i in range(len(bone_labels)):
            k = i
            while k >= 0 and int(bone_joint[k]) == 0:
                k = self.bone_parents[k]
            part.append(0 if k < 0 else int(bone_joint[k]))
        self.bone_part = torch.tensor(part, dtype=torch.long)
        # joint parents in ("root",) + joint_names indexing
        parents = []
        for bones in ANNY_JOINT_BONES.values():
            parents.append(part[self.bone_parents[index[bones[0]]]])
        self.joint_parents = tuple(parents)
        # canonical joint positions = mean of bone heads
        heads = torch.zeros(len(CANONICAL_JOINTS), len(bone_labels), dtype=dtype)
        for c, name in enumerate(CANONICAL_JOINTS):
            bones = ANNY_CANONICAL_HEADS[name]
            for b in bones:
                heads[c, index[b]] = 1.0 / len(bones)
        self.register_buffer("_head_regressor", heads, persistent=False)
        # dense skinning weights (V, B) built once (sparse 9 per vertex in Anny)
        V = int(self.anny.template_vertices.shape[0])
        W = torch.zeros(V, len(bone_labels), dtype=dtype)
        W.scatter_add_(1, self.anny.vertex_bone_indices.long(), self.anny.vertex_bone_weights.to(dtype))
        self.register_buffer("_bone_weights", W, persistent=False)
        self._faces = self.anny.get_triangular_faces().cpu().numpy().astype(np.int64)
        self._setup_reduced_tree()

    # ---------------------------------------------------------------- properties
    @property
    def _marker_table(self) -> dict[str, int]:
        from lemo_phys.body.markers import anny_marker_table

        return anny_marker_table()

    @property
    def marker_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(self._marker_table)

    @property
    def num_vertices(self) -> int:
        return int(self._bone_weights.shape[0])

    def default_betas(self) -> torch.Tensor:
        return torch.full((1, len(ANNY_BETA_NAMES)), 0.5, dtype=self.dtype)

    def skinning_weights(self) -> torch.Tensor:
        parts = torch.zeros(self.num_vertices, 1 + self.num_joints, dtype=self.dtype)
        parts.index_add_(1, self.bone_part, self._bone_weights)
        return parts

    def marker_vertex_ids(self, names: Sequence[str] | None = None) -> np.ndarray:
        names = self.marker_names if names is None else names
        missing = [n for n in names if n not in self._marker_table]
        if missing:
            raise OptionError(f"unknown marker(s) {missing}; Anny has {len(self.marker_names)} markers: {', '.join(self.marker_names)}")
        return np.array([self._marker_table[n] for n in names], dtype=np.int64)

    # ---------------------------------------------------------------- rest model
    def _blend_coeffs(self, betas: torch.Tensor) -> torch.Tensor:
        betas = betas.to(self.dtype)
        zeros = betas.new_zeros(betas.shape[0], 0)
        return self.anny._get_phenotype_blendshape_coefficients(betas, zeros, zeros)

    def rest_vertices(self, betas: torch.Tensor) -> torch.Tensor:
        return self.anny.get_rest_vertices(self._blend_coeffs(betas))

    def _rest_subset(self, coeffs: torch.Tensor, ids: torch.Tensor | None) -> torch.Tensor:
        """``(S, N, 3)`` rest vertices ``ids`` (all when None) for blendshape coefficients ``(S, C)``."""
        template, blend = self._blend_subset(ids)
        return template[None] + (coeffs @ blend).reshape(coeffs.shape[0], -1, 3)

    def _blend_subset(self, ids: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(template (N, 3), blendshapes (C, 3N))`` of vertices ``ids`` (all when None), cached
        per id set (the fit poses the same subset every evaluation)."""
        key = None if ids is None else hash(ids.numpy().tobytes())
        cache: dict = self.__dict__.setdefault("_blend_cache", {})
        hit = cache.get(key)
        if hit is not None and (ids is None or torch.equal(hit[0], ids)):
            return hit[1], hit[2]
        template = self.anny.template_vertices
        blend = self.anny.blendshapes
        if ids is not None:
            template, blend = template[ids], blend[:, ids]
        entry = (ids, template, blend.reshape(blend.shape[0], -1).contiguous())
        cache[key] = entry
        while len(cache) > 8:
            cache.pop(next(iter(cache)))
        return entry[1], entry[2]

    # ---------------------------------------------------------------- forward
    def _setup_reduced_tree(self) -> None:
        """Precompute the tree of driven bones used by the fast forward kinematics.

        Undriven bones keep identity deltas, so in Anny's ``local-ref`` kinematics
        (``W_c = W_p Q_p^-1 Q_c D'_c``) a chain of them telescopes into a constant
        transform. Posing therefore only needs the root and the 25 driven bones:
        ``W_c = W_a K_c D'_c`` with ``a`` the nearest driven ancestor, ``K_c = W0_a^-1 W0_c``
        from one forward pass at identity deltas, and ``D'_c = U_c^T R_c U_c``.
        """
        bone_joint = self._bone_joint.tolist()
        nodes = [0] + [b for b in range(len(self.bone_labels)) if bone_joint[b] > 0]
        node_col = {b: i for i, b in enumerate(nodes)}
        # nearest driven-or-root ancestor-or-self of every bone
        drv = []
        for b in range(len(self.bone_labels)):
            k = b
            while k > 0 and bone_joint[k] == 0:
                k = self.bone_parents[k]
            drv.append(max(k, 0))
        node_parent = [-1] + [drv[self.bone_parents[b]] for b in nodes[1:]]
        depth = {0: 0}
        for b in nodes[1:]:
            depth[b] = depth[node_parent[node_col[b]]] + 1 if node_parent[node_col[b]] in depth else None
        # nodes are in topological order (Anny lists parents first), so depth is defined
        levels: list[list[int]] = []
        for b in nodes[1:]:
            d = depth[b]
            while len(levels) < d:
                levels.append([])
            levels[d - 1].append(b)
        self._nodes = torch.tensor(nodes)
        self._node_joint = torch.tensor([bone_joint[b] for b in nodes])  # 0 for the root
        self._levels = [torch.tensor(lv) for lv in levels]
        self._level_parent_cols = []
        order = [0]
        for lv in levels:
            col = {b: i for i, b in enumerate(order)}
            self._level_parent_cols.append(torch.tensor([col[node_parent[node_col[b]]] for b in lv]))
            order.extend(lv)
        self._order = torch.tensor(order)  # bone id of each column of the assembled node tensor
        col = {b: i for i, b in enumerate(order)}
        self._drv_col = torch.tensor([col[drv[b]] for b in range(len(self.bone_labels))])
        self._drv_bone = torch.tensor(drv)
        # canonical joints as a regressor over the node columns
        self._head_regressor_nodes = self._head_regressor[:, self._order]
        # the same as (head node columns (C, k), weights (C, k)), padded with weight 0
        nz = [torch.nonzero(row).squeeze(1) for row in self._head_regressor_nodes]
        k = max(len(c) for c in nz)
        self._head_cols = torch.stack([torch.cat([c, c.new_zeros(k - len(c))]) for c in nz])
        self._head_w = torch.stack([torch.cat([row[c], row.new_zeros(k - len(c))]) for row, c in zip(self._head_regressor_nodes, nz)])
        index = {b: i for i, b in enumerate(self.bone_labels)}
        self._canon_node_col = torch.tensor([col[index[ANNY_CANONICAL_HEADS[c][0]]] for c in CANONICAL_JOINTS])
        ref = self.anny.reference_bone_orientations
        self._U = ref.to(self.dtype) if ref is not None else None
        if self._U is not None and not torch.allclose(self._U[0], torch.eye(3, dtype=self.dtype), atol=1e-6):
            raise MissingModelFilesError("unexpected Anny rig: the root reference orientation is not the identity")

    def _rest_bone_poses(self, coeffs: torch.Tensor) -> torch.Tensor:
        """``(S, B, 4, 4)`` rest bone poses for blendshape coefficients ``(S, C)``.

        Same result as ``anny.get_rest_model(coeffs)["rest_bone_poses"]`` (a test checks
        it) without computing all 13718 rest vertices, which the kinematics do not need.
        Only Anny's ``cached`` bone orientations are handled here; other rigs use Anny's call.
        """
        a = self.anny
        if a.bone_orientation != "cached":
            return a.get_rest_model(coeffs)["rest_bone_poses"]
        import roma

        heads = a.template_bone_heads[None] + torch.einsum("cpd,bc->bpd", a.bone_heads_blendshapes, coeffs)
        M = a.bone_template_orientation_matrices[None] + torch.einsum("ba,akij->bkij", coeffs, a.bone_orientation_blendshapes)
        R = roma.special_procrustes(M)
        if a.rest_orientation_refiner is not None:
            R = a.rest_orientation_refiner(R, heads)
        if a.root_identity_orientation:
            R = torch.cat([torch.eye(3, dtype=R.dtype).expand(R.shape[0], 1, 3, 3), R[:, 1:]], 1)
        top = torch.cat([R, heads[..., None]], -1)
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=R.dtype).expand(*R.shape[:2], 1, 4)
        return torch.cat([top, bottom], -2)

    def _shape_state(self, betas: torch.Tensor) -> tuple:
        """Shape-dependent quantities of the kinematics, cached while ``betas`` is unchanged.

        Returns ``(coeffs, P rest bone poses (S, B, 4, 4), W0 (S, B, 4, 4) poses at identity
        deltas, W0^-1, [K per level])``. The cache is used only for betas that do not
        require gradients (a fixed shape), keyed on the tensor's identity and version.
        """
        key = (id(betas), betas._version, tuple(betas.shape))
        cached = getattr(self, "_shape_cache", None)
        if not betas.requires_grad and cached is not None and cached[0] == key and cached[1] is betas:
            return cached[2]
        coeffs = self._blend_coeffs(betas)
        P = self._rest_bone_poses(coeffs)  # (S, B, 4, 4), S = 1 or T
        S = P.shape[0]
        eye4 = torch.eye(4, dtype=self.dtype)
        _, W0 = self.anny.get_bone_transforms(eye4.expand(S, len(self.bone_labels), 4, 4), P)
        W0_inv = torch.linalg.inv(W0)
        K_levels = [W0_inv.index_select(1, self._drv_bone[self.bone_parents_t[lv]]) @ W0[:, lv] for lv in self._levels]
        state = (coeffs, P, W0, W0_inv, K_levels)
        if not betas.requires_grad:
            self._shape_cache = (key, betas, state)
        return state

    def bone_transforms(self, params: BodyParams, all_bones: torch.Tensor | None = None, state: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Forward kinematics.

        Returns ``(W_nodes (T, N, 4, 4)`` world poses of the root and driven bones in
        ``self._order``, ``T_bone (T, B', 4, 4)`` rest-to-posed skinning transforms of the
        bones ``all_bones`` (all when None; empty when ``all_bones`` has no entries),
        ``coeffs`` blendshape coefficients, ``rest_bone_poses``, ``W0^-1`` inverse bone
        poses at identity deltas). ``state``: :meth:`_shape_state` of ``params.betas`` when the
        caller has it already.
        """
        T = params.num_frames
        coeffs, P, W0, W0_inv, K_levels = self._shape_state(params.betas) if state is None else state
        eye4 = torch.eye(4, dtype=self.dtype)
        U = self._U if self._U is not None else P[0, :, :3, :3]
        # Rigid transforms as (rotation (..., 3, 3), translation (..., 3)) pairs:
        # W_c = W_a K_c D'_c  =>  R_c = R_a (K_R D'_c),  t_c = R_a K_t + t_a.
        R_cat = axis_angle_to_matrix(params.global_orient.to(self.dtype))[:, None]
        t_cat = (P[:, 0, :3, 3].expand(T, 3) + params.transl.to(self.dtype))[:, None]
        R_joint = axis_angle_to_matrix(params.body_pose.to(self.dtype))  # (T, J, 3, 3)
        for lv, pcols, K in zip(self._levels, self._level_parent_cols, K_levels):
            Ul = U[lv]
            D = Ul.transpose(-1, -2) @ R_joint.index_select(1, self._bone_joint[lv] - 1) @ Ul  # (T, n, 3, 3)
            R_p, t_p = R_cat.index_select(1, pcols), t_cat.index_select(1, pcols)
            R_lv = R_p @ (K[..., :3, :3] @ D)
            t_lv = (R_p @ K[..., :3, 3:])[..., 0] + t_p
            R_cat = torch.cat([R_cat, R_lv], 1)
            t_cat = torch.cat([t_cat, t_lv], 1)
        W_cat = torch.cat([torch.cat([R_cat, t_cat[..., None]], -1), eye4[3:].expand(T, R_cat.shape[1], 1, 4)], -2)
        if all_bones is None:
            all_bones = torch.arange(len(self.bone_labels))
        if len(all_bones):
            K_all = W0_inv.index_select(1, self._drv_bone[all_bones]) @ W0[:, all_bones]
            W_all = W_cat.index_select(1, self._drv_col[all_bones]) @ K_all
            T_bone = W_all @ torch.linalg.inv(P[:, all_bones])
        else:
            T_bone = W_cat.new_zeros(T, 0, 4, 4)
        return W_cat, T_bone, coeffs, P, W0_inv

    def _pose(self, params: BodyParams, ids: torch.Tensor | None, return_vertices: bool, marker_ids: torch.Tensor | None) -> BodyOutput:
        wanted: list[torch.Tensor | None] = []
        if return_vertices:
            wanted.append(ids)
        if marker_ids is not None:
            wanted.append(marker_ids)
        all_ids = None if any(w is None for w in wanted) else (torch.cat(wanted) if wanted else torch.zeros(0, dtype=torch.long))
        # one shape for all frames: skin in node space (_skin_nodes), no per-bone transforms
        node_space = bool(wanted) and params.betas.shape[0] == 1
        if node_space or not wanted:
            used = torch.zeros(0, dtype=torch.long)
            W = None
        else:
            W = self._bone_weights if all_ids is None else self._bone_weights[all_ids]
            used = torch.nonzero(W.sum(0) > 0).squeeze(1)
        state = self._shape_state(params.betas)
        W_nodes, T_bone, coeffs, _, W0_inv = self.bone_transforms(params, used, state)
        joints = self._joints(W_nodes)
        # orientation relative to rest: W_c W0_c^-1 (rest orientations are not the identity)
        cols = self._canon_node_col
        R_rel = W_nodes[:, cols, :3, :3] @ W0_inv[:, self._order[cols], :3, :3]
        out = BodyOutput(joints=joints, joint_rotations=R_rel)
        if not wanted:
            return out
        if node_space:
            verts = self._skin_nodes(W_nodes, params.betas, state, all_ids)
        else:
            assert W is not None
            verts = self._skin(T_bone, W[:, used], coeffs, all_ids)
        return self._attach_vertices(out, verts, ids, marker_ids, all_ids, return_vertices)

    def _joints(self, W_nodes: torch.Tensor) -> torch.Tensor:
        """``(T, 22, 3)`` canonical joints, the weighted bone heads of ``_head_regressor_nodes``
        summed term by term (elementwise, so a frame's joints do not depend on ``T``; a
        matrix product over the frames rounds differently for different ``T``)."""
        heads = W_nodes[..., :3, 3]  # (T, A, 3)
        joints = None
        for k in range(self._head_cols.shape[1]):
            term = heads.index_select(1, self._head_cols[:, k]) * self._head_w[:, k, None]
            joints = term if joints is None else joints + term
        assert joints is not None
        return joints

    def _skin(self, T_bone: torch.Tensor, W: torch.Tensor, coeffs: torch.Tensor, ids: torch.Tensor | None) -> torch.Tensor:
        """Linear blend skinning of vertices ``ids`` (all when None): ``(T, N, 3)``.

        ``T_bone (T, B', 4, 4)`` are the transforms of the bones with weight, ``W (N, B')``.
        The reference form of :meth:`_skin_nodes` (and the path for per-frame shapes).
        """
        rest = self._rest_subset(coeffs, ids)  # (1|T, N, 3)
        A = T_bone[:, :, :3, :].reshape(T_bone.shape[0], T_bone.shape[1], 12)
        M = torch.matmul(W, A).reshape(T_bone.shape[0], -1, 3, 4)  # (T, N, 3, 4)
        return torch.einsum("tnij,tnj->tni", M[..., :3], rest.expand(T_bone.shape[0], -1, -1)) + M[..., 3]

    # ---------------------------------------------------------------- node-space skinning
    def _bone_to_node(self, state: tuple) -> torch.Tensor:
        """``(B, 4, 4)`` per bone ``C_b = K_b P_b^-1`` with ``K_b = W0_a^-1 W0_b`` (``a`` the bone's
        nearest driven-or-root ancestor) of the first shape of ``state`` (:meth:`_shape_state`):
        the bone's skinning transform is ``W_a C_b``, so ``C_b`` maps a rest point into the frame
        of node ``a`` and depends on the shape only."""
        _, P, W0, W0_inv, _ = state
        return (W0_inv[0].index_select(0, self._drv_bone) @ W0[0]) @ torch.linalg.inv(P[0])

    def _node_rest(self, betas: torch.Tensor, state: tuple, ids: torch.Tensor | None) -> torch.Tensor:
        """``(N, A * 4)``: per vertex of ``ids`` (all when None) and node ``a`` of ``self._order``,
        ``q_na = sum over bones b driven by a of w_nb C_b r_n`` (``r_n`` the homogeneous rest
        vertex), so that a posed vertex is ``sum_a W_a[:3] q_na`` (linear blend skinning regrouped
        by the pose-dependent factor). Cached for a shape that needs no gradients."""
        cache = None
        key = None if ids is None else hash(ids.numpy().tobytes())
        if not betas.requires_grad:
            shape_key = (id(betas), betas._version, tuple(betas.shape))
            cache = getattr(self, "_node_rest_cache", None)
            if cache is None or cache[0] != shape_key or cache[1] is not betas:
                cache = self._node_rest_cache = (shape_key, betas, {})
            hit = cache[2].get(key)
            if hit is not None and (ids is None or torch.equal(hit[0], ids)):
                return hit[1]
        C = self._bone_to_node(state)  # (B, 4, 4)
        rest = self._rest_subset(state[0][:1], ids)[0]  # (N, 3)
        idx = self.anny.vertex_bone_indices.long()
        w = self.anny.vertex_bone_weights.to(self.dtype)
        if ids is not None:
            idx, w = idx[ids], w[ids]
        n = rest.shape[0]
        C_vb = C.reshape(C.shape[0], 16).index_select(0, idx.reshape(-1)).reshape(n, -1, 4, 4)  # (N, k, 4, 4)
        Cr = (C_vb * torch.cat([rest, rest.new_ones(n, 1)], -1)[:, None, None, :]).sum(-1)  # (N, k, 4)
        node = self._drv_col[idx]  # (N, k)
        q = rest.new_zeros(n, len(self._order), 4).scatter_add(1, node[..., None].expand(-1, -1, 4), Cr * w[..., None])
        q = q.reshape(n, -1)
        if cache is not None:
            cache[2][key] = (ids, q)
            while len(cache[2]) > 8:
                cache[2].pop(next(iter(cache[2])))
        return q

    def _skin_nodes(self, W_nodes: torch.Tensor, betas: torch.Tensor, state: tuple, ids: torch.Tensor | None) -> torch.Tensor:
        """Linear blend skinning of vertices ``ids`` (all when None) for one shape: ``(T, N, 3)``.

        The same sum as :meth:`_skin` (the same vertices up to float rounding), grouped by
        the 30 nodes (root and driven bones) whose world poses ``W_nodes (T, A, 4, 4)`` carry the
        pose, instead of the 104 bones. ``state``: :meth:`_shape_state` of ``betas`` (one shape).
        The frames are multiplied in blocks of :data:`SKIN_BLOCK_FRAMES` (the last one padded),
        one ``(N, 4A) x (4A, 3F)`` product each: every product has the same shape whatever ``T``,
        so a frame's vertices are the same bit for bit in a call of any number of frames (one
        product over all frames rounds differently for different ``T``).
        """
        T, A = W_nodes.shape[:2]
        F = SKIN_BLOCK_FRAMES
        blocks = -(-T // F)
        q = self._node_rest(betas, state, ids)  # (N, 4A)
        Wc = W_nodes[:, :, :3, :]  # (T, A, 3, 4)
        if blocks * F != T:
            Wc = torch.cat([Wc, Wc.new_zeros(blocks * F - T, A, 3, 4)])
        # Wb[b][4 a + c, 3 f + i] = W_nodes[F b + f, a, i, c]: rows as q's columns
        Wb = Wc.reshape(blocks, F, A, 3, 4).permute(0, 2, 4, 1, 3).reshape(blocks, 4 * A, 3 * F)
        n = q.shape[0]
        if n < SKIN_MIN_ROWS:  # tiny products take another kernel: pad so a vertex rounds as in a large subset
            q = torch.cat([q, q.new_zeros(SKIN_MIN_ROWS - n, q.shape[1])])
        out = torch.stack([torch.mm(q, Wb[b]) for b in range(blocks)])  # (blocks, N, 3 F)
        return out.reshape(blocks, -1, F, 3).permute(0, 2, 1, 3).reshape(blocks * F, -1, 3)[:T, :n]
