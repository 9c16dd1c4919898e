"""The landmark-definition offset between BlazePose's points and the body model's BODY_25 joints.

BlazePose places its landmarks at other anatomical points than the joints the fit matches (the
body model's OpenPose-style BODY_25 joints, ``io/body25.py``): its shoulders sit high on the
shoulders, its hips, ears and feet elsewhere than the model's points. The difference is a
*definition* offset that moves with the body, so it is written in a frame attached to the body in
the image: per BODY_25 keypoint ``k``

    corrected_k = raw_k + sum_j c_kj * e_kj

with the basis vectors ``e_kj`` (pixels) taken from the raw keypoints of the same frame:

* ``segment``: the limb or torso the keypoint belongs to, as a vector (the torso: hips' midpoint to
  shoulders' midpoint; an elbow: its shoulder to it; a knee: its hip to it; ...), so the offset
  rotates and scales with that limb;
* ``lateral``: the body's left-right axis as the image shows it (right to left shoulder for the
  upper body, right to left hip for the lower body), foreshortened as a lateral offset is when the
  person turns side-on;
* ``forward``: the feet's heel-to-toe vector (mean of both feet), the body's forward axis as the
  image shows it (long when the person is side-on, short when facing the camera).

The coefficients ``c_kj`` are dimensionless; :func:`fit_offsets` fits them by Huber-reweighted
least squares to true 2D projections (synthetic recordings' ``gt.npz``).
:data:`DEFAULT_OFFSETS_PATH` holds the shipped table (``scripts/fit_blazepose_offsets.py`` wrote it;
the file says from which recordings).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.keypoints import BODY25_NAMES

DEFAULT_OFFSETS_PATH = Path(__file__).resolve().parents[1] / "data" / "prepare" / "blazepose_body25_offsets.json"
"""The shipped offset table (fitted on the tuning suite; see the file's ``about``)."""

BASIS_NAMES: tuple[str, ...] = ("segment", "lateral", "forward")
"""The basis vectors of a keypoint's offset, in coefficient order."""

_IDX = {n: i for i, n in enumerate(BODY25_NAMES)}

#: BODY_25 keypoint -> (segment start, segment end); "ShoulderMid" / "MidHip" are the midpoints of
#: the raw shoulders / hips. Keypoints not listed get no offset.
SEGMENTS: dict[str, tuple[str, str]] = {
    "Nose": ("MidHip", "ShoulderMid"), "REye": ("MidHip", "ShoulderMid"), "LEye": ("MidHip", "ShoulderMid"),
    "REar": ("MidHip", "ShoulderMid"), "LEar": ("MidHip", "ShoulderMid"),
    "RShoulder": ("MidHip", "ShoulderMid"), "LShoulder": ("MidHip", "ShoulderMid"),
    "RElbow": ("RShoulder", "RElbow"), "LElbow": ("LShoulder", "LElbow"),
    "RWrist": ("RElbow", "RWrist"), "LWrist": ("LElbow", "LWrist"),
    "MidHip": ("MidHip", "ShoulderMid"), "RHip": ("MidHip", "ShoulderMid"), "LHip": ("MidHip", "ShoulderMid"),
    "RKnee": ("RHip", "RKnee"), "LKnee": ("LHip", "LKnee"),
    "RAnkle": ("RKnee", "RAnkle"), "LAnkle": ("LKnee", "LAnkle"),
    "RHeel": ("RKnee", "RAnkle"), "LHeel": ("LKnee", "LAnkle"),
    "RBigToe": ("RKnee", "RAnkle"), "LBigToe": ("LKnee", "LAnkle"),
}  # fmt: skip

_UPPER = ("Nose", "REye", "LEye", "REar", "LEar", "RShoulder", "LShoulder", "RElbow", "LElbow", "RWrist", "LWrist")


def _point(xy: np.ndarray, name: str) -> np.ndarray:
    """``(..., 2)`` the raw keypoint ``name`` (or the shoulders' / hips' midpoint) of ``xy (..., 25, 2)``."""
    if name == "ShoulderMid":
        return 0.5 * (xy[..., _IDX["RShoulder"], :] + xy[..., _IDX["LShoulder"], :])
    if name == "MidHip":
        return 0.5 * (xy[..., _IDX["RHip"], :] + xy[..., _IDX["LHip"], :])
    return xy[..., _IDX[name], :]


def basis(xy: np.ndarray) -> np.ndarray:
    """``(..., 25, 2, 3)`` the offset basis of every keypoint (columns: :data:`BASIS_NAMES`, pixels)
    from raw BODY_25 positions ``xy (..., 25, 2)`` (pixels). Keypoints without a segment get zeros."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-2:] != (25, 2):
        raise ValueError(f"expected (..., 25, 2) keypoints, got {xy.shape}")
    B = np.zeros(xy.shape[:-2] + (25, 2, 3))
    lat_up = _point(xy, "LShoulder") - _point(xy, "RShoulder")
    lat_low = _point(xy, "LHip") - _point(xy, "RHip")
    fwd = 0.5 * ((_point(xy, "LBigToe") - _point(xy, "LHeel")) + (_point(xy, "RBigToe") - _point(xy, "RHeel")))
    for name, (a, b) in SEGMENTS.items():
        k = _IDX[name]
        B[..., k, :, 0] = _point(xy, b) - _point(xy, a)
        B[..., k, :, 1] = lat_up if name in _UPPER else lat_low
        B[..., k, :, 2] = fwd
    return B


@dataclass(frozen=True)
class LandmarkOffsets:
    """Per-keypoint offset coefficients.

    Attributes:
        coefficients: ``(25, 3)`` dimensionless coefficients of :data:`BASIS_NAMES` per BODY_25
            keypoint (zeros: no offset).
        about: how the table was made (free text, kept in the file).
    """

    coefficients: np.ndarray
    about: str = ""

    def __post_init__(self) -> None:
        c = np.asarray(self.coefficients, dtype=np.float64)
        if c.shape != (25, len(BASIS_NAMES)) or not np.all(np.isfinite(c)):
            raise ConfigError(f"offset coefficients must be a finite (25, {len(BASIS_NAMES)}) array, got {c.shape}")
        object.__setattr__(self, "coefficients", c)

    def offsets_px(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 25, 2)`` the offsets (pixels) to add to raw keypoints ``xy (..., 25, 2)``."""
        return np.einsum("...kdj,kj->...kd", basis(xy), self.coefficients)

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """Corrected keypoints ``(..., 25, 2)`` from raw ones (pixels)."""
        return np.asarray(xy, dtype=np.float64) + self.offsets_px(xy)

    def to_json(self, extra: dict | None = None) -> str:
        """The table as JSON (``{"about", "basis", "keypoints": {name: {basis name: c}}}`` + ``extra``)."""
        doc = {"about": self.about, "basis": list(BASIS_NAMES),
               "keypoints": {n: {b: round(float(v), 5) for b, v in zip(BASIS_NAMES, self.coefficients[k])}
                             for k, n in enumerate(BODY25_NAMES) if n in SEGMENTS}}  # fmt: skip
        doc.update(extra or {})
        return json.dumps(doc, indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str) -> LandmarkOffsets:
        doc = json.loads(text)
        c = np.zeros((25, len(BASIS_NAMES)))
        for name, row in doc.get("keypoints", {}).items():
            if name not in SEGMENTS:
                raise ConfigError(f"offset table: {name!r} is not a BODY_25 keypoint with an offset segment")
            c[_IDX[name]] = [float(row.get(b, 0.0)) for b in BASIS_NAMES]
        return cls(c, str(doc.get("about", "")))


@lru_cache(maxsize=4)
def load_offsets(path: str | Path = DEFAULT_OFFSETS_PATH) -> LandmarkOffsets:
    """The offset table in ``path`` (default: the shipped one)."""
    return LandmarkOffsets.from_json(Path(path).read_text())


def _mirror(name: str) -> str | None:
    """The other side's keypoint (``RHip`` -> ``LHip``), or None for a keypoint on the midline."""
    if name[0] in "RL" and name[1].isupper():
        return ("L" if name[0] == "R" else "R") + name[1:]
    return None


def _huber_lstsq(A: np.ndarray, r: np.ndarray, huber_px: float, iterations: int) -> np.ndarray:
    """``c`` minimising the Huber loss of the 2D residual norms ``|r - A c|`` (rows in x/y pairs)."""
    w = np.ones(len(r) // 2)
    c = np.zeros(A.shape[1])
    for _ in range(iterations):
        sw = np.repeat(np.sqrt(w), 2)
        c = np.linalg.lstsq(A * sw[:, None], r * sw, rcond=None)[0]
        res = np.linalg.norm((r - A @ c).reshape(-1, 2), axis=1)
        w = np.where(res <= huber_px, 1.0, huber_px / np.maximum(res, 1e-9))
    return c


def fit_offsets(
    raw_xy: np.ndarray,
    true_xy: np.ndarray,
    valid: np.ndarray,
    huber_px: float = 8.0,
    iterations: int = 5,
    use_basis: tuple[str, ...] = BASIS_NAMES,
    symmetric: bool = True,
    about: str = "",
) -> tuple[LandmarkOffsets, dict[str, dict[str, float]]]:
    """Fit the coefficients to true positions by Huber-reweighted least squares.

    Args:
        raw_xy: ``(n, 25, 2)`` raw BODY_25 keypoints (pixels) of ``n`` frames.
        true_xy: ``(n, 25, 2)`` where the body model's joints project (pixels).
        valid: ``(n, 25)`` which keypoints to fit on (visible, detected; and the frame's basis
            keypoints detected).
        huber_px: residuals beyond this (pixels) are down-weighted (Huber).
        iterations: reweighting rounds.
        use_basis: which of :data:`BASIS_NAMES` to fit (the others stay 0).
        symmetric: a left and a right keypoint share their coefficients, mirrored (the same along
            the segment and forward, opposite along the left-right axis), fitted on both sides' frames.

    Returns:
        The table, and per keypoint the frames used and the median residual norm before / after (px).
    """
    raw_xy, true_xy = np.asarray(raw_xy, np.float64), np.asarray(true_xy, np.float64)
    valid = np.asarray(valid, bool)
    if raw_xy.shape != true_xy.shape or raw_xy.shape[1:] != (25, 2) or valid.shape != raw_xy.shape[:2]:
        raise ValueError(f"shapes differ: raw {raw_xy.shape}, true {true_xy.shape}, valid {valid.shape}")
    cols = [BASIS_NAMES.index(b) for b in use_basis]
    B = basis(raw_xy)  # (n, 25, 2, 3)
    coef = np.zeros((25, len(BASIS_NAMES)))
    stats: dict[str, dict[str, float]] = {}

    def rows(name: str, flip: bool) -> tuple[np.ndarray, np.ndarray]:
        k = _IDX[name]
        ok = valid[:, k]
        A = B[ok, k][..., cols].reshape(-1, len(cols))  # (2m, len(cols))
        if flip and "lateral" in use_basis:
            A[:, use_basis.index("lateral")] *= -1.0
        return A, (true_xy[ok, k] - raw_xy[ok, k]).reshape(-1)

    for name in SEGMENTS:
        k = _IDX[name]
        other = _mirror(name) if symmetric else None
        parts = [rows(name, False)] + ([rows(other, True)] if other in SEGMENTS else [])
        A = np.concatenate([a for a, _ in parts])
        r = np.concatenate([b for _, b in parts])
        if len(r) < 20:
            continue
        c = _huber_lstsq(A, r, huber_px, iterations)
        coef[k, cols] = c
        A0, r0 = parts[0]
        before = np.linalg.norm(r0.reshape(-1, 2), axis=1)
        after = np.linalg.norm((r0 - A0 @ c).reshape(-1, 2), axis=1)
        if len(r0):
            stats[name] = {"frames": len(before), "median_before_px": float(np.median(before)),
                           "median_after_px": float(np.median(after))}  # fmt: skip
    return LandmarkOffsets(coef, about), stats


def basis_keypoints(name: str) -> tuple[str, ...]:
    """The raw BODY_25 keypoints keypoint ``name``'s basis is made of (for masking frames where one
    of them is missing)."""
    a, b = SEGMENTS[name]
    used = {"LHeel", "RHeel", "LBigToe", "RBigToe", "RShoulder", "LShoulder", "RHip", "LHip"}
    for p in (a, b):
        if p not in ("ShoulderMid", "MidHip"):
            used.add(p)
    return tuple(sorted(used))


__all__ = ["BASIS_NAMES", "DEFAULT_OFFSETS_PATH", "LandmarkOffsets", "SEGMENTS", "basis", "basis_keypoints",
           "fit_offsets", "load_offsets"]  # fmt: skip
