"""Retargeting targets: robot MJCF files plus the human-to-robot mapping read from YAML.

A robot is described by one YAML file (shipped ones live in ``lemo_phys/data/robots``)::

    name: g1
    description: Unitree G1 29-DoF ...
    mjcf: unitree_g1/g1_mocap_29dof.xml      # relative to the robot folder (see below)
    # or   mjcf: {package: dm_control, file: suite/humanoid_CMU.xml}
    get_it: where to download the MJCF when it is missing
    root_body: pelvis
    velocity_limit: 20.0                     # rad/s for every hinge joint (optional)
    frames:                                  # robot point <- canonical human joint
      pelvis: {body: pelvis, human: pelvis, weight: 10.0, orientation: 5.0}
      left_knee: {body: left_knee_link, human: left_knee, weight: 2.0, offset: [0, 0, 0]}
      ...
    feet:                                    # used for contact handling
      left: {body: left_ankle_roll_link, toe: left_toe, ankle: left_ankle, contacts: [LHEE, LTOE]}
      right: {...}
    scale: {left_knee: 0.8}                  # optional per-segment overrides (else automatic)

``frames`` keys name the retarget points; ``human`` is one of the 22 canonical joints
(:data:`lemo_phys.body.model.CANONICAL_JOINTS`); ``offset`` is a point in the robot body's
frame (metres). Each frame becomes a MuJoCo site ``retarget/<key>`` added to the model.

The MJCF of a third-party robot is looked up, in order, in ``--robot-path DIR`` (the
folder holding the robot folders, or the file itself), ``$LEMO_PHYS_ROBOTS``, and
``lemo_phys.paths.shared_dir()/robots``. The repository never holds those files.
Quaternions anywhere in this package are WXYZ unless a name says ``xyzw``.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import yaml

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputFileError, MissingModelFilesError, OptionError
from lemo_phys.paths import PACKAGE_DATA_DIR, shared_dir

log = logging.getLogger(__name__)

ROBOTS_DATA_DIR = PACKAGE_DATA_DIR / "robots"
SITE_PREFIX = "retarget/"
CONTACT_NAMES = ("LHEE", "RHEE", "LTOE", "RTOE")


@dataclass(frozen=True)
class FrameMap:
    """One retarget point: a point ``offset`` (metres, body frame) on robot body ``body``
    that follows canonical human joint ``human`` with position weight ``weight`` and
    (when > 0) orientation weight ``orientation``."""

    key: str
    body: str
    human: str
    weight: float = 1.0
    orientation: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def site(self) -> str:
        """Name of the MuJoCo site added for this point."""
        return SITE_PREFIX + self.key


@dataclass(frozen=True)
class FootMap:
    """A foot: robot ``body`` (its sole is found from the body's collision geoms), the
    retarget keys of its ankle and toe points and the motion contact labels
    (e.g. ``LHEE``, ``LTOE``) that mean "this foot is on the ground"."""

    side: str
    body: str
    ankle: str
    toe: str
    contacts: tuple[str, ...]


@dataclass(frozen=True)
class RobotConfig:
    """A parsed robot YAML (see module doc). ``mjcf_path`` is resolved and exists."""

    name: str
    description: str
    mjcf_path: Path
    root_body: str
    frames: tuple[FrameMap, ...]
    feet: tuple[FootMap, ...]
    scale: dict[str, float] = field(default_factory=dict)
    velocity_limit: float = 20.0
    posture_weight: float = 0.05
    source: Path | None = None

    def frame(self, key: str) -> FrameMap:
        """The :class:`FrameMap` named ``key``."""
        for f in self.frames:
            if f.key == key:
                return f
        raise KeyError(key)


def shipped_robots() -> tuple[str, ...]:
    """Names of the robot YAML files shipped in ``lemo_phys/data/robots``."""
    return tuple(sorted(p.stem for p in ROBOTS_DATA_DIR.glob("*.yaml")))


def robot_search_dirs(robot_path: str | os.PathLike[str] | None = None) -> list[Path]:
    """Folders searched for third-party robot files, in order (see module doc)."""
    dirs: list[Path] = []
    if robot_path:
        dirs.append(Path(robot_path).expanduser())
    env = os.environ.get("LEMO_PHYS_ROBOTS")
    if env:
        dirs.append(Path(env).expanduser())
    shared = shared_dir()
    if shared is not None:
        dirs.append(shared / "robots")
    return dirs


def _resolve_mjcf(spec: Any, yaml_path: Path, get_it: str, robot_path: str | os.PathLike[str] | None) -> Path:
    where = str(yaml_path)
    if isinstance(spec, dict):
        if set(spec) - {"package", "file"} or "package" not in spec or "file" not in spec:
            raise ConfigError(f"{where}: 'mjcf' as a mapping needs exactly the keys 'package' and 'file', got {sorted(spec)}")
        found = importlib.util.find_spec(str(spec["package"]))
        if found is None or not found.submodule_search_locations:
            raise MissingModelFilesError(f"{where}: Python package {spec['package']!r} holding the robot MJCF is not installed; {get_it}")
        path = Path(list(found.submodule_search_locations)[0]) / str(spec["file"])
        if not path.is_file():
            raise MissingModelFilesError(f"{where}: {path} is missing from package {spec['package']!r}; {get_it}")
        return path
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"{where}: 'mjcf' must be a path string or {{package, file}}, got {spec!r}")
    rel = Path(spec).expanduser()
    if rel.is_absolute():
        if rel.is_file():
            return rel
        raise MissingModelFilesError(f"{where}: robot MJCF {rel} does not exist; {get_it}")
    candidates = [yaml_path.parent / rel]
    for d in robot_search_dirs(robot_path):
        if d.is_file() and d.name == rel.name:
            candidates.append(d)
        candidates += [d / rel, d / rel.name]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    searched = ", ".join(str(c) for c in candidates)
    raise MissingModelFilesError(
        f"robot MJCF '{spec}' for '{yaml_path.stem}' not found (looked in: {searched}). {get_it} "
        "Then pass --robot-path DIR (the folder holding it) or set LEMO_PHYS_ROBOTS."
    )


def _number(value: Any, what: str, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ConfigError(f"{where}: {what} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{where}: {what} must be > 0, got {value!r}")
    return float(value)


def load_robot_config(robot: str | os.PathLike[str], robot_path: str | os.PathLike[str] | None = None) -> RobotConfig:
    """Read a robot mapping: a shipped name (``g1``, ``t1``, ``cmu_humanoid``) or a YAML path.

    Raises :class:`InputError` for a malformed YAML and :class:`MissingModelFilesError`
    (saying where to get the files) when the robot's MJCF cannot be found.
    """
    text = str(robot)
    path = Path(text).expanduser()
    if not (text.endswith((".yaml", ".yml")) or path.is_file()):
        path = ROBOTS_DATA_DIR / f"{text}.yaml"
        if not path.is_file():
            raise OptionError(f"unknown robot {text!r}: use one of {', '.join(shipped_robots())} or a path to a robot YAML file")
    if not path.is_file():
        raise InputFileError(f"robot YAML {path} does not exist")
    where = str(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level, got {type(raw).__name__}")
    known = {"name", "description", "mjcf", "get_it", "root_body", "frames", "feet", "scale", "velocity_limit", "posture_weight"}
    unknown = set(raw) - known
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(known)}")
    for key in ("mjcf", "root_body", "frames", "feet"):
        if key not in raw:
            raise ConfigError(f"{where}: missing required key '{key}'")
    get_it = str(raw.get("get_it", "Get the robot's MJCF and meshes from its maker."))
    frames_raw = raw["frames"]
    if not isinstance(frames_raw, dict) or not frames_raw:
        raise ConfigError(f"{where}: 'frames' must be a non-empty mapping of key -> {{body, human, ...}}")
    frames = []
    for key, f in frames_raw.items():
        fw = f"{where}: frames.{key}"
        if not isinstance(f, dict) or "body" not in f or "human" not in f:
            raise ConfigError(f"{fw} must be a mapping with at least 'body' and 'human'")
        bad = set(f) - {"body", "human", "weight", "orientation", "offset"}
        if bad:
            raise ConfigError(f"{fw}: unknown keys {sorted(bad)}")
        if f["human"] not in CANONICAL_JOINTS:
            raise ConfigError(f"{fw}: human joint {f['human']!r} is not a canonical joint ({', '.join(CANONICAL_JOINTS)})")
        offset = f.get("offset", [0.0, 0.0, 0.0])
        if not isinstance(offset, (list, tuple)) or len(offset) != 3:
            raise ConfigError(f"{fw}: offset must be a list of 3 numbers (metres, body frame)")
        frames.append(
            FrameMap(
                key=str(key),
                body=str(f["body"]),
                human=str(f["human"]),
                weight=_number(f.get("weight", 1.0), "weight", fw, positive=True),
                orientation=_number(f.get("orientation", 0.0), "orientation", fw),
                offset=tuple(_number(o, "offset", fw) for o in offset),  # type: ignore[arg-type]
            )
        )
    keys = {f.key for f in frames}
    if raw["root_body"] not in {f.body for f in frames}:
        raise ConfigError(f"{where}: root_body {raw['root_body']!r} must also appear as a body in 'frames'")
    feet_raw = raw["feet"]
    if not isinstance(feet_raw, dict) or set(feet_raw) != {"left", "right"}:
        raise ConfigError(f"{where}: 'feet' must have exactly the keys 'left' and 'right'")
    feet = []
    for side, ft in feet_raw.items():
        fw = f"{where}: feet.{side}"
        if not isinstance(ft, dict) or set(ft) != {"body", "ankle", "toe", "contacts"}:
            raise ConfigError(f"{fw} must have exactly the keys body, ankle, toe, contacts")
        for k in ("ankle", "toe"):
            if ft[k] not in keys:
                raise ConfigError(f"{fw}: {k} {ft[k]!r} is not a key of 'frames'")
        contacts = tuple(str(c) for c in ft["contacts"])
        if not contacts or set(contacts) - set(CONTACT_NAMES):
            raise ConfigError(f"{fw}: contacts must be a non-empty subset of {CONTACT_NAMES}")
        feet.append(FootMap(side=side, body=str(ft["body"]), ankle=str(ft["ankle"]), toe=str(ft["toe"]), contacts=contacts))
    scale_raw = raw.get("scale") or {}
    if not isinstance(scale_raw, dict):
        raise ConfigError(f"{where}: 'scale' must be a mapping of frame key -> ratio")
    scale = {}
    for k, v in scale_raw.items():
        if k not in keys:
            raise ConfigError(f"{where}: scale.{k} is not a key of 'frames'")
        scale[str(k)] = _number(v, f"scale.{k}", where, positive=True)
    mjcf_path = _resolve_mjcf(raw["mjcf"], path, get_it, robot_path)
    cfg = RobotConfig(
        name=str(raw.get("name", path.stem)),
        description=str(raw.get("description", "")),
        mjcf_path=mjcf_path,
        root_body=str(raw["root_body"]),
        frames=tuple(frames),
        feet=tuple(sorted(feet, key=lambda f: f.side)),
        scale=scale,
        velocity_limit=_number(raw.get("velocity_limit", 20.0), "velocity_limit", where, positive=True),
        posture_weight=_number(raw.get("posture_weight", 0.05), "posture_weight", where, positive=True),
        source=path,
    )
    return cfg


@dataclass
class Robot:
    """A loaded robot: its (unmodified-tree) spec with retarget sites, compiled model and config.

    ``spec`` has the robot's own world-attached geoms (floors) removed and one site
    ``retarget/<key>`` per retarget point. Root quaternion in ``qpos[3:7]`` is WXYZ.
    """

    config: RobotConfig
    spec: mujoco.MjSpec
    model: mujoco.MjModel

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the 1-DoF joints after the free root, in qpos order."""
        return tuple(self.model.joint(j).name for j in range(self.model.njnt) if int(self.model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE))

    @property
    def body_names(self) -> tuple[str, ...]:
        """Names of all bodies except the world, in model order."""
        return tuple(self.model.body(b).name for b in range(1, self.model.nbody))


def robot_spec(config: RobotConfig) -> mujoco.MjSpec:
    """Parse ``config.mjcf_path`` into an MjSpec, strip geoms/bodies that are not part of the
    robot (floors attached to the world), check every mapped body exists and add the
    retarget sites. Mesh paths are made absolute so the spec can be written anywhere."""
    where = str(config.mjcf_path)
    try:
        spec = mujoco.MjSpec.from_file(str(config.mjcf_path))
    except Exception as exc:  # mujoco raises ValueError with the parser message
        raise InputFileError(f"{where}: MuJoCo cannot parse the robot MJCF ({exc})") from None
    mesh_root = config.mjcf_path.parent
    spec.meshdir = str((mesh_root / spec.meshdir).resolve()) if spec.meshdir else str(mesh_root.resolve())
    spec.texturedir = str((mesh_root / spec.texturedir).resolve()) if spec.texturedir else str(mesh_root.resolve())
    for geom in list(spec.worldbody.geoms):
        spec.delete(geom)
    for cam in list(spec.worldbody.cameras):
        spec.delete(cam)
    for key in list(spec.keys):
        spec.delete(key)
    bodies = {b.name: b for b in spec.bodies}
    for f in config.frames:
        if f.body not in bodies:
            raise ConfigError(f"{config.source}: frames.{f.key}: body {f.body!r} is not in {where} (bodies: {', '.join(sorted(n for n in bodies if n))})")
        site = bodies[f.body].add_site()
        site.name = f.site
        site.pos = list(f.offset)
        site.size = [0.01, 0.01, 0.01]
        site.group = 5
    for ft in config.feet:
        if ft.body not in bodies:
            raise ConfigError(f"{config.source}: feet.{ft.side}: body {ft.body!r} is not in {where}")
    return spec


def load_robot(robot: str | os.PathLike[str], robot_path: str | os.PathLike[str] | None = None) -> Robot:
    """Load a robot by shipped name or YAML path (see :func:`load_robot_config`)."""
    config = load_robot_config(robot, robot_path)
    spec = robot_spec(config)
    try:
        model = spec.compile()
    except Exception as exc:
        raise InputFileError(f"{config.mjcf_path}: MuJoCo cannot compile the robot ({exc})") from None
    if model.njnt == 0 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise InputFileError(f"{config.mjcf_path}: the robot's first joint must be a free joint (floating base)")
    bad = [model.joint(j).name for j in range(1, model.njnt) if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]
    if bad:
        raise InputFileError(f"{config.mjcf_path}: only hinge/slide joints after the root are supported, got {bad}")
    log.info("robot %s: %d joints, %d bodies from %s", config.name, model.njnt - 1, model.nbody - 1, config.mjcf_path)
    return Robot(config=config, spec=spec, model=model)
