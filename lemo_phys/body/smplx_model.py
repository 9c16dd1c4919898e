"""The SMPL-X body model backend (needs the licensed SMPL-X model files).

Model files
-----------
SMPL-X is not redistributable: register at https://smpl-x.is.tue.mpg.de, download
"SMPL-X v1.1 (NPZ+PKL)" and unzip it. lemo-phys reads the ``.npz`` files
``SMPLX_NEUTRAL.npz`` (default), ``SMPLX_MALE.npz`` and ``SMPLX_FEMALE.npz`` from the
folder given as ``--model-path DIR`` (with ``--body-model smplx``), looking at
``DIR/SMPLX_<GENDER>.npz``, ``DIR/smplx/SMPLX_<GENDER>.npz`` and
``DIR/models/smplx/SMPLX_<GENDER>.npz`` (the layout of the unzipped download), in that
order. ``--model-path`` may also name the ``.npz`` file itself. The file is loaded through
the ``smplx`` package (``pip install "lemo-phys[smplx]"``).

What is optimised
-----------------
* ``body_pose (T, 21, 3)``: SMPL-X's 21 body joints ``left_hip … right_wrist`` (the
  names and order of :data:`~lemo_phys.body.model.CANONICAL_JOINTS` ``[1:]``), axis-angle
  relative to the parent, exactly SMPL-X's own ``body_pose``.
* ``global_orient``, ``transl``: SMPL-X's own; a model-frame point ``x`` goes to
  ``R(global_orient) (x - J_pelvis(betas)) + J_pelvis(betas) + transl``.
* ``betas (1|T, num_betas)``: SMPL-X's PCA shape coefficients (10 by default; up to 300
  with the v1.1 files).

Fixed: **flat hands** (every finger joint at zero rotation, i.e. ``flat_hand_mean=True``,
*not* the MANO mean hand pose; hand pose given per joint, ``use_pca=False``), jaw and eyes
at zero rotation, expression coefficients at zero. Because those joints do not rotate, the
skinning transform of every hand/jaw/eye joint equals that of its nearest body ancestor
(wrist or head) and their pose-corrective blend shapes vanish, so the forward pass below
only needs the 22 body joints and is *exactly* SMPL-X's with those fixed values.

Rest pose and axes: SMPL-X's T-pose, y-up, facing +z, the body's left side at +x (a
different frame from Anny's z-up A-pose; the fitted ``global_orient`` absorbs it).

Cost: the forward pass implements SMPL-X's linear blend skinning itself from the loaded
model's buffers, so evaluating a subset of ``N`` vertices costs ``O(N)`` (shape and pose
blend shapes and skinning of those vertices only). The rest joints are regressed from a
precomputed joint-space shape basis, ``O(22 · num_betas)``.
"""

from __future__ import annotations

import logging
import pickle
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from lemo_phys.body.markers import SMPLX_MARKER_IDS, SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS, CANONICAL_PARENTS, BodyModel, BodyOutput, BodyParams
from lemo_phys.errors import InputFileError, MissingModelFilesError, OptionError

log = logging.getLogger(__name__)

SMPLX_GENDERS: tuple[str, ...] = ("neutral", "male", "female")
#: the 21 optimised SMPL-X body joints (``body_pose`` order)
SMPLX_JOINT_NAMES: tuple[str, ...] = CANONICAL_JOINTS[1:]
#: joints in the SMPL-X model file (22 body + jaw + 2 eyes + 2 x 15 finger joints)
SMPLX_NUM_MODEL_JOINTS = 55
NUM_BODY = len(CANONICAL_JOINTS)  # 22: pelvis + 21 optimised joints
SMPLX_URL = "https://smpl-x.is.tue.mpg.de"


def smplx_download_instructions(gender: str = "neutral") -> str:
    """What to download and where to put it (used in :class:`MissingModelFilesError`)."""
    fname = f"SMPLX_{gender.upper()}.npz"
    return (
        f"The SMPL-X body model needs the licensed SMPL-X v1.1 model files: register at {SMPLX_URL}, "
        "download 'SMPL-X v1.1 (NPZ+PKL)' from the Download page and unzip it. Put SMPLX_NEUTRAL.npz "
        "(and SMPLX_MALE.npz / SMPLX_FEMALE.npz for the male/female models) in a folder DIR, either "
        f"directly or as DIR/smplx/ (the zip's models/smplx/ layout also works), so that DIR holds {fname}; "
        "then run with `--body-model smplx --model-path DIR` (or pass the .npz file itself as --model-path)."
    )


def resolve_smplx_file(model_path: str | Path | None, gender: str = "neutral") -> Path:
    """The SMPL-X ``.npz`` file for ``model_path`` and ``gender``.

    Args:
        model_path: a folder holding ``SMPLX_<GENDER>.npz`` (directly, in ``smplx/`` or in
            ``models/smplx/``) or the ``.npz`` file itself.
        gender: ``neutral``, ``male`` or ``female``; used to pick the file in a folder.

    Raises:
        MissingModelFilesError: no model path, or no such file.
        InputError: unknown gender, or the path is a file that is not an ``.npz``.
    """
    if gender not in SMPLX_GENDERS:
        raise OptionError(f"unknown SMPL-X gender {gender!r}; choose one of {', '.join(SMPLX_GENDERS)}")
    fname = f"SMPLX_{gender.upper()}.npz"
    if model_path is None:
        raise MissingModelFilesError(f"no SMPL-X model path was given. {smplx_download_instructions(gender)}")
    path = Path(model_path).expanduser()
    if path.is_file():
        if path.suffix.lower() != ".npz":
            raise InputFileError(
                f"SMPL-X model file {path} is not an .npz file; lemo-phys reads the NPZ release "
                f"({fname}) of SMPL-X v1.1 from {SMPLX_URL}"
            )
        stem_gender = path.stem.split("_")[-1].lower()
        if stem_gender in SMPLX_GENDERS and stem_gender != gender:
            log.warning("using %s as given, although gender=%r was requested", path, gender)
        return path
    candidates = [path / fname, path / "smplx" / fname, path / "models" / "smplx" / fname]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    where = "does not exist" if not path.exists() else "holds none of " + ", ".join(str(c) for c in candidates)
    raise MissingModelFilesError(f"SMPL-X model file {fname} not found: {path} {where}. {smplx_download_instructions(gender)}")


def _nearest_body_ancestor(parents: Sequence[int]) -> list[int]:
    """For each of the model's joints, itself if < 22, else its nearest ancestor < 22."""
    out = []
    for j in range(len(parents)):
        k = j
        while k >= NUM_BODY:
            k = int(parents[k])
        out.append(k)
    return out


class SmplxBody(BodyModel):
    """SMPL-X backend of :class:`BodyModel` (see the module docstring).

    Args:
        model_path: folder holding ``SMPLX_<GENDER>.npz`` (or ``smplx/…``), or the file.
        gender: ``neutral`` (default), ``male`` or ``female``.
        num_betas: number of shape coefficients (10 by default; at most what the file has,
            300 for SMPL-X v1.1).
        dtype: floating-point type of the model's buffers and outputs.
    """

    name = "smplx"
    joint_names = SMPLX_JOINT_NAMES
    joint_parents = tuple(CANONICAL_PARENTS[1:])
    marker_names = SSM2_81

    def __init__(
        self,
        model_path: str | Path | None,
        gender: str = "neutral",
        num_betas: int = 10,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if not isinstance(num_betas, int) or num_betas < 1:
            raise OptionError(f"num_betas must be a positive integer, got {num_betas!r}")
        self.model_file = resolve_smplx_file(model_path, gender)
        self.gender = gender
        self.dtype = dtype
        self.beta_names = tuple(f"beta{i}" for i in range(num_betas))
        module = self._load_smplx(self.model_file, gender, num_betas)
        self._init_buffers(module, num_betas, dtype)
        log.info("loaded SMPL-X (%s, %d betas) from %s", gender, num_betas, self.model_file)

    # ---------------------------------------------------------------- loading
    @staticmethod
    def _load_smplx(path: Path, gender: str, num_betas: int) -> torch.nn.Module:
        """Load ``path`` with the ``smplx`` package (float64, for the precomputations)."""
        try:
            import smplx
        except ImportError as exc:
            raise MissingModelFilesError(
                "the SMPL-X backend needs the 'smplx' package: pip install \"lemo-phys[smplx]\" (or pip install smplx)"
            ) from exc
        try:
            # smplx.SMPLX is what smplx.create(path, model_type="smplx") builds; called
            # directly so that a file with a non-standard name loads too.
            module = smplx.SMPLX(
                str(path), gender=gender, ext="npz", num_betas=num_betas, num_expression_coeffs=10,
                use_pca=False, flat_hand_mean=True, use_face_contour=False, batch_size=1,
                dtype=torch.float64,
            )
        except (AttributeError, KeyError, ValueError, EOFError, OSError, zipfile.BadZipFile, pickle.UnpicklingError) as exc:
            raise InputFileError(
                f"{path} is not a readable SMPL-X model file ({type(exc).__name__}: {exc}); "
                f"re-download SMPL-X v1.1 (NPZ) from {SMPLX_URL}"
            ) from exc
        if module.num_betas != num_betas:
            raise OptionError(
                f"{path} has only {module.num_betas} shape components, {num_betas} were requested; "
                f"use num_betas <= {module.num_betas} or the SMPL-X v1.1 files (300 components)"
            )
        return module

    def _init_buffers(self, module: torch.nn.Module, num_betas: int, dtype: torch.dtype) -> None:
        path = self.model_file
        v_template = module.v_template.detach()  # (V, 3)
        V = int(v_template.shape[0])
        J_regressor = module.J_regressor.detach()  # (55, V)
        parents = [int(p) for p in module.parents]
        lbs_weights = module.lbs_weights.detach()  # (V, 55)
        posedirs = module.posedirs.detach()  # (9 * 54, 3 V)
        shapedirs = module.shapedirs.detach()  # (V, 3, num_betas)
        problems = []
        if tuple(v_template.shape) != (V, 3):
            problems.append(f"v_template {tuple(v_template.shape)}")
        if tuple(J_regressor.shape) != (SMPLX_NUM_MODEL_JOINTS, V):
            problems.append(f"J_regressor {tuple(J_regressor.shape)}, expected ({SMPLX_NUM_MODEL_JOINTS}, {V})")
        if tuple(lbs_weights.shape) != (V, SMPLX_NUM_MODEL_JOINTS):
            problems.append(f"weights {tuple(lbs_weights.shape)}, expected ({V}, {SMPLX_NUM_MODEL_JOINTS})")
        if tuple(posedirs.shape) != (9 * (SMPLX_NUM_MODEL_JOINTS - 1), 3 * V):
            problems.append(f"posedirs has {posedirs.shape[0]} pose components, expected {9 * (SMPLX_NUM_MODEL_JOINTS - 1)}")
        if tuple(parents[:NUM_BODY]) != CANONICAL_PARENTS:
            problems.append(f"kintree_table parents {parents[:NUM_BODY]} differ from SMPL-X's {list(CANONICAL_PARENTS)}")
        if problems:
            raise InputFileError(f"{path} is not an SMPL-X model file: " + "; ".join(problems))
        max_marker = max(SMPLX_MARKER_IDS.values())
        if max_marker >= V:
            raise InputFileError(f"{path} has {V} vertices, fewer than SMPL-X's (marker vertex {max_marker} is out of range)")

        # Joint-space shape basis: J_rest(betas) = J_template + J_shapedirs · betas (exact: linear).
        J_body = J_regressor[:NUM_BODY]
        J_template = J_body @ v_template  # (22, 3)
        J_shapedirs = torch.einsum("jv,vkl->jkl", J_body, shapedirs)  # (22, 3, S)
        # Pose correctives of the 21 body joints only (hand/jaw/eye rotations are identity).
        pd = posedirs[: 9 * (NUM_BODY - 1)].reshape(9 * (NUM_BODY - 1), V, 3).permute(1, 2, 0).contiguous()  # (V, 3, 189)
        # Skinning weights of non-body joints moved to their nearest body ancestor.
        ancestor = torch.tensor(_nearest_body_ancestor(parents), dtype=torch.long)
        W = torch.zeros(V, NUM_BODY, dtype=lbs_weights.dtype)
        W.index_add_(1, ancestor, lbs_weights)

        self.register_buffer("_v_template", v_template.to(dtype).contiguous(), persistent=False)
        self.register_buffer("_shapedirs", shapedirs.to(dtype).contiguous(), persistent=False)
        self.register_buffer("_posedirs", pd.to(dtype), persistent=False)
        self.register_buffer("_weights", W.to(dtype), persistent=False)
        self.register_buffer("_J_template", J_template.to(dtype), persistent=False)
        self.register_buffer("_J_shapedirs", J_shapedirs.to(dtype).contiguous(), persistent=False)
        # Kept on the CPU (not a buffer): smplx's batch_rigid_transform indexes a Python
        # list with its elements, which would synchronise a GPU once per joint.
        self._parents = torch.tensor([-1, *parents[1:NUM_BODY]], dtype=torch.long)
        self._faces = np.asarray(module.faces, dtype=np.int64).reshape(-1, 3)

    # ---------------------------------------------------------------- properties
    @property
    def num_vertices(self) -> int:
        return int(self._v_template.shape[0])

    def default_betas(self) -> torch.Tensor:
        """``(1, num_betas)`` zeros: SMPL-X's mean shape."""
        return torch.zeros(1, self.num_betas, dtype=self.dtype)

    def skinning_weights(self) -> torch.Tensor:
        """``(V, 22)``: SMPL-X's skinning weights of the pelvis and the 21 optimised joints.

        Columns are SMPL-X's weight columns 0..21; the weights of the finger joints are
        added to their wrist and those of the jaw and eyes to the head. Rows sum to 1.
        """
        return self._weights.clone()

    def marker_vertex_ids(self, names: Sequence[str] | None = None) -> np.ndarray:
        """``(M,)`` SMPL-X vertex id of each named marker (LEMO's published ids)."""
        names = self.marker_names if names is None else names
        missing = [n for n in names if n not in SMPLX_MARKER_IDS]
        if missing:
            raise OptionError(f"unknown marker(s) {missing}; SMPL-X has {len(self.marker_names)} markers: {', '.join(self.marker_names)}")
        return np.array([SMPLX_MARKER_IDS[n] for n in names], dtype=np.int64)

    # ---------------------------------------------------------------- rest model
    def _check_betas(self, betas: torch.Tensor) -> torch.Tensor:
        if betas.ndim != 2 or betas.shape[1] != self.num_betas:
            raise ValueError(f"betas has shape {tuple(betas.shape)}, expected (B, {self.num_betas})")
        if not torch.isfinite(betas).all():
            raise ValueError("betas has non-finite values")
        return betas.to(self.dtype)

    def rest_vertices(self, betas: torch.Tensor) -> torch.Tensor:
        """``(B, V, 3)`` metres: the shaped template in SMPL-X's zero pose (T-pose, flat hands)."""
        betas = self._check_betas(betas)
        return self._v_template + torch.einsum("bl,vkl->bvk", betas, self._shapedirs)

    def rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        """``(B, 22, 3)`` metres: the regressed rest joints (CANONICAL_JOINTS) for ``betas``."""
        betas = self._check_betas(betas)
        return self._J_template + torch.einsum("bl,jkl->bjk", betas, self._J_shapedirs)

    # ---------------------------------------------------------------- forward
    def joint_transforms(self, params: BodyParams) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Posed joint transforms of the 22 body joints.

        Returns:
            ``rot (T, 22, 3, 3)`` local rotations (root first), ``joints (T, 22, 3)``
            posed joints in the model frame (without ``transl``), ``A (T, 22, 4, 4)``
            rest-to-posed skinning transforms (without ``transl``).
        """
        from smplx.lbs import batch_rigid_transform, batch_rodrigues

        T = params.num_frames
        J_rest = self.rest_joints(params.betas)  # (1|T, 22, 3)
        pose = torch.cat([params.global_orient.to(self.dtype)[:, None], params.body_pose.to(self.dtype)], dim=1)
        rot = batch_rodrigues(pose.reshape(-1, 3)).reshape(T, NUM_BODY, 3, 3)
        joints, A = batch_rigid_transform(rot, J_rest.expand(T, -1, -1), self._parents, dtype=self.dtype)
        return rot, joints, A

    def _pose(self, params: BodyParams, ids: torch.Tensor | None, return_vertices: bool, marker_ids: torch.Tensor | None) -> BodyOutput:
        """Joints ``(T, 22, 3)`` (SMPL-X's first 22 joints, metres, world) and optionally the
        vertices and markers (see :meth:`BodyModel.forward`)."""
        rot, joints_model, A = self.joint_transforms(params)
        transl = params.transl.to(self.dtype)
        out = BodyOutput(joints=joints_model + transl[:, None])
        out.joint_rotations = A[..., :3, :3]
        if not return_vertices and marker_ids is None:
            return out
        if return_vertices and ids is None:
            all_ids = None  # every vertex; markers are picked from them
        else:
            parts = ([ids] if return_vertices else []) + ([marker_ids] if marker_ids is not None else [])
            all_ids = torch.cat(parts)
        verts = self._skin(rot, A, params.betas.to(self.dtype), transl, all_ids)
        return self._attach_vertices(out, verts, ids, marker_ids, all_ids, return_vertices)

    def _skin(
        self, rot: torch.Tensor, A: torch.Tensor, betas: torch.Tensor, transl: torch.Tensor, ids: torch.Tensor | None
    ) -> torch.Tensor:
        """SMPL-X linear blend skinning of the vertices ``ids`` (all when None): ``(T, N, 3)`` metres."""
        T = rot.shape[0]
        if ids is None:
            v_template, shapedirs, posedirs, W = self._v_template, self._shapedirs, self._posedirs, self._weights
        else:
            ids = ids.to(self._v_template.device)
            v_template, shapedirs, posedirs, W = self._v_template[ids], self._shapedirs[ids], self._posedirs[ids], self._weights[ids]
        v_shaped = v_template + torch.einsum("bl,nkl->bnk", betas, shapedirs)  # (1|T, N, 3)
        eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
        pose_feature = (rot[:, 1:] - eye).reshape(T, -1)  # (T, 189)
        v_posed = v_shaped + torch.einsum("tp,nkp->tnk", pose_feature, posedirs)  # (T, N, 3)
        M = torch.einsum("nj,tjab->tnab", W, A[:, :, :3, :])  # (T, N, 3, 4)
        return torch.einsum("tnij,tnj->tni", M[..., :3], v_posed) + M[..., 3] + transl[:, None]
