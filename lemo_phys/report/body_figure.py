"""Offscreen figure of the body model with its markers and contact-vertex sets.

The body (rest pose, or one frame of given parameters) is rendered with MuJoCo's
offscreen renderer (``MUJOCO_GL=egl``; Mesa's EGL works on CPU-only machines) from an
``MjSpec``-built model holding the mesh, one small sphere per marker and one smaller sphere
per contact vertex. Three orthographic panels — front, back and from below (the soles) —
are composed side by side with a legend; marker names are drawn next to the markers that
are visible in each panel.

Colours: left markers red, right markers blue, midline markers gold; contact vertices of
the heel subsets magenta, the toe subsets cyan, the rest of the soles orange, the gluteus
set violet.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lemo_phys.body.markers import MARKER_RADIUS_M
from lemo_phys.body.model import BodyModel, BodyParams
from lemo_phys.errors import OptionError
from lemo_phys.utils.atomic import atomic_path

log = logging.getLogger(__name__)

RGBA = tuple[float, float, float, float]
SKIN_RGBA: RGBA = (0.86, 0.76, 0.68, 1.0)
MARKER_RGBA: dict[str, RGBA] = {
    "left": (0.86, 0.12, 0.12, 1.0),
    "right": (0.12, 0.38, 0.92, 1.0),
    "mid": (0.95, 0.72, 0.05, 1.0),
}
CONTACT_RGBA: dict[str, RGBA] = {
    "heel": (0.85, 0.15, 0.75, 1.0),
    "toe": (0.05, 0.75, 0.80, 1.0),
    "sole": (0.98, 0.55, 0.10, 1.0),
    "gluteus": (0.50, 0.25, 0.85, 1.0),
}
CONTACT_RADIUS_M = 0.0045
BACKGROUND_RGB = (246, 246, 244)
MIDLINE_MARKERS = frozenset({"C7", "CLAV", "STRN", "T8", "MBLLY", "CHN1", "CHN2"})


@dataclass(frozen=True)
class View:
    """An orthographic view.

    Attributes:
        title: panel title (also the MuJoCo camera name).
        right: world direction of the image's +x axis.
        up: world direction of the image's +y axis (the camera looks along ``-(right x up)``).
        lower_body: fit the view to the lower half of the body (legs and pelvis) only.
        label_only: if set, only markers whose name contains one of these strings are labelled.
        half_height: the panel is half as tall as the full-height panels.
    """

    title: str
    right: tuple[float, float, float]
    up: tuple[float, float, float]
    lower_body: bool = False
    label_only: tuple[str, ...] | None = None
    half_height: bool = False


VIEWS: tuple[View, ...] = (
    View("front", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    View("back", (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    View("from below (soles)", (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), lower_body=True,
         label_only=("HEE", "TOE", "MT1", "MT5", "BUM"), half_height=True),
)
#: horizontal / vertical margins of a view around the fitted vertices (labels need room)
MARGIN_H, MARGIN_V = 1.22, 1.06


@dataclass(frozen=True)
class ViewGeometry:
    """Where a view looks: ``centre`` (3,) m, vertical ``span`` m, image size in pixels."""

    centre: np.ndarray
    span: float
    width: int
    height: int


def view_geometry(view: View, vertices: np.ndarray, width: int, height: int) -> ViewGeometry:
    """Centre and vertical extent of an orthographic ``view`` fitting ``vertices`` (V, 3) m."""
    if view.half_height:
        height = height // 2
    pts = vertices
    if view.lower_body:
        z0, z1 = vertices[:, 2].min(), vertices[:, 2].max()
        pts = vertices[vertices[:, 2] < z0 + 0.5 * (z1 - z0)]
    right, up = np.asarray(view.right), np.asarray(view.up)
    u, v = pts @ right, pts @ up
    centre = np.zeros(3)
    centre += right * (u.min() + u.max()) / 2 + up * (v.min() + v.max()) / 2
    back = np.cross(right, up)
    centre += back * float(np.mean(pts @ back))
    margin_v = MARGIN_V * (1.2 if view.half_height else 1.0)  # room for the title
    span = max(margin_v * float(np.ptp(v)), MARGIN_H * float(np.ptp(u)) * height / width)
    return ViewGeometry(centre, span, width, height)


def marker_side(name: str) -> str:
    """``"left"``, ``"right"`` or ``"mid"`` for a marker name (MTH3 = left, MTH7 = right)."""
    if name in MIDLINE_MARKERS:
        return "mid"
    if name == "MTH3" or name.startswith("L"):
        return "left"
    if name == "MTH7" or name.startswith("R"):
        return "right"
    raise ValueError(f"cannot tell the side of marker {name!r}")


def contact_category(set_name: str) -> str:
    """Colour category of a contact set name (``left_heel`` -> ``heel``, ``gluteus`` -> ``gluteus``)."""
    for cat in ("heel", "toe", "sole", "gluteus"):
        if set_name.endswith(cat):
            return cat
    raise ValueError(f"unknown contact set {set_name!r}")


def contact_colours(sets: Mapping[str, Sequence[int]]) -> dict[int, str]:
    """Vertex id -> colour category; heel/toe subsets override the whole-sole colour."""
    order = {"sole": 0, "gluteus": 0, "heel": 1, "toe": 1}
    out: dict[int, str] = {}
    for name in sorted(sets, key=lambda n: order[contact_category(n)]):
        cat = contact_category(name)
        for v in sets[name]:
            out[int(v)] = cat
    return out


def _posed_vertices(model: BodyModel, params: BodyParams | None, frame: int) -> np.ndarray:
    """``(V, 3)`` metres: the body's vertices at ``frame`` of ``params`` (rest pose if None)."""
    import torch

    if params is None:
        params = model.empty_params(1)
    if not 0 <= frame < params.num_frames:
        raise OptionError(f"frame {frame} out of range: the parameters have {params.num_frames} frames")
    with torch.no_grad():
        out = model(params.slice(frame, frame + 1))
    assert out.vertices is not None
    return out.vertices[0].double().cpu().numpy()


def _camera_quat(right: np.ndarray, up: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion of a camera whose image x is ``right`` and image y is ``up``
    (the camera looks along ``-(right x up)``)."""
    import mujoco

    back = np.cross(right, up)
    mat = np.stack([right, up, back], axis=1)  # columns = camera axes in world
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def build_scene(
    vertices: np.ndarray,
    faces: np.ndarray,
    marker_pos: Mapping[str, np.ndarray],
    contacts: Mapping[int, str],
    width: int,
    height: int,
):
    """An ``MjModel`` holding the body mesh, marker spheres, contact spheres and one
    orthographic camera per :data:`VIEWS` entry.

    Returns ``(model, marker_geom_ids)`` with ``marker_geom_ids[name]`` the geom id of each
    marker sphere.
    """
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "body_figure"
    spec.visual.global_.offwidth = width
    spec.visual.global_.offheight = height
    spec.visual.quality.offsamples = 8
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    spec.visual.map.znear = 0.01
    mesh = spec.add_mesh()
    mesh.name = "body"
    mesh.uservert = vertices.astype(np.float64).reshape(-1).tolist()
    mesh.userface = faces.astype(np.int32).reshape(-1).tolist()
    mesh.smoothnormal = True
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    world = spec.worldbody
    for d in ((0.4, 0.8, -0.5), (-0.4, -0.8, -0.5), (0.0, 0.3, 0.9)):
        light = world.add_light()
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.dir = list(d)
        light.diffuse = [0.28, 0.28, 0.28]
        light.specular = [0.05, 0.05, 0.05]
        light.castshadow = False
    body_geom = world.add_geom()
    body_geom.type = mujoco.mjtGeom.mjGEOM_MESH
    body_geom.meshname = "body"
    body_geom.rgba = list(SKIN_RGBA)
    body_geom.contype = body_geom.conaffinity = 0
    names: list[str] = []
    for name, pos in marker_pos.items():
        g = world.add_geom()
        g.name = f"marker_{name}"
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [MARKER_RADIUS_M, 0, 0]
        g.pos = [float(c) for c in pos]
        g.rgba = list(MARKER_RGBA[marker_side(name)])
        g.contype = g.conaffinity = 0
        names.append(name)
    for vid, cat in contacts.items():
        g = world.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [CONTACT_RADIUS_M, 0, 0]
        g.pos = [float(c) for c in vertices[vid]]
        g.rgba = list(CONTACT_RGBA[cat])
        g.contype = g.conaffinity = 0
    extent = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    for view in VIEWS:
        geo = view_geometry(view, vertices, width, height)
        right, up = np.asarray(view.right), np.asarray(view.up)
        cam = world.add_camera()
        cam.name = view.title
        cam.pos = (geo.centre + np.cross(right, up) * 2 * extent).tolist()
        cam.quat = _camera_quat(right, up).tolist()
        cam.proj = mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC
        cam.fovy = geo.span
    spec.visual.map.zfar = 4 * extent
    model = spec.compile()
    geom_ids = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"marker_{n}") for n in names}
    return model, geom_ids


def _project(point: np.ndarray, view: View, geo: ViewGeometry) -> tuple[float, float]:
    """Pixel ``(col, row)`` of a world point (3,) m in an orthographic view."""
    d = point - geo.centre
    scale = geo.height / geo.span
    return (geo.width / 2 + float(d @ np.asarray(view.right)) * scale,
            geo.height / 2 - float(d @ np.asarray(view.up)) * scale)


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def render_body_markers_png(
    model: BodyModel,
    out_path: str | os.PathLike[str],
    params: BodyParams | None = None,
    *,
    frame: int = 0,
    labels: bool = True,
    contact_sets: Mapping[str, Sequence[int]] | None = None,
    panel_size: tuple[int, int] = (720, 960),
) -> Path:
    """Render front, back and bottom views of the body with markers and contact vertices.

    Args:
        model: the body model; its ``marker_names`` are all drawn.
        out_path: destination PNG (written atomically).
        params: pose/shape parameters; ``None`` renders the rest pose of the average body.
        frame: which frame of ``params`` to render.
        labels: draw marker names beside the markers visible in each panel.
        contact_sets: name -> vertex ids to colour; default: Anny's contact sets for an
            Anny model, none for other backends (logged).
        panel_size: ``(width, height)`` pixels of one full-height panel; the figure is
            ``3 * width`` by ``height`` pixels.

    Returns:
        ``out_path`` as a :class:`Path`.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco
    from PIL import Image

    if contact_sets is None:
        if model.name == "anny":
            from lemo_phys.body.markers import anny_contact_sets

            contact_sets = anny_contact_sets()
        else:
            log.info("no contact-vertex sets are defined for body model %r; drawing markers only", model.name)
            contact_sets = {}
    width, height = panel_size
    vertices = _posed_vertices(model, params, frame)
    names = tuple(model.marker_names)
    ids = model.marker_vertex_ids(names)
    marker_pos = {n: vertices[i] for n, i in zip(names, ids)}
    mj_model, geom_ids = build_scene(vertices, model.faces, marker_pos, contact_colours(contact_sets), width, height)
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    panels = []
    for view in VIEWS:
        geo = view_geometry(view, vertices, width, height)
        rgb, seg = _render_view(mj_model, data, view.title, geo.width, geo.height)
        img = Image.fromarray(rgb)
        if labels:
            shown = {n: p for n, p in marker_pos.items()
                     if view.label_only is None or any(k in n for k in view.label_only)}
            _draw_labels(img, seg, shown, geom_ids, view, geo)
        _draw_title(img, view.title)
        panels.append(img)
    figure = _compose(panels, model, len(names), contact_sets, width, height)
    out = Path(out_path)
    with atomic_path(out, suffix=".png") as tmp:
        figure.save(tmp, format="PNG", optimize=True)
    log.info("wrote body figure %s", out)
    return out


def _render_view(mj_model, data, camera: str, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb (H, W, 3) uint8, geom ids (H, W) int)`` of one camera; background pixels are
    painted :data:`BACKGROUND_RGB` and have geom id -1."""
    import mujoco

    cam = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    renderer = mujoco.Renderer(mj_model, height=height, width=width)
    try:
        renderer.update_scene(data, camera=cam)
        rgb = renderer.render().copy()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=cam)
        seg = renderer.render()[..., 0].copy()
    finally:
        renderer.close()
    rgb[seg < 0] = BACKGROUND_RGB
    return rgb, seg


def _visible(seg: np.ndarray, col: float, row: float, geom_id: int) -> bool:
    """True if the marker sphere ``geom_id`` is seen near pixel ``(col, row)``."""
    h, w = seg.shape
    c, r = int(round(col)), int(round(row))
    patch = seg[max(r - 3, 0):min(r + 4, h), max(c - 3, 0):min(c + 4, w)]
    return bool((patch == geom_id).any())


def _draw_labels(img, seg: np.ndarray, marker_pos: Mapping[str, np.ndarray], geom_ids: Mapping[str, int],
                 view: View, geo: ViewGeometry) -> None:
    """Write the names of visible markers beside them, on the side away from the image centre."""
    from PIL import ImageDraw

    draw = ImageDraw.Draw(img)
    font = _font(11)
    w, _ = img.size
    placed: list[tuple[float, float, float, float]] = []
    items = []
    for name, pos in marker_pos.items():
        col, row = _project(pos, view, geo)
        if _visible(seg, col, row, geom_ids[name]):
            items.append((row, col, name))
    for row, col, name in sorted(items):
        tw = draw.textlength(name, font=font)
        left = col < w / 2
        x = col - 9 - tw if left else col + 9
        y = row - 6
        box = (x - 2, y - 1, x + tw + 2, y + 12)
        for _ in range(8):  # nudge down past labels already drawn
            if not any(_overlap(box, b) for b in placed):
                break
            y += 12
            box = (x - 2, y - 1, x + tw + 2, y + 12)
        placed.append(box)
        end = (box[2] if left else box[0], y + 6)
        draw.line([(col, row), end], fill=(110, 110, 110), width=1)
        draw.rectangle(box, fill=(255, 255, 255), outline=(200, 200, 200))
        draw.text((x, y), name, fill=(20, 20, 20), font=font)


def _overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _draw_title(img, title: str) -> None:
    from PIL import ImageDraw

    ImageDraw.Draw(img).text((14, 10), title, fill=(40, 40, 40), font=_font(20))


def _compose(panels, model: BodyModel, n_markers: int, contact_sets: Mapping[str, Sequence[int]],
             width: int, height: int):
    """Full-height panels side by side; half-height panels stacked in the last column above
    the legend."""
    from PIL import Image, ImageDraw

    full = [p for p, v in zip(panels, VIEWS) if not v.half_height]
    half = [p for p, v in zip(panels, VIEWS) if v.half_height]
    fig = Image.new("RGB", (width * (len(full) + (1 if half else 0)), height), BACKGROUND_RGB)
    for i, p in enumerate(full):
        fig.paste(p, (i * width, 0))
    x0, y = width * len(full), 0
    for p in half:
        fig.paste(p, (x0, y))
        y += p.size[1]
    draw = ImageDraw.Draw(fig)
    draw.line([(x0, 0), (x0, height)], fill=(215, 215, 212), width=1)
    for i in range(1, len(full)):
        draw.line([(i * width, 0), (i * width, height)], fill=(215, 215, 212), width=1)
    if half:
        draw.line([(x0, y), (x0 + width, y)], fill=(215, 215, 212), width=1)
    x = (x0 if half else 0) + 24
    y += 24
    draw.text((x, y), f"{model.name} body model, {n_markers} markers", fill=(30, 30, 30), font=_font(18))
    y += 34
    font = _font(15)
    entries = [(f"{k} markers", MARKER_RGBA[k], None) for k in ("left", "right", "mid")]
    for cat in ("sole", "heel", "toe", "gluteus"):
        members = [n for n in contact_sets if contact_category(n) == cat]
        if members:
            counts = " / ".join(str(len(contact_sets[n])) for n in members)
            entries.append((f"{cat} contact vertices", CONTACT_RGBA[cat], f"{', '.join(members)}: {counts}"))
    for text, rgba, detail in entries:
        colour = tuple(int(255 * c) for c in rgba[:3])
        draw.ellipse((x, y + 3, x + 14, y + 17), fill=colour)
        draw.text((x + 24, y), text, fill=(30, 30, 30), font=font)
        if detail:
            draw.text((x + 24, y + 19), detail, fill=(100, 100, 100), font=_font(12))
            y += 16
        y += 28
    return fig
