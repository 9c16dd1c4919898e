"""The end-to-end demo on embedded data (no ../shared, no network).

Current scope: the embedded demo clip (canonical joint trajectories derived from a CMU
walking clip, ``lemo_phys/data/demo/demo_walk_joints.npz``) is *ingested*: the default
body model is fitted to it exactly as ``lemo-phys ingest`` does for mocap, written as an
AMASS-style npz, and rendered offscreen with LEMO's markers and contact vertices. The
fitted walk is then placed in the embedded demo room (``lemo_phys/data/scenes``) and a
synthetic PROX-layout RGB-D recording is rendered from it into the cache
(``<cache>/demo/``, made once and reused), with a contact sheet in the output folder.

The recording is fitted twice: from its own keypoints, masks and cam2world (``fit/``), and
from what ``lemo-phys prepare`` makes of its colour and depth frames alone (a copy without
keypoints, masks and cam2world: BlazePose keypoints, depth + segmentation masks, camera-to-scan
registration; ``prepared/`` and ``fit_prepared/``), with the same fit settings. The overlay
shows both, and the MPJPE of both is logged and written to ``summary.json``.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from lemo_phys.app.runs import run_physics, run_retarget
from lemo_phys.body import load_body_model
from lemo_phys.body.markers import FOOT_CONTACT_MARKERS
from lemo_phys.errors import LemoError, MissingDependencyError, MissingModelFilesError
from lemo_phys.fit.evaluate import EvalConfig, RecordingTruth, evaluate_fit, evaluate_motion, markdown_table, write_metrics
from lemo_phys.fit.pipeline import FitConfig, fit_recording
from lemo_phys.fit.scene_field import load_scene_field
from lemo_phys.io.amass import write_motion_npz
from lemo_phys.io.motion import body_motion
from lemo_phys.mocap.grounding import ground_params
from lemo_phys.mocap.skeleton_fit import fit_body_to_joints
from lemo_phys.paths import PACKAGE_DATA_DIR, cache_dir
from lemo_phys.report.body_figure import render_body_markers_png
from lemo_phys.report.overlay import overlay_sheet_png
from lemo_phys.retarget.robots import load_robot
from lemo_phys.scene import DEMO_SCENE_PLY, load_demo_scene
from lemo_phys.synth.contact_sheet import contact_sheet_png
from lemo_phys.synth.recording import synthesize_recording
from lemo_phys.utils import atomic
from lemo_phys.utils.hashing import hash_arrays

log = logging.getLogger(__name__)

DEMO_CLIP = PACKAGE_DATA_DIR / "demo" / "demo_walk_joints.npz"


def load_demo_joints() -> tuple[np.ndarray, tuple[str, ...], np.ndarray, float]:
    """``(joints (T, K, 3) metres z-up, names, weights (K,), fps)`` of the embedded clip."""
    if not DEMO_CLIP.is_file():
        raise MissingModelFilesError(f"the embedded demo clip {DEMO_CLIP} is missing; reinstall lemo-phys")
    with np.load(DEMO_CLIP) as data:
        return data["joints"].astype(np.float64), tuple(str(n) for n in data["joint_names"]), data["weights"], float(data["fps"])


DEMO_RECORDING = "SynDemo00_00001_01"


def demo_recording(motion) -> tuple[Path, str]:
    """The demo's synthetic recording of ``motion`` in the demo room, made once in the cache.

    Returns ``(PROX root, recording name)``. The cache folder is keyed by the motion's
    content (a changed demo clip or grounding makes a new recording) and a ``gt.npz`` marks
    a finished recording (files are written atomically, the ground truth last), so an
    interrupted run is simply redone.
    """
    # float32: the same key for the motion in memory and as read back from demo_walk.npz
    key = hash_arrays([np.asarray(a, dtype=np.float32) for a in (motion.trans, motion.root_orient, motion.poses, motion.betas)],
                      float(motion.fps), length=12)  # fmt: skip
    root = cache_dir("demo", f"prox-{key}")
    rec_dir = root / "recordings" / DEMO_RECORDING
    if (rec_dir / "gt.npz").is_file():
        log.info("reusing the demo recording %s", rec_dir)
        return root, DEMO_RECORDING
    log.info("synthesising the demo recording into %s", rec_dir)
    synthesize_recording(motion, load_demo_scene(), root, DEMO_RECORDING, seed=0, overwrite=True)
    return root, DEMO_RECORDING


DEMO_FIT = FitConfig(stages=(1, 2, 3))
"""The fit settings of both demo fits (the recording's own inputs and the prepared ones)."""


def _demo_fit(model, rec_dir: Path, out: Path, outputs: dict, sdf) -> dict:
    """LEMO's three stages on the demo recording and the metrics table."""
    fit_dir = out / "fit"
    record = fit_recording(rec_dir, fit_dir, DEMO_SCENE_PLY, config=DEMO_FIT, model=model, scene_field=sdf)
    for k in (1, 2, 3):
        outputs[f"fit stage {k} (AMASS-style npz)"] = fit_dir / f"stage{k}.npz"
    metrics = evaluate_fit(fit_dir, rec_dir, sdf, model)
    outputs["fit metrics (JSON)"] = write_metrics(metrics, fit_dir / "metrics.json")
    table = markdown_table(metrics)
    outputs["fit metrics table (markdown)"] = atomic.write_text(fit_dir / "metrics.md", table + "\n")
    log.info("fit metrics:\n%s", table)
    return {"seconds": {k: v.get("seconds") for k, v in record["stages"].items()}, "metrics": metrics["stages"]}


def _stripped_capture(rec_root: Path, rec_name: str, dest: Path) -> Path:
    """A PROX root at ``dest`` holding only the recording's Color and Depth frames and the
    calibration: no keypoints, masks or cam2world (what a raw Kinect capture has)."""
    from lemo_phys.io.prox import COLOR_DIR, DEPTH_DIR

    rec = dest / "recordings" / rec_name
    rec.mkdir(parents=True)
    for sub in (COLOR_DIR, DEPTH_DIR):
        src = rec_root / "recordings" / rec_name / sub
        try:
            os.symlink(src, rec / sub, target_is_directory=True)
        except OSError:  # no symlinks here: copy
            shutil.copytree(src, rec / sub)
    shutil.copytree(rec_root / "calibration", dest / "calibration")
    return dest


def _demo_prepared_fit(model, rec_root: Path, rec_name: str, out: Path, outputs: dict, sdf) -> dict | None:
    """``prepare`` on a stripped copy of the demo recording, then the same three-stage fit.

    Returns the prepare/registration summary and the prepared fit's metrics against the
    recording's ground truth, or None (with a warning) when MediaPipe is not installed.
    """
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.gt import load_gt
    from lemo_phys.prepare.pipeline import PrepareConfig, prepare_recording
    from lemo_phys.prepare.registration import RegistrationError, pose_error

    rec_dir = rec_root / "recordings" / rec_name
    prepared_root, fit_dir = out / "prepared", out / "fit_prepared"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raw-", dir=out) as tmp:
        raw = _stripped_capture(rec_root, rec_name, Path(tmp) / "capture")
        try:
            prepared = prepare_recording(raw, DEMO_SCENE_PLY, prepared_root, rec_name, config=PrepareConfig(overwrite=True), progress=False)
        except (MissingDependencyError, RegistrationError) as exc:
            log.warning("the fit from prepared inputs is skipped: %s", exc)
            return None
    prepare_s = time.perf_counter() - t0
    outputs["prepared recording (PROX layout)"] = prepared.rec_dir
    record = fit_recording(prepared.rec_dir, fit_dir, DEMO_SCENE_PLY, config=DEMO_FIT, model=model, scene_field=sdf)
    for k in (1, 2, 3):
        outputs[f"prepared fit stage {k} (npz)"] = fit_dir / f"stage{k}.npz"
    # scored against the demo recording's ground truth (the prepared camera is the registered one,
    # so the fit is compared in the scan's world frame, registration error included)
    gt = load_gt(rec_dir)
    truth = RecordingTruth(frame_names=tuple(str(n) for n in gt["frame_names"]), gt=gt,
                           T_world_camera=np.asarray(gt["T_world_camera"], dtype=np.float64), fps=float(gt["mocap_frame_rate"]))
    gt_motion = read_amass(rec_dir / "gt.npz")
    stages = {f"stage{k}": evaluate_motion(read_amass(fit_dir / f"stage{k}.npz"), model, truth, sdf, None, EvalConfig(), gt_motion)
              for k in (1, 2, 3)}
    metrics = {"fit_dir": str(fit_dir), "recording": str(prepared.rec_dir), "ground_truth": str(rec_dir), "body_model": model.name, "stages": stages}
    outputs["prepared fit metrics (JSON)"] = write_metrics(metrics, fit_dir / "metrics.json")
    reg = prepared.registration
    t_m, r_deg = pose_error(np.asarray(reg.T_world_camera), np.asarray(gt["T_world_camera"], dtype=np.float64))
    return {
        "prepare_seconds": prepare_s,
        "prepare_frames_per_s": prepared.frames_per_s(),
        "person_detected_frames": prepared.n_detected,
        "frames": prepared.n_frames,
        "registration": {**reg.to_json(), "error_m": t_m, "error_deg": r_deg},
        "fit_seconds": {k: v.get("seconds") for k, v in record["stages"].items()},
        "metrics": stages,
    }


def _log_mpjpe(own: dict, prepared: dict | None) -> None:
    """The MPJPE of both fits per stage (the demo's headline comparison)."""
    if prepared is None:
        return
    lines = ["| stage | MPJPE mm, own keypoints/masks/cam2world | MPJPE mm, from `prepare` | ratio |", "|---|---|---|---|"]
    for k in (1, 2, 3):
        a = own["metrics"].get(f"stage{k}", {}).get("MPJPE_m", float("nan"))
        b = prepared["metrics"][f"stage{k}"].get("MPJPE_m", float("nan"))
        lines.append(f"| stage {k} | {1000 * a:.1f} | {1000 * b:.1f} | {b / a:.2f} |")
    reg = prepared["registration"]
    log.info("fit from prepared inputs (BlazePose keypoints in %d/%d frames, depth + segmentation masks, camera registered to the scan "
             "%.1f cm / %.2f deg from the true one):\n%s", prepared["person_detected_frames"], prepared["frames"],
             100 * reg["error_m"], reg["error_deg"], "\n".join(lines))


DEMO_TRACKING_CONTROLLERS = {"ground_truth": "mpc", "stage3": "mpc"}
"""The tracking controller of the demo's simulated bodies: the sampling-based MPC for the
ground truth and Stage 3 (on the demo walk it tracks the ground truth to the end with a
median residual of ~0.001 m g, where the feed-forward controller needs ~0.7 m g; ~15 s per
motion), the feed-forward controller (the default, ~1 s) for the other motions."""


def _demo_physics(rec_dir: Path, out: Path, outputs: dict) -> dict:
    """MuJoCo checks of the three stages and the ground truth side by side, Stage 3 refined;
    every motion tracked in simulation (:data:`DEMO_TRACKING_CONTROLLERS`), the simulated
    bodies drawn in the report and written as ``simulated_<label>.npz``."""
    fit_dir = out / "fit"
    res = run_physics([fit_dir / f"stage{k}.npz" for k in (1, 2, 3)], DEMO_SCENE_PLY, out / "physics", refine=True, recording=rec_dir,
                      tracking_controllers=DEMO_TRACKING_CONTROLLERS)  # fmt: skip
    outputs["physics report (HTML)"] = out / "physics" / "report.html"
    outputs["physics report (JSON)"] = out / "physics" / "report.json"
    if (out / "physics" / "refined.npz").is_file():
        outputs["physically refined motion (npz)"] = out / "physics" / "refined.npz"
    for label, path in res.get("simulated", {}).items():
        outputs[f"simulated body of {label} (npz)"] = path
    return {"passed": res["passed"], "refinement": (res.get("refinement") or {}).get("before_after"), "tracking": res.get("tracking")}


def demo_robot() -> str:
    """Unitree G1 when its files are available (``../shared/robots``), else the dm_control CMU humanoid."""
    try:
        load_robot("g1")
    except LemoError as exc:
        log.info("retargeting the demo to the CMU humanoid (%s)", exc)
        return "cmu_humanoid"
    return "g1"


def _demo_retarget(out: Path, outputs: dict) -> dict:
    """Retarget the Stage-3 motion, captured in the demo room, to a robot in that room."""
    robot = demo_robot()
    rdir = out / "retarget"
    checks = run_retarget(out / "fit" / "stage3.npz", robot, rdir, scene=DEMO_SCENE_PLY)
    for label, name in (("robot motion (npz, root quat wxyz)", "robot_motion.npz"), ("robot motion (GMR pickle, xyzw)", "robot_motion.pkl"),
                        ("robot motion (CSV)", "robot_motion.csv"), ("robot in scene (MJCF)", "robot_scene.xml"),
                        ("robot physics report (HTML)", "report.html"), ("human + robot video (MP4)", "retarget.mp4")):
        if (rdir / name).is_file():
            outputs[label] = rdir / name
    return {"robot": robot, "checks": checks}


def run_demo(out: Path, body_model: str = "anny") -> dict[str, Path]:
    """Run the demo into ``out``; returns a label -> path map of what was written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model = load_body_model(body_model)
    joints, names, weights, fps = load_demo_joints()
    log.info("fitting %s to the demo clip (%d frames at %.0f fps)", body_model, joints.shape[0], fps)
    fit = fit_body_to_joints(model, joints, names, weights)
    log.info("fit: mean joint error %.1f mm, max %.1f mm", 1000 * fit.mean_error_m, 1000 * fit.max_error_m)
    params = fit.params
    grounding = ground_params(model, params, fps)
    log.info("grounded on its stance phases: floor tilt %.2f deg levelled, stance soles %.1f mm from the floor (median)",
             grounding.tilt_deg, 1000 * grounding.residual_median_m)
    motion = body_motion(model, params, fps, floor_z=0.0)
    contacts = motion.contacts
    T = params.num_frames
    outputs: dict[str, Path] = {}
    outputs["motion (AMASS-style npz)"] = write_motion_npz(out / "demo_walk.npz", motion)
    outputs["body + markers figure (PNG)"] = render_body_markers_png(model, out / "body_markers.png")
    outputs["fitted frame figure (PNG)"] = render_body_markers_png(model, out / "demo_frame.png", params=params, frame=T // 2, labels=False)
    rec_root, rec_name = demo_recording(motion)
    rec_dir = rec_root / "recordings" / rec_name
    outputs["synthetic recording (PROX layout)"] = rec_dir
    outputs["recording contact sheet (PNG)"] = contact_sheet_png(rec_root, rec_name, out / "recording_contact_sheet.png")
    sdf = load_scene_field(DEMO_SCENE_PLY)
    fit_info = _demo_fit(model, rec_dir, out, outputs, sdf)
    t_prepared = time.perf_counter()
    prepared_info = _demo_prepared_fit(model, rec_root, rec_name, out, outputs, sdf)
    if prepared_info is not None:
        prepared_info["seconds"] = time.perf_counter() - t_prepared
    _log_mpjpe(fit_info, prepared_info)
    rows = {f"stage {k}": out / "fit" / f"stage{k}.npz" for k in (1, 2, 3)}
    if prepared_info is not None:
        rows["prepared: stage 3"] = out / "fit_prepared" / "stage3.npz"
    outputs["fit overlay per stage (PNG)"] = overlay_sheet_png(rec_dir, rows, out / "fit_overlay.png", model)
    physics_info = _demo_physics(rec_dir, out, outputs)
    retarget_info = _demo_retarget(out, outputs)
    outputs["summary (JSON)"] = atomic.write_json(
        out / "summary.json",
        {
            "body_model": model.name,
            "frames": T,
            "fps": fps,
            "fit_mean_joint_error_m": fit.mean_error_m,
            "fit_max_joint_error_m": fit.max_error_m,
            "contact_fraction": {n: float(contacts[:, i].mean()) for i, n in enumerate(FOOT_CONTACT_MARKERS)},
            "fit": fit_info,
            "fit_prepared": prepared_info,
            "physics": physics_info,
            "retarget": retarget_info,
            "seconds": time.perf_counter() - t0,
            "conventions": {"up": "z", "units": "metres", "quaternion_order": "wxyz", "rotation": "axis-angle"},
        },
    )
    return {k: Path(v) for k, v in outputs.items()}
