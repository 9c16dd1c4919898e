"""Side-by-side video of the human motion and the retargeted robot in the scene (MuJoCo offscreen).

Left panel: the human as a capsule skeleton of its 22 joints (drawn as extra scene geoms);
right panel: the robot, with the human skeleton faintly overlaid. Both panels use the
same camera, following the person (1 s moving average) from the room-centre side. Offscreen
rendering needs ``MUJOCO_GL=egl`` (Mesa's EGL works on CPU-only machines) or ``osmesa``.

The video plays in browsers: **H.264** (``yuv420p``, ``+faststart``) in an ``.mp4`` through the
ffmpeg binary that the ``imageio-ffmpeg`` wheel ships (:func:`video_encoder`), else **VP9** (or
VP8) in a ``.webm`` through OpenCV; :func:`render_side_by_side` returns the path it wrote
(``retarget.mp4``, or ``retarget.webm`` in the fallback). OpenCV's ``mp4v`` (MPEG-4 Part 2)
is not used: Chromium refuses it.

Floors: a scene world has both the scene's floor mesh and the infinite floor plane at the
same height; the plane is drawn :data:`PLANE_DROP_M` lower (in the rendered scene only), so
the two do not z-fight and the plane shows only where the scan has no floor.
"""

from __future__ import annotations

import functools
import logging
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lemo_phys.errors import OptionError, MissingDependencyError
from lemo_phys.retarget.scaling import CANONICAL_PARENTS
from lemo_phys.utils.atomic import atomic_path

log = logging.getLogger(__name__)

#: metres the floor plane is drawn below the scene's floor mesh (against z-fighting)
PLANE_DROP_M = 0.005


@dataclass(frozen=True)
class VideoEncoder:
    """How a video is written: ``backend`` (``ffmpeg`` or ``opencv``), ``codec``, file
    ``suffix`` and MIME ``type`` for an HTML ``<video>``/``<source>``."""

    backend: str
    codec: str
    suffix: str
    mime: str


H264 = VideoEncoder("ffmpeg", "libx264", ".mp4", "video/mp4")
VP9 = VideoEncoder("opencv", "VP90", ".webm", "video/webm")
VP8 = VideoEncoder("opencv", "VP80", ".webm", "video/webm")


@functools.lru_cache(maxsize=1)
def _ffmpeg_h264() -> str | None:
    """imageio-ffmpeg's ffmpeg binary when it has libx264, else None."""
    try:
        import imageio_ffmpeg
    except ImportError:
        log.info("imageio-ffmpeg is not installed: videos are VP9/VP8 WebM (pip install imageio-ffmpeg for H.264 MP4)")
        return None
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
        out = subprocess.run([exe, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        log.info("imageio-ffmpeg's ffmpeg is not usable (%s): videos are WebM", exc)
        return None
    return exe if " libx264 " in out else None


def _opencv_ok(fourcc: str) -> bool:
    import tempfile

    import cv2

    with tempfile.TemporaryDirectory(prefix="lemo-video-") as tmp:
        w = cv2.VideoWriter(str(Path(tmp) / "probe.webm"), cv2.VideoWriter_fourcc(*fourcc), 10.0, (64, 64))
        ok = w.isOpened()
        w.release()
    return ok


def video_encoder(prefer: str = "auto") -> VideoEncoder:
    """The encoder videos are written with: ``auto`` = H.264 MP4 when imageio-ffmpeg's ffmpeg
    has libx264, else VP9 WebM, else VP8 WebM (OpenCV). ``prefer`` = ``h264|vp9|vp8`` forces one
    (:class:`InputError` when it is not available)."""
    if prefer not in ("auto", "h264", "vp9", "vp8"):
        raise OptionError(f"video encoder must be auto, h264, vp9 or vp8, not {prefer!r}")
    if prefer in ("auto", "h264") and _ffmpeg_h264() is not None:
        return H264
    if prefer == "h264":
        raise OptionError("H.264 needs imageio-ffmpeg's ffmpeg with libx264: pip install imageio-ffmpeg")
    for enc in (VP9, VP8):
        if prefer in ("auto", enc.codec[:3].lower()) and _opencv_ok(enc.codec):
            return enc
    raise MissingDependencyError("no browser-playable video encoder: pip install imageio-ffmpeg (H.264) or an OpenCV build with libvpx (WebM)")


class VideoWriter:
    """Write RGB ``uint8 (H, W, 3)`` frames to ``path`` with ``encoder`` (see :func:`video_encoder`)."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int], encoder: VideoEncoder):
        self.path, self.encoder, self.size = Path(path), encoder, size
        w, h = size
        if w % 2 or h % 2:
            raise OptionError(f"video frames must have even width and height for yuv420p, got {w}x{h}")
        if encoder.backend == "ffmpeg":
            import imageio_ffmpeg

            self._gen = imageio_ffmpeg.write_frames(
                str(self.path), (w, h), fps=float(fps), codec=encoder.codec, pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
                quality=None, macro_block_size=2, ffmpeg_log_level="error",
                output_params=["-crf", "23", "-preset", "veryfast", "-profile:v", "high", "-movflags", "+faststart"],
            )
            self._gen.send(None)
        else:
            import cv2

            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*encoder.codec), float(fps), (w, h))
            if not self._cv.isOpened():
                raise MissingDependencyError(f"OpenCV cannot open a {encoder.codec} writer for {self.path}")

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"video frame of shape {rgb.shape}, expected {(self.size[1], self.size[0], 3)}")
        if self.encoder.backend == "ffmpeg":
            self._gen.send(np.ascontiguousarray(rgb, dtype=np.uint8))
        else:
            self._cv.write(np.ascontiguousarray(rgb[:, :, ::-1]))

    def close(self) -> None:
        if self.encoder.backend == "ffmpeg":
            self._gen.close()
        else:
            self._cv.release()


def video_html(src: str, mime: str | None = None, width: int | None = None) -> str:
    """An HTML ``<video>`` element playing ``src`` (a path relative to the page, e.g.
    ``retarget.mp4``), with a download link as its fallback content. ``mime`` defaults from
    the suffix (``video/mp4`` or ``video/webm``)."""
    import html

    if mime is None:
        mime = "video/webm" if src.lower().endswith(".webm") else "video/mp4"
    s = html.escape(src, quote=True)
    w = f' width="{int(width)}"' if width else ""
    return (
        f'<video controls muted loop playsinline preload="metadata"{w}>'
        f'<source src="{s}" type="{html.escape(mime, quote=True)}">'
        f'<a href="{s}">{html.escape(src)}</a></video>'
    )


def drop_planes(scene, model, drop: float = PLANE_DROP_M) -> int:
    """Lower every plane geom of ``model`` in the rendered ``scene`` (an ``MjvScene`` after
    ``update_scene``) by ``drop`` metres when the model also has visible mesh geoms, so a
    floor plane and a scanned floor mesh at the same height do not z-fight. Returns how many
    were lowered."""
    import mujoco

    planes = set(np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).tolist())
    visible_mesh = bool(np.any((model.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (model.geom_rgba[:, 3] > 0)))
    if not planes or not visible_mesh:
        return 0
    n = 0
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in planes:
            g.pos[2] -= drop
            n += 1
    return n


def _add_skeleton(scene, joints: np.ndarray, rgba: tuple[float, float, float, float], radius: float = 0.03) -> None:
    import mujoco

    for j, p in enumerate(CANONICAL_PARENTS):
        if scene.ngeom >= scene.maxgeom - 1:
            return
        g = scene.geoms[scene.ngeom]
        if p < 0:
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius * 1.5, 0, 0]), joints[j], np.eye(3).reshape(-1), np.array(rgba, np.float32))
        else:
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).reshape(-1), np.array(rgba, np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, joints[p].astype(np.float64), joints[j].astype(np.float64))
        scene.ngeom += 1


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (20, 20, 20), 2, cv2.LINE_AA)
    return img


def render_side_by_side(
    path: str | Path,
    model,
    qpos: np.ndarray,
    human_joints: np.ndarray,
    fps: float,
    width: int = 400,
    height: int = 320,
    stride: int = 3,
    titles: tuple[str, str] = ("human", "robot"),
    encoder: VideoEncoder | None = None,
) -> Path:
    """Write the video: left the human skeleton ``(T, 22, 3)`` m, right the robot along
    ``qpos (T, nq)`` (root quaternion WXYZ) in ``model``; every ``stride``-th frame.

    ``path``'s suffix is replaced by the encoder's (:func:`video_encoder`: ``.mp4`` H.264, or
    ``.webm``); the path written is returned, and a stale file of the other format beside it
    is removed."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    enc = encoder or video_encoder()
    path = Path(path).with_suffix(enc.suffix)

    if len(qpos) != len(human_joints):
        raise ValueError(f"video: {len(qpos)} robot frames but {len(human_joints)} human frames")
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # no GL context available
        raise MissingDependencyError(f"cannot create an offscreen MuJoCo renderer ({exc}); set MUJOCO_GL=egl or osmesa, or pass --no-video") from None
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    pelvis = human_joints[:, 0].astype(np.float64)
    k = max(1, int(fps))  # ~1 s moving average keeps the camera calm
    kernel = np.ones(k) / k
    look = np.stack([np.convolve(np.pad(pelvis[:, i], (k // 2, k - 1 - k // 2), mode="edge"), kernel, mode="valid") for i in range(3)], axis=1)
    # Look from the room's centre side (so walls stay behind the person), fixed for the clip.
    center = np.asarray(model.stat.center[:2], np.float64)
    away = pelvis[:, :2].mean(axis=0) - center
    azimuth = float(np.degrees(np.arctan2(away[1], away[0]))) if np.linalg.norm(away) > 0.3 else 135.0
    cam.distance, cam.azimuth, cam.elevation = 2.8, azimuth, -25.0
    opt = mujoco.MjvOption()
    for g in range(6):
        opt.geomgroup[g] = 1 if g in (0, 1, 2) else 0
    with atomic_path(path, suffix=enc.suffix) as tmp:
        writer = VideoWriter(tmp, float(fps) / stride, (2 * width, height), enc)
        try:
            hidden = qpos[0].copy()
            hidden[2] -= 100.0  # robot out of view for the human panel
            for t in range(0, len(qpos), stride):
                cam.lookat[:] = look[t] + np.array([0.0, 0.0, 0.1])
                panels = []
                for side in (0, 1):
                    data.qpos[:] = hidden if side == 0 else qpos[t]
                    if side == 0:
                        data.qpos[:2] = qpos[t, :2]
                    mujoco.mj_kinematics(model, data)
                    renderer.update_scene(data, camera=cam, scene_option=opt)
                    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
                        renderer.scene.flags[flag] = 0  # 5x faster on CPU (llvmpipe)
                    drop_planes(renderer.scene, model)
                    _add_skeleton(renderer.scene, human_joints[t], (0.85, 0.45, 0.2, 1.0) if side == 0 else (0.85, 0.45, 0.2, 0.25), 0.03 if side == 0 else 0.012)
                    img = renderer.render()
                    panels.append(_label(np.ascontiguousarray(img), f"{titles[side]}  frame {t}"))
                writer.write(np.concatenate(panels, axis=1))
        finally:
            writer.close()
            renderer.close()
    for other in (".mp4", ".webm"):
        if other != enc.suffix:
            path.with_suffix(other).unlink(missing_ok=True)
    log.info("wrote %s (%s)", path, enc.codec)
    return path
