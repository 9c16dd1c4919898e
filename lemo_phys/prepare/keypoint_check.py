"""Do a frame's keypoints sit on the depth person?

BlazePose can report a person where there is none, or place most landmarks beside the person
(a dark, empty part of the frame: the landmarks of an idle person with crossed arms scattered
over it). The depth sees the person independently of the colour image: the connected part of
the depth foreground in front of the scan (:meth:`lemo_phys.prepare.masks.PersonMasker.depth_person`).
:func:`keypoint_support` is the fraction of a frame's confident keypoints within
:attr:`KeypointCheckConfig.radius_px` of that depth person (0 when the depth shows nobody);
a frame below :attr:`KeypointCheckConfig.min_support` is *inconsistent*: ``prepare`` looks once
more in a crop around the depth person and, failing that, writes the frame as no detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.keypoints import Keypoints2D


@dataclass(frozen=True)
class KeypointCheckConfig:
    """Settings of the keypoints-against-depth check (chosen on the tuning suite, ``docs/prepare.md``).

    Attributes:
        enabled: run the check (True).
        min_confidence: keypoints above this confidence are checked (0.3).
        radius_px: a keypoint within this distance (full-resolution colour px) of the depth
            person is on it (10).
        min_support: the fraction of judged keypoints that must be on the depth person (0.8).
        min_keypoints: frames with fewer judged keypoints are not judged (4).
        occluder_margin_m: with the depth seen from the colour camera given, a keypoint off the
            depth person where something more than 0.1 m above the floor stands more than this in
            front of the depth person's median depth (furniture hiding the legs) is not judged
            (0.2: about half a body's depth; set a priori, not tuned).
        pieces: on a frame that fails against the depth person, judge the keypoints once more
            against all its pieces: the depth person together with every other foreground component
            that holds keypoints and lies within ``piece_depth_gap_m`` of its median depth (a person
            cut in two by furniture in front; :meth:`~lemo_phys.prepare.masks.PersonMasker.depth_person_pieces`)
            (True).
        piece_depth_gap_m: the largest difference of median depths (m) between the depth person and
            another piece of it (0.5).
        outside_depth_view: on a frame that fails the plain check, keypoints off the depth person
            that lie outside the depth camera's view at the person's depth (no depth there, so the
            depth person cannot reach them: a person walking in at the image's edge) are not judged
            (True).

    Chosen on the tuning suite (``scripts/calibrate_keypoint_check.py analyse --occlusion
    --pieces GAP``): of the radii 10 and 15 px, thresholds 0.65-0.85 and depth gaps 0.3, 0.5, 1 m
    and none, the setting that flags the most detections shifted on purpose by 100-200 px
    (97.0 %: all horizontal shifts, 89.8 % of the vertical ones) while keeping at least 99 % of
    the clean frames (99.8 %; gaps 0.5, 1 m and none tie, the smallest is taken).
    """

    enabled: bool = True
    min_confidence: float = 0.3
    radius_px: float = 10.0
    min_support: float = 0.8
    min_keypoints: int = 4
    occluder_margin_m: float = 0.2
    pieces: bool = True
    piece_depth_gap_m: float = 0.5
    outside_depth_view: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_confidence < 1.0:
            raise ConfigError(f"min_confidence must be in [0, 1), got {self.min_confidence!r}")
        if not self.radius_px >= 0:
            raise ConfigError(f"radius_px must be >= 0, got {self.radius_px!r}")
        if not self.occluder_margin_m >= 0:
            raise ConfigError(f"occluder_margin_m must be >= 0, got {self.occluder_margin_m!r}")
        if not self.piece_depth_gap_m >= 0:
            raise ConfigError(f"piece_depth_gap_m must be >= 0, got {self.piece_depth_gap_m!r}")
        if not 0.0 <= self.min_support <= 1.0:
            raise ConfigError(f"min_support must be in [0, 1], got {self.min_support!r}")
        if not (isinstance(self.min_keypoints, int) and self.min_keypoints >= 1):
            raise ConfigError(f"min_keypoints must be a positive integer, got {self.min_keypoints!r}")


def default_config() -> KeypointCheckConfig:
    """The default :class:`KeypointCheckConfig`."""
    return KeypointCheckConfig()


def keypoint_distances_px(keypoints_xy: np.ndarray, person: np.ndarray | None, scale: int) -> np.ndarray:
    """``(K,)`` distance (full-resolution px) of each keypoint to the nearest person pixel.

    Args:
        keypoints_xy: ``(K, 2)`` full-resolution colour pixels.
        person: ``(h, w)`` bool person mask at 1/``scale`` of the colour resolution, or None
            (no person: every distance is ``inf``).
        scale: the mask's downsampling.
    """
    xy = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2)
    if person is None or not person.any():
        return np.full(len(xy), np.inf)
    dist = cv2.distanceTransform((~person).astype(np.uint8), cv2.DIST_L2, 3)
    h, w = person.shape
    ij = np.round((xy + 0.5) / scale - 0.5).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    out = np.full(len(xy), np.inf)
    out[inside] = dist[ij[inside, 1], ij[inside, 0]] * scale
    return out


def occluded_off_person(keypoints_xy: np.ndarray, on_person: np.ndarray, person: np.ndarray | None, z_color: np.ndarray,
                        scale: int, margin_m: float) -> np.ndarray:
    """``(K,)`` bool: keypoints off the depth person where the depth seen from the colour camera
    (``z_color``, :meth:`~lemo_phys.prepare.masks.PersonMasker.depth_in_color`) is more than
    ``margin_m`` nearer than the depth person's median depth: something stands in front there,
    and the body part may be behind it."""
    xy = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(xy), bool)
    if person is None or not person.any():
        return out
    z_person = z_color[person]
    z_person = z_person[np.isfinite(z_person)]
    if len(z_person) == 0:
        return out
    z_p = float(np.median(z_person))
    h, w = z_color.shape
    ij = np.round((xy + 0.5) / scale - 0.5).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    z_k = np.full(len(xy), np.inf)
    z_k[inside] = z_color[ij[inside, 1], ij[inside, 0]]
    return ~on_person & (z_k < z_p - margin_m)


def person_depth_m(person: np.ndarray | None, z_color: np.ndarray) -> float | None:
    """The depth person's median depth (metres, z in the colour camera) from the depth seen from
    the colour camera, or None (no person, or no depth on it)."""
    if person is None or not person.any():
        return None
    z = z_color[person]
    z = z[np.isfinite(z)]
    return float(np.median(z)) if len(z) else None


def outside_view(keypoints_xy: np.ndarray, view: np.ndarray, scale: int) -> np.ndarray:
    """``(K,)`` bool: keypoints (full-resolution colour px) outside ``view`` (a work-resolution
    bool mask, e.g. :meth:`~lemo_phys.prepare.masks.PersonMasker.depth_view`; outside the mask's
    image counts as outside)."""
    xy = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2)
    h, w = view.shape
    ij = np.round((xy + 0.5) / scale - 0.5).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    out = np.ones(len(xy), bool)
    out[inside] = ~view[ij[inside, 1], ij[inside, 0]]
    return out


def keypoint_support(keypoints: Keypoints2D, person: np.ndarray | None, scale: int,
                     config: KeypointCheckConfig = KeypointCheckConfig(), z_color: np.ndarray | None = None,
                     depth_view: np.ndarray | None = None) -> float:
    """Fraction of the confident keypoints within ``radius_px`` of the depth person; NaN when
    fewer than ``min_keypoints`` are judged.

    Args:
        keypoints: the frame's BODY_25 keypoints (full-resolution colour px).
        person: the depth person at 1/``scale`` of the colour resolution, or None.
        scale: the person mask's downsampling.
        z_color: the depth seen from the colour camera at the person mask's resolution
            (:meth:`~lemo_phys.prepare.masks.PersonMasker.depth_in_color`), or None; given,
            keypoints that may be hidden behind something in front of the person are not
            judged (:func:`occluded_off_person`).
        depth_view: the colour pixels the depth camera sees at the person's depth (work
            resolution), or None; given, keypoints off the depth person outside it are not judged
            (:func:`outside_view`).
    """
    body = keypoints.body
    kp = body[body[:, 2] > config.min_confidence, :2]
    on = keypoint_distances_px(kp, person, scale) <= config.radius_px
    judged = np.ones(len(kp), bool)
    if z_color is not None:
        judged = ~occluded_off_person(kp, on, person, z_color, scale, config.occluder_margin_m)
    if depth_view is not None:
        judged &= on | ~outside_view(kp, depth_view, scale)
    if judged.sum() < config.min_keypoints:
        return float("nan")
    return float(np.mean(on[judged]))


def is_consistent(support: float, config: KeypointCheckConfig = KeypointCheckConfig()) -> bool:
    """Whether a frame's :func:`keypoint_support` passes (an unjudged NaN passes)."""
    return not (support < config.min_support)


__all__ = ["KeypointCheckConfig", "default_config", "is_consistent", "keypoint_distances_px", "keypoint_support",
           "occluded_off_person", "outside_view", "person_depth_m"]
