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
* ``MidHip`` = midpoint of the hips (confidence the smaller of the two; BlazePose's hips are
  not OpenPose's, both approximate the hip joint centres);
* ``Neck`` is written as not detected (confidence 0). The shoulders' midpoint lies 27 px below
  the body model's neck on the demo recording (BlazePose's shoulder points sit high on the
  shoulders, OpenPose's neck above the shoulder line), and fitting to it cost 9-11 mm of joint
  error: Stage-3 MPJPE 41.2 -> 32.6 mm on the demo recording (tuning) and 45.6 -> 35.1 mm on a
  held-out one (docs/prepare.md) when the neck is left out;
* ``BigToe`` = BlazePose's ``foot_index`` (the tip of the foot, between the first and second
  toe);
* ``SmallToe`` has no BlazePose landmark: written with confidence 0 (not detected);
* hands and face: not detected (confidence 0).

The mapped points are then moved by the landmark-definition offset from BlazePose's landmark to
the body model's BODY_25 joint (:mod:`lemo_phys.prepare.landmark_offsets`: per keypoint, a
combination of its limb or torso vector, the body's left-right axis and the feet's forward axis
in the image, fitted on the tuning suite's synthetic renders; ``MidHip`` gets the mean of the
hips' offsets); :attr:`DetectorConfig.landmark_offsets` False writes the raw mapping.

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
from lemo_phys.prepare.landmark_offsets import LandmarkOffsets, load_offsets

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
    "Nose": ("nose",), "Neck": (),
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


def blazepose_to_body25(
    landmarks_px: np.ndarray, visibility: np.ndarray, width: int, height: int, offsets: LandmarkOffsets | None = None
) -> np.ndarray:
    """BODY_25 ``(25, 3)`` (x px, y px, confidence) from BlazePose landmarks.

    Args:
        landmarks_px: ``(33, 2)`` landmark pixels in the image.
        visibility: ``(33,)`` BlazePose visibility in [0, 1].
        width, height: image size (a keypoint outside it gets confidence 0).
        offsets: the landmark-definition offsets to the body model's joints
            (:mod:`lemo_phys.prepare.landmark_offsets`), applied to the mapped points; None: the
            raw mapping.
    """
    landmarks_px = np.asarray(landmarks_px, dtype=np.float64)
    visibility = np.clip(np.asarray(visibility, dtype=np.float64), 0.0, 1.0)
    if landmarks_px.shape != (33, 2) or visibility.shape != (33,):
        raise ValueError(f"expected (33, 2) landmarks and (33,) visibility, got {landmarks_px.shape}, {visibility.shape}")
    xy = _W @ landmarks_px
    if offsets is not None:
        xy = offsets.apply(xy)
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
        segmentation: also return BlazePose's person segmentation (a probability per pixel,
            from the same landmark model; True), which the masks refine their edges with.
        smooth_segmentation: MediaPipe's temporal filter on the segmentation (False: it costs
            ~10 ms a frame here and the masks' IoU did not gain from it on the tuning set).
        roi_fallback: when the whole image gives no person and a region of interest is given
            (the depth mask's person), run BlazePose once more on a square crop around it
            (True): the person detector misses people that fill little of the image.
        roi_scale: the crop's side over the region's longer side (1.6).
        roi_side_px: the crop is resized to this side before detection (256, the landmark
            model's input).
        roi_retry_frames: after a frame found by the crop, the next frames go to the crop
            first, and the whole frame is tried again only every this many frames (5), or when
            the crop finds nobody: a person hard to detect stays so for a while.
        landmark_offsets: move each mapped keypoint by the landmark-definition offset from
            BlazePose's point to the body model's BODY_25 joint (True; the shipped table
            ``lemo_phys/data/prepare/blazepose_body25_offsets.json``, fitted on the tuning suite's
            synthetic renders: :mod:`lemo_phys.prepare.landmark_offsets`); False writes the raw
            mapping.
    """

    max_side_px: int = 960
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    smooth_landmarks: bool = True
    segmentation: bool = True
    smooth_segmentation: bool = False
    roi_fallback: bool = True
    roi_scale: float = 1.6
    roi_side_px: int = 256
    roi_retry_frames: int = 5
    landmark_offsets: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.max_side_px, int) and self.max_side_px >= 64):
            raise ConfigError(f"max_side_px must be an integer >= 64, got {self.max_side_px!r}")
        for name in ("min_detection_confidence", "min_tracking_confidence"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not self.roi_scale >= 1.0:
            raise ConfigError(f"roi_scale must be >= 1, got {self.roi_scale!r}")
        if not (isinstance(self.roi_side_px, int) and self.roi_side_px >= 64):
            raise ConfigError(f"roi_side_px must be an integer >= 64, got {self.roi_side_px!r}")
        if not (isinstance(self.roi_retry_frames, int) and self.roi_retry_frames >= 1):
            raise ConfigError(f"roi_retry_frames must be an integer >= 1, got {self.roi_retry_frames!r}")


def default_config() -> DetectorConfig:
    """The default :class:`DetectorConfig`."""
    return DetectorConfig()


@dataclass(frozen=True)
class Detection:
    """What BlazePose found in one frame.

    Attributes:
        keypoints: BODY_25 keypoints in full-size image pixels, or None (no person).
        segmentation: ``(h, w)`` float32 person probability covering the whole image at the
            detector's working resolution (``w / h`` = the image's aspect), or None (no person
            or segmentation off).
        from_roi: the person was found by the crop around the region of interest.
    """

    keypoints: Keypoints2D | None
    segmentation: np.ndarray | None = None
    from_roi: bool = False


def input_reduction(full_size: tuple[int, int], max_side_px: int) -> int:
    """The largest of 1, 2, 4, 8 that a ``(width, height)`` frame can be decoded smaller by
    and keep its longer side at least ``max_side_px`` (the detector's input size)."""
    longer = max(full_size)
    return max(f for f in (1, 2, 4, 8) if f == 1 or longer / f >= max_side_px)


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
    """BlazePose over a frame sequence (video mode); :meth:`detect_frame` gives BODY_25
    keypoints and the person segmentation.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig(), video: bool = True) -> None:
        self._mp_pose = _import_pose()
        self.config = config
        self._roi_pose = None
        self._roi_streak = 0  # consecutive frames found by the crop
        self._offsets = load_offsets() if config.landmark_offsets else None
        self._pose = self._start(static=not video)

    def _start(self, static: bool):
        c = self.config
        try:
            return self._mp_pose.Pose(
                static_image_mode=static,
                model_complexity=1,
                smooth_landmarks=c.smooth_landmarks,
                enable_segmentation=c.segmentation,
                smooth_segmentation=c.segmentation and c.smooth_segmentation and not static,
                min_detection_confidence=c.min_detection_confidence,
                min_tracking_confidence=c.min_tracking_confidence,
            )
        except Exception as exc:  # the graph fails to start: a broken install
            raise MissingDependencyError(f"MediaPipe's pose graph did not start ({exc}); reinstall: {MEDIAPIPE_INSTALL}") from None

    @staticmethod
    def description() -> str:
        """The detector and its version, for the record (``keypoints_source.json``)."""
        from importlib.metadata import PackageNotFoundError, version

        try:
            v = version("mediapipe")
        except PackageNotFoundError:
            v = "unknown"
        return f"MediaPipe BlazePose (mediapipe {v}, model_complexity=1)"

    def __enter__(self) -> BlazePoseDetector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for name in ("_pose", "_roi_pose"):
            pose = getattr(self, name)
            if pose is not None:
                pose.close()
                setattr(self, name, None)

    def detect(self, rgb: np.ndarray) -> Keypoints2D | None:
        """BODY_25 keypoints of the most prominent person in an RGB uint8 image, or None."""
        return self.detect_frame(rgb).keypoints

    def detect_frame(
        self,
        rgb: np.ndarray,
        full_size: tuple[int, int] | None = None,
        roi_box_px: tuple[float, float, float, float] | None = None,
    ) -> Detection:
        """Keypoints and segmentation of the most prominent person.

        Args:
            rgb: RGB uint8 image, possibly a downscaled copy of the frame.
            full_size: ``(width, height)`` of the full frame the keypoints are given in
                (default: ``rgb``'s own size).
            roi_box_px: ``(x0, y0, x1, y1)`` full-frame pixels where the person probably is
                (e.g. the depth mask's person); used only when the whole image gives nobody
                and :attr:`DetectorConfig.roi_fallback` is on.
        """
        height, width = rgb.shape[:2]
        full_w, full_h = (width, height) if full_size is None else full_size
        scale = min(1.0, self.config.max_side_px / max(width, height))
        small = rgb if scale == 1.0 else cv2.resize(rgb, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
        use_roi = roi_box_px is not None and self.config.roi_fallback
        if use_roi and self._roi_streak > 0 and self._roi_streak % self.config.roi_retry_frames != 0:
            found = self._detect_roi(small, (full_w, full_h), roi_box_px)
            if found.keypoints is not None:
                self._roi_streak += 1
                return found
        result = self._pose.process(np.ascontiguousarray(small))
        if result.pose_landmarks is not None:
            self._roi_streak = 0
            seg = result.segmentation_mask if self.config.segmentation else None
            return Detection(self._keypoints(result.pose_landmarks.landmark, full_w, full_h, (0.0, 0.0, full_w, full_h)), seg)
        if not use_roi:
            self._roi_streak = 0
            return Detection(None)
        found = self._detect_roi(small, (full_w, full_h), roi_box_px)
        self._roi_streak = self._roi_streak + 1 if found.keypoints is not None else 0
        return found

    def detect_roi(self, rgb: np.ndarray, full_size: tuple[int, int], roi_box_px: tuple[float, float, float, float]) -> Detection:
        """Keypoints and segmentation from a square crop around ``roi_box_px`` (full-frame px)
        only, with a still-image detector (the video tracker is left as it is): a second look."""
        height, width = rgb.shape[:2]
        scale = min(1.0, self.config.max_side_px / max(width, height))
        small = rgb if scale == 1.0 else cv2.resize(rgb, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
        return self._detect_roi(small, full_size, roi_box_px)

    def _detect_roi(self, small: np.ndarray, full_size: tuple[int, int], box_px: tuple[float, float, float, float]) -> Detection:
        c = self.config
        full_w, full_h = full_size
        h, w = small.shape[:2]
        s = w / full_w  # full-frame px -> small px
        x0, y0, x1, y1 = box_px
        side = c.roi_scale * max(x1 - x0, y1 - y0, 1.0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        bx0, by0 = cx - side / 2, cy - side / 2  # crop square, full-frame px
        # the crop from the small image (outside it: black), resized to roi_side_px
        n = c.roi_side_px
        k = n / (side * s)  # small px -> crop px
        A = np.array([[k, 0.0, -bx0 * s * k], [0.0, k, -by0 * s * k]])
        crop = cv2.warpAffine(small, A, (n, n), flags=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        if self._roi_pose is None:
            self._roi_pose = self._start(static=True)
        result = self._roi_pose.process(np.ascontiguousarray(crop))
        if result.pose_landmarks is None:
            return Detection(None)
        kps = self._keypoints(result.pose_landmarks.landmark, full_w, full_h, (bx0, by0, side, side))
        seg = None
        if c.segmentation and result.segmentation_mask is not None:
            # back into the small image: dst(x) = crop(A x), A maps small px to crop px
            seg = cv2.warpAffine(result.segmentation_mask.astype(np.float32), A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderValue=0.0)
        return Detection(kps, seg, from_roi=True)

    def _keypoints(self, landmarks, full_w: int, full_h: int, box: tuple[float, float, float, float]) -> Keypoints2D:
        """BODY_25 from normalised landmarks of an image covering ``box`` = (x0, y0, w, h) full-frame px."""
        x0, y0, bw, bh = box
        xy = np.array([[x0 + p.x * bw, y0 + p.y * bh] for p in landmarks])
        vis = np.array([p.visibility for p in landmarks])
        body = blazepose_to_body25(xy, vis, full_w, full_h, self._offsets)
        empty = Keypoints2D.empty()
        return Keypoints2D(body, empty.hands, empty.face)


__all__ = [
    "BLAZEPOSE_NAMES",
    "BODY25_FROM_BLAZEPOSE",
    "BlazePoseDetector",
    "Detection",
    "DetectorConfig",
    "default_config",
    "input_reduction",
    "MEDIAPIPE_INSTALL",
    "blazepose_to_body25",
    "mediapipe_available",
]
