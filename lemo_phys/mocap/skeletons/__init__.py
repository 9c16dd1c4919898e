"""Skeleton-to-body joint mappings, stored as data files ``<id>.yaml`` in this folder.

Each mocap skeleton (CMU "mb2" BVH, ReActIdle, DeepMimic humanoid3d, ...) has one YAML
file that says how to read it (``units_to_metres``, ``up_axis``, nominal ``fps``), how to
recognise it (``signature``: joint names that must all be present) and which of its joints
correspond to the canonical body joints (:data:`CANONICAL_JOINTS`, the first 22 SMPL/SMPL-X
joints). Example::

    id: my_skeleton
    description: What it is and where it comes from.
    units_to_metres: 0.01          # BVH units -> metres
    up_axis: y                     # "y" or "z"
    fps: 30                        # nominal frame rate
    signature: [Hips, LeftUpLeg, RightUpLeg, Head]
    joints:
      pelvis: {source: Hips, weight: 0.5}    # loose match -> lower weight
      left_hip: LeftUpLeg                    # weight 1.0
      head: [HeadTop, Neck]                  # several sources -> their positions averaged

``units_to_metres`` and ``up_axis`` may be ``auto`` for families whose exports differ
(Mixamo: centimetres from Blender/FBX, sometimes metres; Y up or Z up): each file is then
measured (:func:`lemo_phys.mocap.bvh.detect_units_and_up`): the up axis is the one the leg
(``left_hip`` -> ``left_ankle`` sources) points down along in the rest pose, and the unit
is the one of metres, inches, centimetres and millimetres that makes that leg 0.5-1.2 m.

Optional keys: ``bvh_root_position`` (``channels`` (default) or ``offset_plus_channels``,
see :func:`lemo_phys.mocap.bvh.read_bvh`), ``bvh_reference_frame`` (``true`` when the first
frame of every file is a reference pose rather than motion; it is dropped, together with
all-zero blank frames right after it) and ``strip_namespace`` (``true``: a file's joint
names are matched after dropping any ``namespace:`` prefix, so ``mixamorig:Hips``,
``mixamorig1:Hips`` and ``Hips`` all match ``Hips``). A canonical joint the skeleton does
not really have is simply left out.

To support a new skeleton, add ``<id>.yaml`` here; :func:`known_mappings` and
:func:`lemo_phys.mocap.skeletons.detect_skeleton` pick it up (``docs/ingest.md``).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from lemo_phys.errors import ConfigError, InputFileError, UnknownSkeletonError

if TYPE_CHECKING:
    from lemo_phys.mocap.skeleton import SkeletonMotion

log = logging.getLogger(__name__)

MAPPINGS_DIR = Path(__file__).resolve().parent

from lemo_phys.body.model import CANONICAL_JOINTS  # noqa: E402  (the 22 SMPL/SMPL-X body joints)

BVH_ROOT_POSITION_MODES: tuple[str, ...] = ("channels", "offset_plus_channels")

_REQUIRED_KEYS = ("id", "description", "units_to_metres", "up_axis", "fps", "signature", "joints")
_OPTIONAL_KEYS = ("bvh_root_position", "bvh_reference_frame", "strip_namespace")
#: candidate units of ``units_to_metres: auto``: name -> metres per unit
AUTO_UNITS: dict[str, float] = {"metres": 1.0, "inches": 0.0254, "centimetres": 0.01, "millimetres": 0.001}


@dataclass(frozen=True)
class JointMapping:
    """One canonical body joint and the source joint(s) it is read from.

    ``sources`` has one name, or several whose positions are averaged. ``weight`` (> 0)
    says how well the source matches the canonical joint anatomically (1.0 = good).
    """

    canonical: str
    sources: tuple[str, ...]
    weight: float = 1.0


@dataclass(frozen=True)
class SkeletonMapping:
    """A parsed and validated skeleton mapping file (see the module docstring)."""

    id: str
    description: str
    #: metres per file unit; None = ``auto`` (measured per file)
    units_to_metres: float | None
    #: ``y``, ``z`` or ``auto`` (measured per file)
    up_axis: str
    fps: float
    signature: tuple[str, ...]
    joints: tuple[JointMapping, ...]
    bvh_root_position: str = "channels"
    bvh_reference_frame: bool = False
    strip_namespace: bool = False
    path: str = ""

    @property
    def canonical_names(self) -> tuple[str, ...]:
        """Canonical joint names this mapping provides, in :data:`CANONICAL_JOINTS` order."""
        return tuple(j.canonical for j in self.joints)

    @property
    def source_joints(self) -> tuple[str, ...]:
        """Every source joint name the mapping refers to (sorted, unique)."""
        return tuple(sorted({s for j in self.joints for s in j.sources}))

    def key(self, name: str) -> str:
        """The name ``name`` from a file is matched under (``namespace:`` dropped with ``strip_namespace``)."""
        return name.rsplit(":", 1)[-1] if self.strip_namespace else name

    def resolve(self, joint_names: Sequence[str]) -> dict[str, int]:
        """Mapping-side joint name -> index in ``joint_names`` (the first of equal keys)."""
        out: dict[str, int] = {}
        for i, name in enumerate(joint_names):
            out.setdefault(self.key(name), i)
        return out

    def matches(self, joint_names: Sequence[str]) -> bool:
        """True when every ``signature`` joint is among ``joint_names``."""
        present = self.resolve(joint_names)
        return all(name in present for name in self.signature)


def known_mappings() -> list[str]:
    """Ids of all mapping files shipped in ``lemo_phys/mocap/skeletons/`` (sorted)."""
    return sorted(p.stem for p in MAPPINGS_DIR.glob("*.yaml"))


def mapping_path(mapping_id: str) -> Path:
    """Path of the YAML file for ``mapping_id`` (it may not exist)."""
    return MAPPINGS_DIR / f"{mapping_id}.yaml"


def how_to_add_mapping() -> str:
    """A sentence telling the user how to support a new skeleton."""
    return (
        f"To support a new skeleton, add a mapping file '<id>.yaml' to {MAPPINGS_DIR} "
        "(copy one of the existing files: it lists units_to_metres, up_axis, fps, a "
        "'signature' of joint names that identify the skeleton, and 'joints' mapping "
        "canonical body joints to the skeleton's joint names; see docs/ingest.md)."
    )


def load_mapping(mapping_id: str) -> SkeletonMapping:
    """Load and validate the mapping ``lemo_phys/mocap/skeletons/<mapping_id>.yaml``.

    Raises :class:`UnknownSkeletonError` when no such file exists and
    :class:`InputError` (naming the file) when it is malformed.
    """
    path = mapping_path(mapping_id)
    if not path.is_file():
        raise UnknownSkeletonError(
            f"no skeleton mapping '{mapping_id}'; known mappings: "
            f"{', '.join(known_mappings()) or '(none)'}. {how_to_add_mapping()}"
        )
    return load_mapping_file(path)


@functools.lru_cache(maxsize=64)
def _load_mapping_cached(path_str: str, mtime_ns: int) -> SkeletonMapping:
    path = Path(path_str)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    return parse_mapping(raw, path)


def load_mapping_file(path: str | Path) -> SkeletonMapping:
    """Load and validate a mapping YAML file at any path (cached per file version)."""
    path = Path(path).resolve()
    try:
        mtime_ns = path.stat().st_mtime_ns
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read skeleton mapping: {exc}") from exc
    return _load_mapping_cached(str(path), mtime_ns)


def _positive_number(value: Any, key: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: '{key}' must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{path}: '{key}' must be a positive finite number, got {value!r}")
    return value


def _name_list(value: Any, key: str, path: Path) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: '{key}' must be a joint name or a non-empty list of joint names")
    for name in value:
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{path}: '{key}' has a non-string or empty joint name {name!r}")
    return tuple(value)


def _parse_joint(canonical: Any, spec: Any, path: Path) -> JointMapping:
    if canonical not in CANONICAL_JOINTS:
        raise ConfigError(
            f"{path}: unknown canonical joint {canonical!r} under 'joints'; "
            f"canonical names are: {', '.join(CANONICAL_JOINTS)}"
        )
    key = f"joints.{canonical}"
    if isinstance(spec, Mapping):
        unknown = set(spec) - {"source", "weight"}
        if unknown:
            raise ConfigError(f"{path}: '{key}' has unknown keys {sorted(unknown)}; allowed: source, weight")
        if "source" not in spec:
            raise ConfigError(f"{path}: '{key}' needs a 'source' joint name (or list of names)")
        sources = _name_list(spec["source"], f"{key}.source", path)
        weight = _positive_number(spec.get("weight", 1.0), f"{key}.weight", path)
    else:
        sources = _name_list(spec, key, path)
        weight = 1.0
    if len(set(sources)) != len(sources):
        raise ConfigError(f"{path}: '{key}' lists a source joint twice: {list(sources)}")
    return JointMapping(canonical=canonical, sources=sources, weight=weight)


def parse_mapping(raw: Any, path: str | Path) -> SkeletonMapping:
    """Validate the YAML content ``raw`` of mapping file ``path`` into a :class:`SkeletonMapping`."""
    path = Path(path)
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: a skeleton mapping must be a YAML mapping of keys, got {type(raw).__name__}")
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    if missing:
        raise ConfigError(f"{path}: missing required keys {missing}")
    unknown = sorted(set(raw) - set(_REQUIRED_KEYS) - set(_OPTIONAL_KEYS))
    if unknown:
        raise ConfigError(
            f"{path}: unknown keys {unknown}; allowed: {', '.join(_REQUIRED_KEYS + _OPTIONAL_KEYS)}"
        )
    mapping_id = raw["id"]
    if not isinstance(mapping_id, str) or mapping_id != path.stem:
        raise ConfigError(f"{path}: 'id' must equal the file name '{path.stem}', got {mapping_id!r}")
    if not isinstance(raw["description"], str):
        raise ConfigError(f"{path}: 'description' must be a string")
    up_axis = raw["up_axis"]
    if up_axis not in ("y", "z", "auto"):
        raise ConfigError(f"{path}: 'up_axis' must be \"y\", \"z\" or \"auto\", got {up_axis!r}")
    units = raw["units_to_metres"]
    units_to_metres = None if units == "auto" else _positive_number(units, "units_to_metres", path)
    strip_namespace = raw.get("strip_namespace", False)
    if not isinstance(strip_namespace, bool):
        raise ConfigError(f"{path}: 'strip_namespace' must be true or false, got {strip_namespace!r}")
    root_mode = raw.get("bvh_root_position", "channels")
    if root_mode not in BVH_ROOT_POSITION_MODES:
        raise ConfigError(
            f"{path}: 'bvh_root_position' must be one of {list(BVH_ROOT_POSITION_MODES)}, got {root_mode!r}"
        )
    reference_frame = raw.get("bvh_reference_frame", False)
    if not isinstance(reference_frame, bool):
        raise ConfigError(f"{path}: 'bvh_reference_frame' must be true or false, got {reference_frame!r}")
    signature = _name_list(raw["signature"], "signature", path)
    joints_raw = raw["joints"]
    if not isinstance(joints_raw, Mapping) or not joints_raw:
        raise ConfigError(f"{path}: 'joints' must be a non-empty mapping canonical name -> source joint(s)")
    parsed = {c: _parse_joint(c, spec, path) for c, spec in joints_raw.items()}
    joints = tuple(parsed[c] for c in CANONICAL_JOINTS if c in parsed)
    mapping = SkeletonMapping(
        id=mapping_id,
        description=raw["description"].strip(),
        units_to_metres=units_to_metres,
        up_axis=up_axis,
        fps=_positive_number(raw["fps"], "fps", path),
        signature=signature,
        joints=joints,
        bvh_root_position=root_mode,
        bvh_reference_frame=reference_frame,
        strip_namespace=strip_namespace,
        path=str(path),
    )
    if (mapping.units_to_metres is None or mapping.up_axis == "auto") and not {"left_hip", "left_ankle"} <= set(mapping.canonical_names):
        raise ConfigError(f"{path}: 'auto' units or up axis measure the left leg: 'joints' needs left_hip and left_ankle")
    return mapping


def mapped_positions(
    motion: SkeletonMotion, mapping: SkeletonMapping
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Canonical joint positions of ``motion`` according to ``mapping``.

    Returns ``(names, positions, weights)``: the K canonical names the mapping provides
    (in :data:`CANONICAL_JOINTS` order), their positions ``(T, K, 3)`` metres world z-up
    (the mean of the source joints where several are listed) and weights ``(K,)``.
    Raises :class:`InputError` naming the mapping file when ``motion`` lacks a source joint.
    """
    index = mapping.resolve(motion.joint_names)
    missing = [s for s in mapping.source_joints if s not in index]
    if missing:
        raise InputFileError(
            f"{mapping.path}: source joints {missing} are not in {motion.source} "
            f"(skeleton '{motion.skeleton}', joints: {', '.join(motion.joint_names)})"
        )
    if motion.skeleton != mapping.id:
        log.debug("applying mapping '%s' to a motion of skeleton '%s'", mapping.id, motion.skeleton)
    n_frames = motion.positions.shape[0]
    p_canonical_in_world = np.empty((n_frames, len(mapping.joints), 3), dtype=np.float64)
    for k, joint in enumerate(mapping.joints):
        idx = [index[s] for s in joint.sources]
        p_canonical_in_world[:, k] = motion.positions[:, idx].mean(axis=1)
    weights = np.array([j.weight for j in mapping.joints], dtype=np.float64)
    return mapping.canonical_names, p_canonical_in_world, weights


__all__ = [
    "CANONICAL_JOINTS",
    "AUTO_UNITS",
    "JointMapping",
    "SkeletonMapping",
    "known_mappings",
    "load_mapping",
    "load_mapping_file",
    "mapped_positions",
    "parse_mapping",
    "how_to_add_mapping",
]


def detect_skeleton(joint_names: Sequence[str]) -> str:
    """Id of the skeleton mapping whose ``signature`` joints are all in ``joint_names``.

    When several mappings match, the one with the longest signature wins (a tie is an
    :class:`InputError`). Raises :class:`UnknownSkeletonError` when none matches, listing
    the known mappings and how to add one.
    """
    names = list(joint_names)
    candidates = [load_mapping(mid) for mid in known_mappings()]
    matches = sorted((m for m in candidates if m.matches(names)), key=lambda m: -len(m.signature))
    if not matches:
        preview = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise UnknownSkeletonError(
            f"unknown skeleton with joints [{preview}]; known mappings: "
            f"{', '.join(m.id for m in candidates) or '(none)'}. {how_to_add_mapping()}"
        )
    if len(matches) > 1 and len(matches[0].signature) == len(matches[1].signature):
        raise ConfigError(
            f"skeleton is ambiguous: mappings '{matches[0].id}' and '{matches[1].id}' both match; "
            "make one of their 'signature' lists more specific"
        )
    return matches[0].id
