"""2D body keypoints offline: MediaPipe BlazePose (33 landmarks) mapped to OpenPose BODY_25.

The detector is MediaPipe's ``solutions.pose`` with ``model_complexity=1``: the
``pose_detection`` and ``pose_landmark_full`` TFLite models bundled in the official
``mediapipe==0.10.14`` wheel (Apache-2.0, see NOTICE), so it runs without network. Install
it with ``pip install --no-deps mediapipe==0.10.14 "protobuf>=4.25.3,<5"`` (the ``prepare``
extra holds the protobuf pin; docs/prepare.md says why ``--no-deps``).

BlazePose -> BODY_25 (:data:`BODY25_FROM_BLAZEPOSE`; confidence = the landmark's
``visibility``, 0 outside the image):

* direct: nose, eyes (BlazePose's eye centres), ears, shoulders, elbows, wrists, hips, knees,
  ankles, heels;
* ``Neck`` = midpoint of the shoulders and ``MidHip`` = midpoint of the hips (confidence the
  smaller of the two). OpenPose's neck sits a little above the shoulder line, and BlazePose's
  hips are not OpenPose's (both are approximations of the hip joint centres);
* ``BigToe`` = BlazePose's ``foot_index`` (the tip of the foot, between the first and second
  toe);
* ``SmallToe`` has no BlazePose landmark: written with confidence 0 (not detected);
* hands and face: not detected (confidence 0).

One person per frame (BlazePose tracks the most prominent person). Frames are run in video
mode (tracking between frames, landmark smoothing on), each image downscaled so its longer
side is at most :attr:`DetectorConfig.max_side_px` first (landmarks are normalised, so the
pixels are rescaled exactly).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from lemo_phys.errors import ConfigError, MissingDependencyError
from lemo_phys.io.keypoints import BODY25_NAMES, Keypoints2D

log = logging.getLogger(__name__)

BLAZEPOSE_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
"""MediaPipe BlazePose's 33 landmarks, in output order."""

#: BODY_25 keypoint -> the BlazePose landmarks averaged for it (empty: not detected)
BODY25_FROM_BLAZEPOSE: dict[str, tuple[str, ...]] = {
    "Nose": ("nose",), "Neck": ("left_shoulder", "right_shoulder"),
    "RShoulder": ("right_shoulder",), "RElbow": ("right_elbow",), "RWrist": ("right_wrist",),
    "LShoulder": ("left_shoulder",), "LElbow": ("left_elbow",), "LWrist": ("left_wrist",),
    "MidHip": ("left_hip", "right_hip"), "RHip": ("right_hip",), "RKnee": ("right_knee",),
    "RAnkle": ("right_ankle",), "LHip": ("left_hip",), "LKnee": ("left_knee",), "LAnkle": ("left_ankle",),
    "REye": ("right_eye",), "LEye": ("left_eye",), "REar": ("right_ear",), "LEar": ("left_ear",),
    "LBigToe": ("left_foot_index",), "LSmallToe": (), "LHeel": ("left_heel",),
    "RBigToe": ("right_foot_index",), "RSmallToe": (), "RHeel": ("right_heel",),
}  # fmt: skip

MEDIAPIPE_INSTALL = 'pip install --no-deps mediapipe==0.10.14 "protobuf>=4.25.3,<5"'


def _mapping_matrix() -> np.ndarray:
    """``(25, 33)`` averaging weights from BlazePose landmarks to BODY_25 keypoints."""
    W = np.zeros((len(BODY25_NAMES), len(BLAZEPOSE_NAMES)))
    for k, name in enumerate(BODY25_NAMES):
        sources = BODY25_FROM_BLAZEPOSE[name]
        for s in sources:
            W[k, BLAZEPOSE_NAMES.index(s)] = 1.0 / len(sources)
    return W


_W = _mapping_matrix()


def blazepose_to_body25(landmarks_px: np.ndarray, visibility: np.ndarray, width: int, height: int) -> np.ndarray:
    """BODY_25 ``(25, 3)`` (x px, y px, confidence) from BlazePose landmarks.

    Args:
        landmarks_px: ``(33, 2)`` landmark pixels in the image.
        visibility: ``(33,)`` BlazePose visibility in [0, 1].
        width, height: image size (a keypoint outside it gets confidence 0).
    """
    landmarks_px = np.asarray(landmarks_px, dtype=np.float64)
    visibility = np.clip(np.asarray(visibility, dtype=np.float64), 0.0, 1.0)
    if landmarks_px.shape != (33, 2) or visibility.shape != (33,):
        raise ValueError(f"expected (33, 2) landmarks and (33,) visibility, got {landmarks_px.shape}, {visibility.shape}")
    xy = _W @ landmarks_px
    used = _W > 0
    conf = np.array([visibility[row].min() if row.any() else 0.0 for row in used])
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= width - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= height - 1)
    conf = np.where(inside, conf, 0.0)
    xy = np.where(conf[:, None] > 0, xy, 0.0)  # OpenPose writes (0, 0) for an undetected keypoint
    return np.column_stack([xy, conf])


@dataclass(frozen=True)
class DetectorConfig:
    """BlazePose settings.

    Attributes:
        max_side_px: images are downscaled so their longer side is at most this before
            detection (960: ~2x faster than full HD at the same landmark quality here).
        min_detection_confidence: MediaPipe's person-detection threshold (0.5).
        min_tracking_confidence: MediaPipe's tracking threshold (0.5); below it the
            detector runs again.
        smooth_landmarks: MediaPipe's temporal landmark filter (True).
    """

    max_side_px: int = 960
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    smooth_landmarks: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.max_side_px, int) and self.max_side_px >= 64):
            raise ConfigError(f"max_side_px must be an integer >= 64, got {self.max_side_px!r}")
        for name in ("min_detection_confidence", "min_tracking_confidence"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")


def mediapipe_available() -> bool:
    """Whether MediaPipe's pose solution imports (without raising)."""
    try:
        _import_pose()
    except MissingDependencyError:
        return False
    return True


def _import_pose():
    try:
        import google.protobuf

        from mediapipe.python.solutions import pose as mp_pose
    except ImportError as exc:
        raise MissingDependencyError(
            f"2D keypoint detection needs MediaPipe's BlazePose ({exc}); install it with: {MEDIAPIPE_INSTALL}"
        ) from None
    major = int(google.protobuf.__version__.split(".")[0])
    if major >= 5:
        raise MissingDependencyError(
            f"mediapipe 0.10.14 needs protobuf < 5, found {google.protobuf.__version__}: "
            'pip install "protobuf>=4.25.3,<5"'
        )
    return mp_pose


class BlazePoseDetector:
    """BlazePose over a frame sequence (video mode); :meth:`detect` gives BODY_25 keypoints.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig(), video: bool = True) -> None:
        mp_pose = _import_pose()
        self.config = config
        try:
            self._pose = mp_pose.Pose(
                static_image_mode=not video,
                model_complexity=1,
                smooth_landmarks=config.smooth_landmarks,
                min_detection_confidence=config.min_detection_confidence,
                min_tracking_confidence=config.min_tracking_confidence,
            )
        except Exception as exc:  # the graph fails to start: a broken install
            raise MissingDependencyError(f"MediaPipe's pose graph did not start ({exc}); reinstall: {MEDIAPIPE_INSTALL}") from None

    def __enter__(self) -> BlazePoseDetector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pose is not None:
            self._pose.close()
            self._pose = None

    def detect(self, rgb: np.ndarray) -> Keypoints2D | None:
        """BODY_25 keypoints of the most prominent person in an RGB uint8 image, or None."""
        height, width = rgb.shape[:2]
        scale = min(1.0, self.config.max_side_px / max(width, height))
        small = rgb if scale == 1.0 else cv2.resize(rgb, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
        result = self._pose.process(np.ascontiguousarray(small))
        if result.pose_landmarks is None:
            return None
        lm = result.pose_landmarks.landmark
        xy = np.array([[p.x * width, p.y * height] for p in lm])  # normalised -> full-size pixels
        vis = np.array([p.visibility for p in lm])
        body = blazepose_to_body25(xy, vis, width, height)
        empty = Keypoints2D.empty()
        return Keypoints2D(body, empty.hands, empty.face)


__all__ = [
    "BLAZEPOSE_NAMES",
    "BODY25_FROM_BLAZEPOSE",
    "BlazePoseDetector",
    "DetectorConfig",
    "MEDIAPIPE_INSTALL",
    "blazepose_to_body25",
    "mediapipe_available",
]
