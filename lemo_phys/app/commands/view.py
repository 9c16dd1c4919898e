"""CLI command ``view``; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import user_errors
from lemo_phys.errors import OptionError, MissingDependencyError

log = logging.getLogger(__name__)

INSTALL_HINT = 'the viewer needs rerun-sdk: pip install -e ".[view]"'
#: the rerun-sdk versions this module is written for
RERUN_VERSIONS = ">=0.41,<0.42"


def import_rerun():
    """``rerun`` (the rerun-sdk package); :class:`InputError` naming the install command when missing."""
    try:
        import rerun as rr
    except ImportError:
        raise MissingDependencyError(INSTALL_HINT) from None
    return rr


def _info_markdown(sources, stats, mesh_every: int) -> str:
    lines = [
        "# lemo-phys view",
        "",
        "World frame **z up**, right-handed, **metres**; timelines `frame` (capture frames at "
        f"{stats.fps:g} fps) and `time` (seconds). Quaternions in lemo-phys files are wxyz.",
        "",
        "## Loaded",
        "",
        *[f"* {line}" for line in sources.found],
        "",
        f"Body meshes every {mesh_every} frame(s); joints, skeletons and contacts every frame." if mesh_every else "Body meshes off; joints, skeletons and contacts every frame.",
        "",
        "Colours: ground truth grey, stage 1 orange, stage 2 yellow, stage 3 green, refined blue, "
        "contact markers red, 2D keypoints yellow with cyan limbs.",
    ]
    return "\n".join(lines)


def build_view(
    rec,
    folder: Path | None,
    motions: list[Path] = (),  # type: ignore[assignment]
    recording: Path | None = None,
    scene: Path | None = None,
    mesh_every: int | None = None,
    images: bool = False,
    model_path: Path | None = None,
):
    """Log everything :func:`lemo_phys.app.view.sources.find_sources` finds to the Rerun stream ``rec``.

    ``mesh_every``: body meshes every Nth frame (None: every frame while the meshes fit
    :data:`lemo_phys.app.view.bodies.MESH_BUDGET_BYTES`; 0: none). Returns ``(sources, stats)``.
    """
    rr = import_rerun()
    from lemo_phys.io.amass import read_amass
    from lemo_phys.app.view import bodies as B
    from lemo_phys.app.view import rrd
    from lemo_phys.app.view.robot import pose_robot
    from lemo_phys.app.view.sources import find_sources

    sources = find_sources(folder, list(motions), recording, scene)
    rec.set_log_time_enabled(False)  # only the capture's timelines (frame, time), not the wall clock of logging
    rec.set_log_tick_enabled(False)
    stats = rrd.ViewStats()
    read = [(m, read_amass(m.path)) for m in sources.motions]
    stats.fps = read[0][1].fps if read else 30.0
    models = B.load_models([a for _, a in read], model_path=model_path) if read else {}
    if mesh_every is None:
        n_vertices = max((getattr(mdl, "num_vertices", 0) for mdl in models.values() if mdl is not None), default=0)
        mesh_every = B.mesh_stride([a.n_frames for _, a in read if models.get(a.body_model) is not None], n_vertices)
    if sources.scene is not None:
        rrd.log_scene(rr, rec, sources.scene)
    last: dict[str, int] = {}  # entity -> its last frame on the "frame" timeline
    for k, (m, motion) in enumerate(read):
        frames = B.mesh_frame_indices(motion.n_frames, mesh_every)
        body = B.pose_body(m.name, motion, models.get(motion.body_model), frames)
        rrd.log_body(rr, rec, body, stats.fps, rrd.color_of(m.name, k), stats)
        last[f"world/{m.name}"] = int(rrd.timeline(body.n_frames, body.fps, stats.fps)[0][-1])
        log.info("%s: %d frames, meshes on %d", m.name, body.n_frames, len(body.mesh_frames))
    if sources.robot is not None:
        robot = pose_robot(sources.robot.motion, sources.robot.mjcf)
        rrd.log_robot(rr, rec, robot, stats.fps, stats)
        last["world/robot"] = int(rrd.timeline(robot.n_frames, robot.fps, stats.fps)[0][-1])
        log.info("robot %s: %d frames, %d geoms", robot.name, robot.n_frames, len(robot.geoms))
    if sources.recording is not None:
        n = rrd.log_camera(rr, rec, sources.recording, stats.fps, stats, images=images)
        last["world/camera/image"] = n - 1
    stats.n_frames = max(last.values(), default=-1) + 1
    for entity, end in last.items():
        if entity != "world/camera/image":  # the camera's pose and pinhole are static: keep the frustum
            rrd.clear_after(rr, rec, entity, end, stats.fps, stats.n_frames)
    rrd.log_conventions(rr, rec, _info_markdown(sources, stats, mesh_every))
    return sources, stats


def register(app: typer.Typer) -> None:
    """Add ``view`` to ``app``."""

    @app.command("view")
    @user_errors(out_dirs=(), out_files=("save",))
    def view(
        folder: Optional[Path] = typer.Argument(None, help="A `lemo-phys demo` output, a fit, physics or retarget output folder, or a motion .npz."),
        save: Optional[Path] = typer.Option(None, "--save", help="Write the recording to this .rrd file (open it with `rerun FILE.rrd`) instead of opening a viewer."),
        motion: Optional[list[Path]] = typer.Option(None, "--motion", "-m", help="Also show this motion .npz (AMASS-style); repeatable."),
        recording: Optional[Path] = typer.Option(None, "--recording", help="PROX-layout recording <root>/recordings/<name>: camera, 2D keypoints, gt.npz. Default: the one fit.json names."),
        scene: Optional[Path] = typer.Option(None, "--scene", help="Scene mesh. Default: the fit's, else the recording's, else the retarget's."),
        mesh_every: Optional[int] = typer.Option(None, "--mesh-every", min=0, help="Body meshes every Nth frame (0: joints only). Default: every frame while meshes stay under ~100 MB."),
        images: bool = typer.Option(False, "--images", help="Also show the recording's colour frames (bigger file)."),
        web: bool = typer.Option(False, "--web", help="Serve the web viewer over HTTP instead of opening the native viewer (the default without a display)."),
        web_port: int = typer.Option(9090, "--web-port", min=1, max=65535, help="Port of the web viewer (--web)."),
        model_path: Optional[Path] = typer.Option(None, "--model-path", help="Folder of SMPL-X model files (SMPL-X motions only)."),
    ) -> None:
        """Show a capture on a timeline in the Rerun viewer: scene, fitted stages, ground truth, refined motion, robot, camera and 2D keypoints."""
        if folder is None and not motion and recording is None:
            raise OptionError("give a folder (e.g. demo-output), --motion files or --recording")
        if folder is not None and folder.is_file() and folder.suffix == ".npz":
            folder, motion = None, [folder, *(motion or [])]  # `lemo-phys view walk.npz`: a motion file
        if save is not None and save.suffix != ".rrd":
            raise OptionError(f"--save {save}: the file name must end in .rrd")
        rr = import_rerun()
        rec = rr.RecordingStream("lemo-phys")
        if save is not None:
            from lemo_phys.utils.atomic import atomic_path

            with atomic_path(save, suffix=".rrd") as tmp:
                rec.save(str(tmp))
                sources, stats = build_view(rec, folder, motion or [], recording, scene, mesh_every, images, model_path)
                from lemo_phys.app.view.rrd import blueprint

                rec.send_blueprint(blueprint(rr, sources.recording is not None))
                rec.flush()
                rec.disconnect()
            size = os.path.getsize(save) / 1e6
            typer.echo(f"wrote {save} ({size:.1f} MB, {stats.n_frames} frames at {stats.fps:g} fps); open it with: rerun {save}")
            return
        from lemo_phys.app.view.rrd import blueprint

        if web or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            import time
            import urllib.parse

            uri = rec.serve_grpc()
            rr.serve_web_viewer(web_port=web_port, connect_to=uri, open_browser=False)
            sources, stats = build_view(rec, folder, motion or [], recording, scene, mesh_every, images, model_path)
            rec.send_blueprint(blueprint(rr, sources.recording is not None))
            typer.echo(f"open http://localhost:{web_port}/?url={urllib.parse.quote(uri, safe='')} in a browser ({stats.n_frames} frames; Ctrl-C stops the server)")

            while True:
                time.sleep(3600)
        rec.spawn()
        sources, stats = build_view(rec, folder, motion or [], recording, scene, mesh_every, images, model_path)
        rec.send_blueprint(blueprint(rr, sources.recording is not None))
        rec.flush()
        typer.echo(f"sent {stats.n_frames} frames to the Rerun viewer")

