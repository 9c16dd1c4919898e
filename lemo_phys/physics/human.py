"""Physics checks of one or several body motions in a scene, end to end.

:func:`check_human_motion` builds the MuJoCo world for a fitted body motion
(humanoid from the body shape, :func:`lemo_phys.physics.humanoid.build_humanoid`;
convex-decomposed scene, :func:`lemo_phys.physics.scene.decompose_scene`, cached;
floor plane; :func:`lemo_phys.physics.world.build_world`), converts the motion to qpos
(:func:`lemo_phys.physics.qpos.motion_to_qpos`, root quaternion **wxyz**) and runs
:func:`lemo_phys.physics.checks.check_motion` with the motion's LEMO foot-contact labels
(``contacts (T, 4)``: left heel, right heel, left toe, right toe) as the claimed contacts
of the sites ``contact/l_heel, contact/r_heel, contact/l_toe, contact/r_toe`` (and of the
ball-of-foot sites ``contact/l_ball, contact/r_ball``: heel or toe claimed).

World z-up, metres, seconds. ``lemo-phys physics`` (:func:`lemo_phys.app.runs.run_physics`)
runs this on several motions and writes the report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from lemo_phys.errors import InputFileError
from lemo_phys.io.amass import AmassMotion
from lemo_phys.physics import CONCAVITY_THRESHOLD
from lemo_phys.physics.checks import CheckConfig, CheckResult, check_motion

if TYPE_CHECKING:
    from lemo_phys.body.model import BodyModel
    from lemo_phys.physics.humanoid import Humanoid
    from lemo_phys.physics.simulate import TrackingConfig
    from lemo_phys.physics.tracking import TrackingResult
    from lemo_phys.scene.mesh import SceneMesh

log = logging.getLogger(__name__)

#: humanoid contact sites in LEMO contact-label order
HUMAN_CONTACT_SITES: tuple[str, ...] = ("contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe", "contact/l_ball", "contact/r_ball")
#: the ball-of-foot sites have no LEMO label: a foot's ball is claimed when its heel or toe is
_BALL_OF = {"contact/l_ball": ("contact/l_heel", "contact/l_toe"), "contact/r_ball": ("contact/r_heel", "contact/r_toe")}
_LEMO_LABEL_SITE = {"LHEE": "contact/l_heel", "RHEE": "contact/r_heel", "LTOE": "contact/l_toe", "RTOE": "contact/r_toe"}


@dataclass(frozen=True)
class PipelineConfig:
    """Options of :func:`check_human_motion`.

    Attributes:
        checks: thresholds of the checks.
        decompose_threshold: CoACD concavity threshold of the scene decomposition
            (default :data:`lemo_phys.physics.CONCAVITY_THRESHOLD`).
        simulate: also run the PD-tracking simulation check.
        far_from_scene_m: warn when the motion's root leaves the scene's bounding box
            (grown by this margin, metres) in any frame.
    """

    checks: CheckConfig = field(default_factory=CheckConfig)
    decompose_threshold: float = CONCAVITY_THRESHOLD
    simulate: bool = True
    far_from_scene_m: float = 1.0


@dataclass
class HumanWorld:
    """A compiled humanoid + scene world and how to map a motion onto it."""

    humanoid: Humanoid
    model: mujoco.MjModel
    floor_z: float


def validate_motion(motion: AmassMotion) -> None:
    """Raise :class:`InputError` naming the first frame with a non-finite pose/translation."""
    for key in ("trans", "root_orient", "poses"):
        arr = np.asarray(getattr(motion, key), dtype=np.float64).reshape(motion.n_frames, -1)
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise InputFileError(f"{motion.source or 'motion'}: key '{key}' is not finite at frame {int(bad[0])}; fix or cut that frame")


def warn_if_far(motion: AmassMotion, scene_mesh: SceneMesh, margin: float) -> bool:
    """Log a warning (and return True) when the root leaves the scene's box grown by ``margin`` m."""
    if scene_mesh is None:
        return False
    lo = scene_mesh.vertices.min(axis=0) - margin
    hi = scene_mesh.vertices.max(axis=0) + margin
    root = np.asarray(motion.trans, dtype=np.float64)
    if motion.joints is not None:
        root = np.asarray(motion.joints[:, 0], dtype=np.float64)
    out = np.flatnonzero(((root < lo) | (root > hi)).any(axis=1))
    if out.size:
        log.warning(
            "%s: the body is far from the scene in %d of %d frames (first: frame %d at %s m; scene box %s .. %s m); "
            "is the motion in the scene's world frame?",
            motion.source or "motion", out.size, motion.n_frames, int(out[0]), np.round(root[out[0]], 2).tolist(),
            np.round(lo + margin, 2).tolist(), np.round(hi - margin, 2).tolist(),
        )
        return True
    return False


def build_human_world(body: BodyModel, betas: np.ndarray, scene_mesh: SceneMesh | None = None, *, floor_z: float | None = 0.0, cfg: PipelineConfig = PipelineConfig()) -> HumanWorld:
    """Humanoid for ``betas`` + convex scene (cached decomposition) + floor, compiled."""
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.world import build_world

    humanoid = build_humanoid(body, betas)
    convex = None
    if scene_mesh is not None:
        from lemo_phys.physics.scene import decompose_scene

        convex = decompose_scene(scene_mesh, threshold=cfg.decompose_threshold)
    spec = build_world(humanoid, convex, visual_mesh=scene_mesh, floor_z=floor_z)
    return HumanWorld(humanoid, spec.compile(), 0.0 if floor_z is None else float(floor_z))


def claimed_contacts(motion: AmassMotion) -> np.ndarray | None:
    """(T, 6) claimed contacts in :data:`HUMAN_CONTACT_SITES` order from the motion's LEMO labels
    (the ball of a foot: its heel or toe label), or None."""
    if motion.contacts is None or motion.contact_names is None:
        return None
    names = tuple(motion.contact_names)
    if not set(_LEMO_LABEL_SITE) <= set(names):
        log.warning("motion contact labels %s are not LEMO's foot labels; checking without claimed contacts", names)
        return None
    order = {site: names.index(lab) for lab, site in _LEMO_LABEL_SITE.items()}
    cols = {s: np.asarray(motion.contacts[:, order[s]], dtype=bool) for s in _LEMO_LABEL_SITE.values()}
    cols.update({ball: cols[h] | cols[t] for ball, (h, t) in _BALL_OF.items()})
    return np.stack([cols[s] for s in HUMAN_CONTACT_SITES], axis=1)


def check_human_motion(
    motion: AmassMotion,
    scene_mesh: SceneMesh | None = None,
    *,
    body: BodyModel | None = None,
    world: HumanWorld | None = None,
    floor_z: float | None = 0.0,
    cfg: PipelineConfig = PipelineConfig(),
    name: str = "motion",
    tracking_result: TrackingResult | None = None,
) -> CheckResult:
    """Physics checks of a body motion in a scene (see the module docstring).

    Args:
        motion: fitted body motion (AMASS-style).
        scene_mesh: the scene's :class:`~lemo_phys.scene.mesh.SceneMesh` (or None: floor only).
        body: the body model (loaded from ``motion.body_model`` when None).
        world: a prebuilt :class:`HumanWorld` for this body shape (reused across motions).
        floor_z: floor plane height, metres (None: no plane).
        cfg: options.
        name: label of the result.
        tracking_result: with ``cfg.simulate``, a tracking of this motion in ``world`` already run
            (e.g. by :func:`lemo_phys.physics.refine_sim.refine_against_simulation`), judged
            instead of simulating again.
    """
    from lemo_phys.physics.qpos import motion_to_qpos

    validate_motion(motion)
    if body is None:
        from lemo_phys.body import load_body_model

        body = load_body_model(motion.body_model)
    warn_if_far(motion, scene_mesh, cfg.far_from_scene_m)
    if world is None:
        world = build_human_world(body, motion.betas, scene_mesh, floor_z=floor_z, cfg=cfg)
    qpos = motion_to_qpos(world.humanoid, motion, body)
    return check_motion(
        world.model,
        qpos,
        motion.fps,
        cfg.checks,
        contact_sites=HUMAN_CONTACT_SITES,
        claimed_contacts=claimed_contacts(motion),
        name=name,
        simulate=cfg.simulate,
        tracking_config=_tracking_config(world.floor_z) if cfg.simulate else None,
        tracking_result=tracking_result,
    )


def _tracking_config(floor_z: float) -> TrackingConfig:
    from lemo_phys.physics.simulate import TrackingConfig

    return TrackingConfig(floor_z=floor_z, progress=False)
