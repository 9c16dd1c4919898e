"""Sliding windows over a sequence and seamless blending of their overlaps.

Windows are ``size`` frames with ``stride`` (LEMO: 100 and 70); the last one is aligned to
the end. Window ``k > 0`` starts from the previous window's result on the overlap, is
anchored to it there (weight falling linearly to 0 across the overlap), and the two are
cross-faded over the overlap afterwards: translations linearly, rotations by normalised
quaternion interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lemo_phys.body.model import BodyParams
from lemo_phys.body.rotations import axis_angle_to_quat_wxyz, quat_wxyz_to_axis_angle
from lemo_phys.errors import InputFileError


@dataclass(frozen=True)
class Window:
    index: int
    start: int
    stop: int
    overlap: int  # frames shared with the previous window (0 for the first)


def make_windows(num_frames: int, size: int = 100, stride: int = 70) -> list[Window]:
    """The windows covering ``num_frames`` frames (one window when it fits)."""
    if num_frames < 1:
        raise InputFileError("cannot fit an empty sequence")
    if not (0 < stride <= size):
        raise ValueError(f"window stride must be in 1..size ({size}), got {stride}")
    if num_frames <= size:
        return [Window(0, 0, num_frames, 0)]
    starts = list(range(0, num_frames - size + 1, stride))
    if starts[-1] != num_frames - size:
        starts.append(num_frames - size)
    out, prev_stop = [], 0
    for k, s in enumerate(starts):
        out.append(Window(k, s, s + size, max(0, prev_stop - s)))
        prev_stop = s + size
    return out


def _nlerp_axis_angle(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    qa, qb = axis_angle_to_quat_wxyz(a), axis_angle_to_quat_wxyz(b)
    sign = torch.where((qa * qb).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    q = (1 - t[..., None]) * qa + t[..., None] * qb * sign
    return quat_wxyz_to_axis_angle(q / q.norm(dim=-1, keepdim=True))


def blend_into(result: BodyParams, window_params: BodyParams, w: Window) -> None:
    """Write ``window_params`` into ``result`` (full sequence, modified in place),
    cross-fading over the overlap with what is already there."""
    n = w.overlap
    with torch.no_grad():
        if n > 0:
            t = torch.linspace(0.0, 1.0, n + 2, dtype=window_params.transl.dtype)[1:-1]
            sl = slice(w.start, w.start + n)
            result.transl[sl] = (1 - t[:, None]) * result.transl[sl] + t[:, None] * window_params.transl[:n]
            result.global_orient[sl] = _nlerp_axis_angle(result.global_orient[sl], window_params.global_orient[:n], t)
            result.body_pose[sl] = _nlerp_axis_angle(result.body_pose[sl], window_params.body_pose[:n], t[:, None].expand(n, result.body_pose.shape[1]))
        rest = slice(w.start + n, w.stop)
        result.transl[rest] = window_params.transl[n:]
        result.global_orient[rest] = window_params.global_orient[n:]
        result.body_pose[rest] = window_params.body_pose[n:]


def anchor_weights(w: Window, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(size,)`` per-frame weights of the overlap anchor: 1 -> 0 across the overlap."""
    out = torch.zeros(w.stop - w.start, dtype=dtype)
    if w.overlap > 0:
        out[: w.overlap] = torch.linspace(1.0, 0.0, w.overlap + 1, dtype=dtype)[:-1]
    return out
