"""``lemo-phys fit``: the three LEMO stages on one PROX-layout recording.

Outputs in ``out``:

* ``stage1.npz``, ``stage2.npz``, ``stage3.npz``: AMASS-style motion (world frame, z-up,
  metres, axis-angle; see :mod:`lemo_phys.io.amass`) with ``joints (T, 22, 3)``,
  ``markers (T, 81, 3)``, ``contacts (T, 4)`` (LEMO's rule on the fitted markers) and extras
  ``frame_names``, ``stage``, ``fit_config`` (JSON), and for Stage 3 ``marker_occluded
  (T, 81)`` (occlusion seen in the recording) and ``infill_contacts (T, 4)``; Stages 2 and 3
  ``start_filled`` when frames of their starting motion faced away from their neighbours and
  started from them instead (:func:`lemo_phys.fit.flips.start_suspects`); Stage 1 also
  ``unrepaired_global_orient (T, 3)``, ``unrepaired_transl (T, 3)`` and
  ``unrepaired_body_pose (T, J, 3)``: the body model's parameters (axis-angle radians, metres)
  before the flip repair, which ``stage1_from`` starts from.
* ``fit.json``: timings per stage, the configuration and the final energy terms; Stage 1's flip
  repair report, and per temporal stage the frames it started from their neighbours
  (``start_filled``) and the frames of its result still facing away from their neighbours
  (``facing_suspects``, no ground truth needed).
* ``.windows/``: finished windows of each stage (a rerun resumes from them; a changed
  configuration invalidates them).

A stage whose output exists with the same configuration is not refitted.

``stage1_from`` starts from a saved Stage-1 result instead of fitting Stage 1 (the flip repair
and the later stages run as configured): how settings of the flip repair and of Stages 2-3 are
compared on a suite without refitting Stage 1 (``scripts/sweep_stage3.py --from-stage1``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from lemo_phys.body.model import BodyModel, BodyParams
from lemo_phys.errors import ConfigError, InputFileError
from lemo_phys.fit.observations import ObservationConfig, Observations, load_observations
from lemo_phys.fit.problem import FitProblem, Priors
from lemo_phys.fit.scene_field import SceneField, load_scene_field
from lemo_phys.fit.flips import FlipConfig, repair_flips, start_suspects
from lemo_phys.fit.stage1 import Stage1Config, fit_stage1
from lemo_phys.fit.stage3 import InfillProvider, Stage3InfillConfig
from lemo_phys.fit.temporal import SmoothTerm, TemporalConfig, WindowStore, fit_temporal
from lemo_phys.fit.windows import Window
from lemo_phys.io.amass import AmassMotion, read_amass, write_motion_npz
from lemo_phys.io.motion import body_motion
from lemo_phys.utils.atomic import json_default, write_json, write_npz
from lemo_phys.utils.hashing import hash_arrays

log = logging.getLogger(__name__)

#: E_D's weight in Stage 2 for OpenPose keypoints (TemporalConfig.openpose_depth_weight):
#: chosen on the tuning suite (docs/fit.md, issue 20 seventh round)
STAGE2_OPENPOSE_DEPTH_WEIGHT = 1e6

#: E_D's weight in Stage 3 for OpenPose keypoints, on the vertices away from the markers E_infill fills
#: (Stage3InfillConfig.depth_exclude_radius_m): chosen on the tuning suite (docs/fit.md, issue 20 eighth round)
STAGE3_OPENPOSE_DEPTH_WEIGHT = 1e6

#: bumped when the fitting code changes results, so older stage files are not resumed
FIT_ALGO_VERSION = 11


def _stage3_weights():
    from lemo_phys.fit.temporal import _stage2_weights

    # E_infill (Eq. 8): L1 (m) on occluded markers; foot speed above 0.1 m/s in predicted contact (m/s);
    # chosen on the benchmark (docs/fit.md). clearance (m^2): acts only with Stage3InfillConfig.clearance_m
    # set (off by default); the weight that goes with clearance_m 0.045 m on the tuning suite (docs/fit.md).
    return _stage2_weights().scaled(infill=2000.0, infill_contact=1500.0, clearance=1e6)


#: Stage 3's DCT high-frequency floor (Stage 2: :data:`lemo_phys.fit.temporal.HIGH_FREQUENCY_FLOOR`,
#: 2e5): Stage 3 starts from Stage 2's motion and keeps its high-frequency jitter unless the floor
#: is stiffer (docs/fit.md).
STAGE3_HIGH_FREQUENCY_FLOOR = 6e5


@dataclass(frozen=True)
class FitConfig:
    """Everything that decides a fit's result (hashed for resuming).

    Attributes:
        stages: which stages to run (a later stage needs the earlier ones).
        observations: what is read from the recording.
        stage1: Stage 1's settings.
        flips: the front/back flip repair between Stages 1 and 2, and which frames the temporal
            stages start from their neighbours (:mod:`lemo_phys.fit.flips`).
        stage2, stage3: the temporal fit of Stages 2 and 3 (windows, iterations, weights; the
            smoothness term and E_fric from ``smooth`` and ``friction``, see :meth:`temporal`).
        stage3_infill: Stage 3's occlusion test and infiller.
        smooth: Stage 2/3 smoothness term (``latent`` = LEMO; baselines ``l2_velocity``,
            ``l2_acceleration``, ``dct``).
        friction: Stage 2/3 friction term on/off.
        seed: torch seed.
    """

    stages: tuple[int, ...] = (1, 2, 3)
    observations: ObservationConfig = field(default_factory=ObservationConfig)
    stage1: Stage1Config = field(default_factory=Stage1Config)
    flips: FlipConfig = field(default_factory=FlipConfig)
    stage2: TemporalConfig = field(default_factory=lambda: TemporalConfig(openpose_depth_weight=STAGE2_OPENPOSE_DEPTH_WEIGHT))
    stage3: TemporalConfig = field(default_factory=lambda: TemporalConfig(iterations=30, init_sigma_frames=0.0, high_frequency_floor=STAGE3_HIGH_FREQUENCY_FLOOR, weights=_stage3_weights(),
                                                                                openpose_depth_weight=STAGE3_OPENPOSE_DEPTH_WEIGHT))
    stage3_infill: Stage3InfillConfig = field(default_factory=Stage3InfillConfig)
    smooth: SmoothTerm = "latent"
    friction: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        stages = tuple(sorted(set(self.stages)))
        if not stages or not set(stages) <= {1, 2, 3} or stages != tuple(range(1, stages[-1] + 1)):
            raise ConfigError(f"stages must be 1, 1,2 or 1,2,3, got {','.join(map(str, self.stages))}")
        object.__setattr__(self, "stages", stages)

    def temporal(self, stage: int) -> TemporalConfig:
        """The temporal fit settings of stage 2 or 3 as run (``smooth`` and ``friction`` applied)."""
        base = self.stage2 if stage == 2 else self.stage3
        return replace(base, smooth=self.smooth, friction=self.friction)

    def prior_files(self, stage: int) -> list[Path]:
        """The learned-prior files whose contents decide stage ``stage``'s result (and the
        earlier stages'): retrained weights under the same name must not resume old fits."""
        from lemo_phys.priors.infill import DEFAULT_WEIGHTS as INFILL
        from lemo_phys.priors.pose_prior import DEFAULT_POSE_PRIOR
        from lemo_phys.priors.smoothness import DEFAULT_WEIGHTS as SMOOTH
        from lemo_phys.priors.start_poses import DEFAULT_START_POSES

        files = [DEFAULT_POSE_PRIOR] + ([DEFAULT_START_POSES] if self.stage1.start_poses else [])
        if stage >= 2 and self.smooth == "latent":
            files.append(SMOOTH)
        if stage >= 3:
            files.append(Path(self.stage3_infill.infiller) if self.stage3_infill.infiller else INFILL)
        return files

    def key(self, stage: int, body: str, scene: str) -> str:
        parts = {"version": FIT_ALGO_VERSION, "body": body, "scene": scene, "obs": asdict(self.observations), "stage1": asdict(self.stage1), "flips": asdict(self.flips), "seed": self.seed}
        parts["priors"] = [_file_digest(p) for p in self.prior_files(stage)]
        if stage >= 2:
            parts["stage2"] = asdict(self.temporal(2))
        if stage >= 3:
            parts["stage3"] = asdict(self.temporal(3))
            parts["infill"] = asdict(self.stage3_infill)
        return hash_arrays([], json.dumps(parts, sort_keys=True, default=json_default))[:16]


@functools.lru_cache(maxsize=32)
def _digest_cached(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _file_digest(path: Path) -> str:
    """Content digest of a prior file ("missing" if absent: loading it then fails with its own message)."""
    try:
        st = Path(path).stat()
    except FileNotFoundError:
        return "missing"
    return _digest_cached(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def _stage_file(out: Path, stage: int) -> Path:
    return out / f"stage{stage}.npz"


def _params_from(arrays) -> BodyParams:
    return BodyParams(*(torch.as_tensor(np.asarray(arrays[k]), dtype=torch.float32) for k in ("global_orient", "transl", "body_pose", "betas")))


def _window_store(folder: Path, key: str) -> WindowStore:
    folder.mkdir(parents=True, exist_ok=True)

    def store(w: Window, params: BodyParams | None) -> BodyParams | None:
        path = folder / f"w{w.index:03d}_{w.start}_{w.stop}_{key}.npz"
        if params is not None:
            write_npz(path, params.numpy())
            return params
        if path.is_file():
            with np.load(path) as data:
                log.info("resuming: window %d (frames %d-%d) already fitted", w.index, w.start, w.stop - 1)
                return _params_from(data)
        return None

    return store


def _motion(model: BodyModel, params: BodyParams, obs: Observations, stage: int, cfg_json: str, extras: dict | None = None) -> AmassMotion:
    base = body_motion(model, params, obs.fps)
    ex = {
        "frame_names": np.array(obs.frame_names),
        "stage": np.array(stage),
        "fit_config": np.array(cfg_json),
        "recording": np.array(obs.name),
        **(extras or {}),
    }
    return replace(base, extras=ex, source=f"stage{stage}")


def load_stage_params(path: Path, model: BodyModel) -> BodyParams:
    """Body parameters of a written stage file."""
    from lemo_phys.io.motion import motion_params

    return motion_params(read_amass(path), model)


def _load_unrepaired_stage1(path: Path, model: BodyModel) -> BodyParams:
    """Stage 1's parameters before the flip repair, from a written ``stage1.npz`` (the repaired
    ones, with a warning, when the file predates the ``unrepaired_*`` arrays)."""
    params = load_stage_params(path, model)
    keys = ("global_orient", "transl", "body_pose")
    with np.load(path) as data:
        if not all(f"unrepaired_{k}" in data.files for k in keys):
            log.warning("%s: no unrepaired_* arrays (an older stage1.npz): the flip repair runs again on its repaired frames", path)
            return params
        raw = {k: torch.as_tensor(np.asarray(data[f"unrepaired_{k}"]), dtype=torch.float32) for k in keys}
    if raw["body_pose"].shape != params.body_pose.shape or raw["global_orient"].shape != params.global_orient.shape:
        raise InputFileError(f"{path}: unrepaired_* arrays of shapes {tuple(raw['global_orient'].shape)}/{tuple(raw['body_pose'].shape)}, "
                             f"expected {tuple(params.global_orient.shape)}/{tuple(params.body_pose.shape)} (stage1_from)")
    return BodyParams(raw["global_orient"], raw["transl"], raw["body_pose"], params.betas)


def observation_digest(obs: Observations) -> str:
    """Digest (16 hex digits) of everything a fit reads from its recording.

    The keypoints (and their source, when not OpenPose), the person point clouds, masks and depth images, the per-frame validity,
    the frame names, the calibration (both cameras' K, distortion and size, the colour-depth
    transform), ``cam2world`` and the frame rate. Part of every stage's resume key, so a
    recording that was synthesised again (or another recording of the same name) is fitted
    anew instead of "already done"; stated in ``fit.json`` as ``inputs.digest``.

    The images enter through :meth:`Observations.images_digest` (per-frame digests taken while
    loading, so streamed observations are hashed without holding their images; a frame read
    back later is checked against its digest); the value is the same for streamed and eagerly
    loaded observations.
    """
    cal = obs.calibration
    arrays = [obs.keypoints, obs.points, obs.points_valid, obs.valid, np.asarray(obs.T_world_camera),
              np.asarray(cal.color.K), np.asarray(cal.color.dist), np.asarray(cal.depth.K), np.asarray(cal.depth.dist),
              np.asarray(cal.T_color_depth)]  # fmt: skip
    sizes = (cal.color.width, cal.color.height, cal.depth.width, cal.depth.height)
    source = () if obs.keypoints_source == "openpose" else (obs.keypoints_source,)  # OpenPose recordings keep their digests
    return hash_arrays(arrays, tuple(obs.frame_names), float(obs.fps), sizes, obs.mask_downsample, obs.images_digest(), *source)


def _input_key(config_key: str, inputs: str) -> str:
    """A stage's resume key: its settings' key and the digest of the recording's inputs."""
    return hash_arrays([], config_key, inputs)


def _holding_out_lock(fit: Callable[..., dict]) -> Callable[..., dict]:
    """Run ``fit(rec, out, ...)`` holding an exclusive lock on ``out`` (``out/.lock``): a second
    fit into the same folder fails at once with :class:`InputError` instead of mixing two
    recordings' stages."""
    from lemo_phys.utils.locks import folder_lock

    @functools.wraps(fit)
    def locked(rec: str | Path, out: str | Path, *args: object, **kwargs: object) -> dict:
        with folder_lock(out, "fit"):
            return fit(rec, out, *args, **kwargs)

    return locked


@_holding_out_lock
def fit_recording(
    rec: str | Path,
    out: str | Path,
    scene: str | Path | None = None,
    *,
    config: FitConfig = FitConfig(),
    body_model: str = "anny",
    model: BodyModel | None = None,
    scene_field: SceneField | None = None,
    stage1_from: str | Path | None = None,
) -> dict:
    """Run the configured stages on ``rec`` and write the outputs (see module docstring),
    holding an exclusive lock on ``out`` while it runs.

    Args:
        rec: recording folder ``<root>/recordings/<name>``.
        out: output folder (created).
        scene: scene mesh (PLY/OBJ/...); None = ground plane z = 0 only (a warning is logged).
        config: fit settings.
        body_model: ``anny`` or ``smplx`` (ignored when ``model`` is given).
        model: an already constructed body model.
        scene_field: an already built SDF (else built from ``scene``, cached).
        stage1_from: a ``stage1.npz`` of this recording (another fit's, fitted with
            ``config.stage1``'s settings): Stage 1 starts from its parameters before the flip
            repair (its ``unrepaired_*`` arrays) instead of being fitted, and the flip repair runs
            as configured, so with the same settings the result is the fit from scratch's. A
            file without those arrays (written by an older version) is taken as repaired and
            repaired again (a warning is logged). Its content digest enters every stage's
            resume key, so these stages never pass for a fit of their own.

    Returns:
        The ``fit.json`` record.
    """
    torch.manual_seed(config.seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    obs = load_observations(rec, config.observations)  # first: a bad recording fails before the model loads
    inputs = observation_digest(obs)
    start = None
    if stage1_from is not None:
        start = Path(stage1_from)
        if not start.is_file():
            raise InputFileError(f"{start}: no such Stage-1 file (stage1_from)")
        inputs = hash_arrays([], inputs, "stage1_from", _file_digest(start))
    t_read = time.perf_counter() - t0
    if model is None:
        from lemo_phys.body import load_body_model

        model = load_body_model(body_model)
    field_ = scene_field if scene_field is not None else load_scene_field(scene)
    scene_id = str(Path(scene).resolve()) if scene is not None else "ground-plane"
    from lemo_phys.priors.pose_prior import PosePrior

    priors = Priors(pose=PosePrior.load())
    if priors.pose.body_model != model.name:
        from lemo_phys.errors import MissingModelFilesError

        raise MissingModelFilesError(
            f"the shipped pose prior was learned for the {priors.pose.body_model!r} body model, not {model.name!r}: "
            f"ingest mocap with --body-model {model.name} and train one with `lemo-phys train-priors --model pose`"
        )
    if config.stages[-1] >= 2 and config.smooth == "latent":
        from lemo_phys.priors.smoothness import SmoothnessPrior

        priors.smooth = SmoothnessPrior.load()
    problem = FitProblem(model, obs, field_, priors)
    record: dict = {"recording": obs.name, "frames": obs.num_frames, "fps": obs.fps, "body_model": model.name,
                    "scene": scene_id, "read_seconds": t_read, "stages": {},
                    "inputs": {"digest": inputs, "recording_dir": str(Path(obs.rec_dir).resolve()), "frames": obs.num_frames,
                               "first_frame": obs.frame_names[0], "last_frame": obs.frame_names[-1],
                               "T_world_camera": np.asarray(obs.T_world_camera).tolist()}}  # fmt: skip
    if start is not None:
        record["stage1_from"] = str(start.resolve())
    params: BodyParams | None = None
    for stage in config.stages:
        key = _input_key(config.key(stage, model.name, scene_id), inputs)
        path = _stage_file(out, stage)
        if path.is_file():
            with np.load(path) as data:
                same = "fit_key" in data.files and str(data["fit_key"]) == key
            if same:
                log.info("%s: stage %d already done (%s)", obs.name, stage, path)
                params = load_stage_params(path, model)
                record["stages"][str(stage)] = {"resumed": True}
                continue
        t1 = time.perf_counter()
        extras: dict[str, np.ndarray] = {"fit_key": np.array(key)}
        flips, filled = None, None
        if stage == 1:
            if start is not None:
                params = _load_unrepaired_stage1(start, model)
                if params.num_frames != obs.num_frames:
                    raise InputFileError(f"{start}: {params.num_frames} frames, the recording {obs.name} has {obs.num_frames} (stage1_from)")
            else:
                params = _fit_stage1_windows(problem, config, _window_store(out / ".windows" / "stage1", key))
            extras.update({f"unrepaired_{k}": v for k, v in params.numpy().items() if k != "betas"})
            params, flips = repair_flips(problem, params, config.stage1.schedule, config.flips)
        else:
            # frames of the starting motion still facing away from their neighbours start from them
            filled = start_suspects(problem, params, config.flips)
            if filled is not None:
                log.info("%s: stage %d starts frames %s from their neighbours (facing suspects)", obs.name, stage, filled.tolist())
                extras["start_filled"] = filled
        if stage == 2:
            params = fit_temporal(problem, params, config.temporal(2), "stage 2", store=_window_store(out / ".windows" / "stage2", key), exclude_frames=filled)
        elif stage == 3:
            provider = InfillProvider(problem, config.stage3_infill)
            params = fit_temporal(problem, params, config.temporal(3), "stage 3", infill=provider, store=_window_store(out / ".windows" / "stage3", key),
                                  exclude_frames=filled)  # fmt: skip
            extras["marker_occluded"] = provider.occluded_all
            extras["infill_contacts"] = provider.contacts_all
        seconds = time.perf_counter() - t1
        cfg_json = json.dumps(asdict(config), default=json_default, sort_keys=True)
        motion = _motion(model, params, obs, stage, cfg_json, extras)
        write_motion_npz(path, motion)
        final_weights = config.temporal(stage).resolved_weights() if stage > 1 else config.stage1.schedule[-1]
        terms = _final_terms(problem, params, final_weights, config.stage2.window)
        record["stages"][str(stage)] = {"seconds": seconds, "file": path.name, "final_terms": terms}
        if flips is not None:
            record["stages"][str(stage)]["flips"] = flips.to_json()
        if stage > 1:
            record["stages"][str(stage)]["start_filled"] = [] if filled is None else filled.tolist()
            left = start_suspects(problem, params, replace(config.flips, fill_temporal_start=True))
            record["stages"][str(stage)]["facing_suspects"] = [] if left is None else left.tolist()
        log.info("%s: stage %d done in %.1f s -> %s", obs.name, stage, seconds, path)
    record["total_seconds"] = time.perf_counter() - t0
    write_json(out / "fit.json", record)
    return record


def _final_terms(problem: FitProblem, params: BodyParams, weights, window: int) -> dict[str, float]:
    """Unweighted energy terms of the result and their total at the stage's own ``weights``,
    for ``fit.json``: the mean over consecutive chunks of ``window`` frames (bounded memory).
    The depth and contact terms are left out: they need per-window visibility state that only
    exists while a window is fitted; so are Stage 3's E_infill (its per-window targets) and
    the window-overlap anchor."""
    weights = weights.scaled(depth=0.0, contact=0.0)
    sums: dict[str, float] = {}
    chunks = range(0, params.num_frames, window)
    with torch.no_grad():
        for start in chunks:
            stop = min(params.num_frames, start + window)
            _, terms = problem.energy(params.slice(start, stop), weights, frames=slice(start, stop))
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
    return {k: v / len(chunks) for k, v in sums.items()}


def _fit_stage1_windows(problem: FitProblem, config: FitConfig, store: WindowStore) -> BodyParams:
    """Stage 1 over windows of ``stage2.window`` frames (bounded memory); the shape of the
    recording is the mean of the windows' shapes (LEMO freezes the mean of Stage 1)."""
    obs = problem.obs
    T = obs.num_frames
    size = config.stage2.window
    windows = [Window(k, s, min(T, s + size), 0) for k, s in enumerate(range(0, T, size))]
    parts: list[BodyParams] = []
    betas = None
    from tqdm import tqdm

    pose = None
    for w in tqdm(windows, desc=f"{obs.name} stage 1", unit="window", disable=None, leave=False):
        saved = store(w, None)
        if saved is None:
            sub = FitProblem(problem.model, obs.slice(w.start, w.stop), problem.scene, problem.priors)
            saved = fit_stage1(sub, config.stage1, betas=betas, pose_init=pose)
            store(w, saved)
        pose = saved.body_pose[-1]
        betas = saved.betas
        parts.append(saved)
    mean_betas = torch.stack([p.betas.reshape(-1) for p in parts]).mean(0, keepdim=True)
    return BodyParams(
        torch.cat([p.global_orient for p in parts]), torch.cat([p.transl for p in parts]),
        torch.cat([p.body_pose for p in parts]), mean_betas,
    )  # fmt: skip
