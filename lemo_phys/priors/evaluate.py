"""Evaluation of the trained priors on ingested clips (model cards, ``scripts/eval_priors.py``).

All positions are world z-up metres at 30 fps; markers in ``SSM2_81`` / ``SSM2_67`` order;
contacts ``(T, 4)`` in [LHEE, RHEE, LTOE, RTOE] order. No quaternions are used.

* :func:`eval_smoothness`: mean ``E_smooth`` of clean versus jittered windows.
* :func:`evaluate_infill`: hidden-marker error of the infiller versus the linear
  interpolation it starts from, and contact accuracy / F1 of the network versus LEMO's
  heuristic rule (:func:`lemo_phys.priors.infill.heuristic_contacts`) on the same markers.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from lemo_phys.priors.canonical import FOOT_IDX_67
from lemo_phys.priors.data import WindowSampler, load_clips

log = logging.getLogger(__name__)


def eval_smoothness(weights: Path, data: Path, n: int = 32, seed: int = 0, split: str = "val") -> dict:
    """Mean ``E_smooth`` over ``n`` 120-frame windows of ``split``: clean versus with
    N(0, 2 cm) per-coordinate jitter, and the fraction of windows where clean is lower."""
    from lemo_phys.priors.smoothness import SmoothnessPrior

    prior = SmoothnessPrior.load(weights)
    clips = load_clips(data, split)
    xb, _ = WindowSampler(clips, 120, 10, seed, augment=False).batch(n)
    g = torch.Generator().manual_seed(seed)
    noisy = xb + 0.02 * torch.randn(xb.shape, generator=g)
    with torch.no_grad():
        e_clean = np.array([float(prior.energy(xb[i : i + 1])) for i in range(n)])
        e_noisy = np.array([float(prior.energy(noisy[i : i + 1])) for i in range(n)])
    return {"split": split, "windows": n, "E_clean": float(e_clean.mean()), "E_jitter2cm": float(e_noisy.mean()),
            "frac_lower": float(np.mean(e_clean < e_noisy))}


def contact_scores(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Accuracy, precision, recall, F1 of bool contacts ``pred`` vs ``truth`` (same shape)."""
    pred, truth = np.asarray(pred, bool).ravel(), np.asarray(truth, bool).ravel()
    tp = float((pred & truth).sum())
    prec = tp / max(pred.sum(), 1)
    rec = tp / max(truth.sum(), 1)
    f1 = 2 * prec * rec / max(prec + rec, 1e-12)
    return {"acc": float((pred == truth).mean()) if pred.size else float("nan"), "precision": prec,
            "recall": rec, "f1": f1}


def evaluate_infill(weights: Path, data: Path, n: int = 24, seed: int = 0, finetune_steps: int = 0,
                    split: str = "val", mask: str = "lower_body") -> dict:
    """Infiller versus linear interpolation on ``n`` 120-frame windows of ``split`` (drawn
    equally from each source, e.g. CMU and ReActIdle).

    ``mask``: ``"lower_body"`` (random lower-body occlusions, as in training) or
    ``"legs_all_frames"`` (shank and foot markers of both legs hidden in every frame).
    Contacts are never given as input. Reports the mean hidden-marker error (m) of the
    infiller and of the interpolation, the fraction of windows where the infiller is better,
    and contact scores on the hidden feet: network, and LEMO's rule on the infilled and on
    the interpolated markers."""
    from lemo_phys.priors.infill import (IDX_67_IN_81, MotionInfiller, decode, heuristic_contacts,
                                         lower_body_all_frames_mask, lower_body_mask)

    inf = MotionInfiller.load(weights)
    clips = load_clips(data, split)
    xb, cb = WindowSampler(clips, 120, 10, seed, augment=False, balance_sources=True).batch(n)
    rng = np.random.default_rng(seed)
    m67, cb = xb[:, :, IDX_67_IN_81].numpy(), cb.numpy() > 0.5
    err_net, err_lin = [], []
    c_true, c_net, c_rule_net, c_rule_lin = [], [], [], []
    for i in range(n):
        vis = lower_body_mask(rng, m67[i]) if mask == "lower_body" else lower_body_all_frames_mask(m67[i])
        if vis.all():
            continue
        res = inf.infill(m67[i], vis, finetune_steps=finetune_steps)
        inp = inf.prepare(m67[i], vis)
        lin = decode(inp.x[:, :1], inp, inf.stats)[0][0].numpy()
        hid = ~vis
        err_net.append(np.linalg.norm(res.markers - m67[i], axis=-1)[hid].mean())
        err_lin.append(np.linalg.norm(lin - m67[i], axis=-1)[hid].mean())
        fh = hid[:, list(FOOT_IDX_67)]
        if fh.any():
            c_true.append(cb[i][fh])
            c_net.append(res.contacts[fh])
            c_rule_net.append(heuristic_contacts(res.markers)[fh])
            c_rule_lin.append(heuristic_contacts(lin)[fh])
    out = {"split": split, "mask": mask, "windows": len(err_net), "finetune_steps": finetune_steps,
           "hidden_marker_err_infill_m": float(np.mean(err_net)),
           "hidden_marker_err_linear_m": float(np.mean(err_lin)),
           "hidden_marker_err_infill_median_m": float(np.median(err_net)),
           "hidden_marker_err_linear_median_m": float(np.median(err_lin)),
           "frac_windows_infill_better": float(np.mean(np.array(err_net) < np.array(err_lin)))}
    if c_true:
        t = np.concatenate(c_true)
        for key, pred in (("net", c_net), ("rule_on_infilled", c_rule_net), ("rule_on_linear", c_rule_lin)):
            for k, v in contact_scores(np.concatenate(pred), t).items():
                out[f"contact_{key}_{k}"] = v
        out["contact_true_rate"] = float(t.mean())
    return out


def eval_windows(data: Path, split: str, length: int = 120, min_frames: int = 60, per_source: int = 12) -> list[dict]:
    """Deterministic evaluation windows of ``split``: a clip of ``min_frames`` to ``length``
    frames is one window; a longer clip gives non-overlapping ``length``-frame windows.
    Sources are balanced: at most ``per_source`` windows from each manifest source (cmu,
    reactidle, ...), taken round-robin over its clips so long clips do not crowd out short ones.
    Each window: ``{"file", "clip", "source", "start", "frames"}``."""
    from lemo_phys.mocap.ingest import read_manifest

    by_source: dict[str, list[list[dict]]] = {}
    for e in read_manifest(Path(data), split=split):
        n = int(e["frames"])
        if n < min_frames:
            continue
        starts = [0] if n <= length else list(range(0, n - length + 1, length))
        src = e["source"].split("/")[0]
        by_source.setdefault(src, []).append([{"file": Path(data) / e["file"], "clip": e["clip"], "source": src,
                                               "start": s, "frames": min(n, length)} for s in starts])
    out = []
    for src in sorted(by_source):
        clips, picked = by_source[src], []
        while len(picked) < per_source and any(clips):
            for c in clips:
                if c and len(picked) < per_source:
                    picked.append(c.pop(0))
        out += picked
    return out


def finetune_study(weights: Path, data: Path, configs: dict, split: str = "val", masks: tuple[str, ...] = ("lower_body",
                   "legs_all_frames"), masks_per_window: int = 2, per_source: int = 12, seed: int = 0) -> dict:
    """Hidden-marker error of the infiller with and without per-instance fine-tuning, on
    :func:`eval_windows` of ``split``. ``configs``: name -> :class:`lemo_phys.priors.infill.FinetuneConfig`.

    Masks: ``"lower_body"`` (a random training-style lower-body occlusion; ``masks_per_window``
    seeded draws per window) and ``"legs_all_frames"`` (shank and foot markers of both legs
    hidden in every frame). Contacts are never given. For the ``"masked"`` objective the true
    hidden error is also recorded at every held-out evaluation (``trace_m``: to read off how
    the error moves with the step count; the result itself uses only the held-out entries).
    ``"none"`` is the network without fine-tuning, ``"linear"`` the interpolation it starts from.
    Returns ``{"cases": [...], "summary": {config: {mask: stats}}}`` (metres)."""
    from lemo_phys.io.amass import read_amass
    from lemo_phys.priors.infill import (IDX_67_IN_81, MotionInfiller, decode, lower_body_all_frames_mask,
                                         lower_body_mask)

    inf = MotionInfiller.load(weights)
    wins = eval_windows(data, split, per_source=per_source)
    rng = np.random.default_rng(seed)
    cases = []
    for w in wins:
        m = read_amass(w["file"])
        gt = m.markers[w["start"] : w["start"] + w["frames"]][:, IDX_67_IN_81].astype(np.float32)
        for mask in masks:
            draws = [lower_body_mask(rng, gt) for _ in range(masks_per_window)] if mask == "lower_body" else \
                [lower_body_all_frames_mask(gt)]
            for vis in draws:
                if vis.all():
                    continue
                hid = ~vis
                obs = np.where(vis[..., None], gt, np.nan)
                inp = inf.prepare(obs, vis)

                def probe(net, inp=inp, hid=hid, gt=gt):
                    with torch.no_grad():
                        glob = decode(net(inp.x), inp, inf.stats)[0][0].numpy()
                    return float(np.linalg.norm(glob - gt, axis=-1)[hid].mean())

                case = {"clip": w["clip"], "source": w["source"], "start": w["start"], "frames": w["frames"],
                        "mask": mask, "hidden_entries": int(hid.sum()), "err_m": {}}
                case["err_m"]["none"] = probe(inf.model)
                lin = decode(inp.x[:, :1], inp, inf.stats)[0][0].numpy()  # the interpolation the net starts from
                case["err_m"]["linear"] = float(np.linalg.norm(lin - gt, axis=-1)[hid].mean())
                for name, cfg in configs.items():
                    if cfg.objective == "masked":
                        from lemo_phys.priors.infill import finetune_masked

                        net, info = finetune_masked(inf.model, np.nan_to_num(obs), vis, inf.stats, cfg,
                                                    inf.visibility_channel, inf.contact_rows, probe=probe)
                        case.setdefault("trace_m", {})[name] = info["probe"]
                        case.setdefault("heldout", {})[name] = info["heldout_err"]
                        case.setdefault("chosen_step", {})[name] = info["chosen_step"]
                        case.setdefault("eval_steps", {})[name] = info["eval_steps"]
                    else:
                        from lemo_phys.priors.infill import finetune

                        net = finetune(inf.model, inp, cfg.steps, cfg.lr)
                    case["err_m"][name] = probe(net)
                cases.append(case)
                log.info("%s %s@%d %s: %s", split, w["clip"], w["start"], mask,
                         " ".join(f"{k}={100 * v:.2f}cm" for k, v in case["err_m"].items()))
    summary: dict = {}
    for name in ["none", "linear", *configs]:
        for mask in masks:
            e = np.array([c["err_m"][name] for c in cases if c["mask"] == mask])
            e0 = np.array([c["err_m"]["none"] for c in cases if c["mask"] == mask])
            if not len(e):
                continue
            summary.setdefault(name, {})[mask] = {
                "cases": int(len(e)), "mean_m": float(e.mean()), "median_m": float(np.median(e)),
                "mean_change_vs_none": float(e.mean() / e0.mean() - 1.0),
                "frac_better": float(np.mean(e < e0 - 1e-9)), "frac_worse": float(np.mean(e > e0 + 1e-9))}
    return {"split": split, "windows": len(wins), "masks": list(masks), "cases": cases, "summary": summary,
            "configs": {k: {f: getattr(v, f) for f in v.__dataclass_fields__} for k, v in configs.items()}}


def model_card(name: str, payload: dict, ev: dict | list[dict], wall_min: float, notes: str = "") -> str:
    """Markdown model card of a trained prior: data and split, training, losses, evaluation."""
    from collections import Counter

    from lemo_phys.mocap.ingest import read_manifest

    h = payload["history"]
    d = payload["data"]
    try:
        src = Counter((c["split"], c["source"].split("/")[0]) for c in read_manifest(Path(d["root"])))
        sources = ", ".join(f"{k[1]} {k[0]} {v}" for k, v in sorted(src.items()) if k[0] in ("train", "val"))
    except Exception:  # noqa: BLE001  (the card is still useful without the source breakdown)
        sources = "n/a"
    cfg = payload["train_config"]
    last = h[-1] if h else {}
    sel = payload.get("selected_epoch", len(h))
    best = next((r for r in h if r["epoch"] == sel), last)
    base = name.replace("_nocontact", "")
    lines = [
        f"# LEMO {name} prior v1 (lemo-phys)",
        "",
        f"Weights: `{name}_v1.pt` (torch state_dict + normalisation stats + config + marker names + loss history).",
        "Architecture and representation: see `docs/priors.md` and the module docstrings in `lemo_phys/priors/`.",
        "World frame z-up, metres, 30 fps; no quaternions are stored.",
        "",
        "## Data",
        f"- ingested clips `{d['root']}` (`lemo-phys ingest`, 30 fps, 81 SSM2 markers on the Anny body fitted to",
        "  mocap skeletons; split from `lemo_phys/mocap/splits.yaml`, by subject).",
        f"- train: {d['train_clips']} clips, {d['train_minutes']:.1f} min ({d['train_minutes'] / 60:.2f} h); "
        f"val: {d['val_clips']} clips, {d['val_minutes']:.1f} min (model selection). The test split was not used "
        "in training.",
        f"- clips by source and split: {sources}.",
        "- NOT AMASS: LEMO trained on ~40 h of AMASS; this is a far smaller, CPU-budget model.",
        "",
        "## Training",
        f"- {len(h)} epochs of {cfg['steps_per_epoch']} Adam steps (lr {cfg['lr']}), batch {cfg['batch']}, "
        f"crops of {cfg['train_window']} frames (window starts every {cfg['stride']} frames), seed {cfg['seed']},",
        f"  sources left out: {list(cfg.get('exclude_sources', ())) or 'none'}; windows balanced across sources: "
        f"{cfg.get('balance_sources', False)}; lr cosine floor {cfg.get('lr_min_frac', 1.0)} x lr;",
        f"  {cfg['threads']} CPU thread(s), {wall_min:.1f} min wall time this run "
        f"({(last.get('elapsed_s', 0) / 60):.1f} min total training).",
        "- augmentation: L/R mirroring, speed 0.8-1.2, random heading.",
    ]
    if base == "smoothness":
        nm = payload["norm"]
        lines.append(f"- loss: L1 + {cfg['alpha_s']} * mean latent time-difference^2.")
        lines.append(f"- normalisation (train split): position std {nm['std']:.4f}, velocity-map scale vel_std "
                     f"{nm['vel_std']:.5f} (deviation from LEMO, see docs/priors.md).")
    else:
        c = payload["config"]
        lines.append("- loss: 10 * L1 body + 10 * L1 time-difference + 10 * squared error of hidden body entries "
                     "(positions and time differences)" + (" + 1 * BCE contacts" if c.get("contact_rows", True) else "")
                     + "; masks as in docs/priors.md.")
        lines.append(f"- network channels {tuple(c['channels'])} (input channel 4 = visibility), contact rows "
                     f"{c.get('contact_rows', True)}, weights stored as {c.get('weights_dtype', 'float32')}.")
    lines += [
        f"- final epoch {last.get('epoch', 0)}: train loss {last.get('train', float('nan')):.5f}, "
        f"val loss {last.get('val', float('nan')):.5f}",
        f"- selected (lowest val loss) epoch {sel}: val loss {best.get('val', float('nan')):.5f}",
        "  (" + ", ".join(f"{k} {v:.5f}" for k, v in best.items() if k.startswith("val_")) + ")",
        f"- loss curve: `{name}_v1_loss.png`",
        "",
        "## Evaluation",
    ]
    for e in ev if isinstance(ev, list) else [ev]:
        lines.append("")
        lines += [f"- {k}: {v:.6g}" if isinstance(v, float) else f"- {k}: {v}" for k, v in e.items()]
    model_flag = "infill --no-contacts" if name.endswith("_nocontact") else base
    lines += [
        "",
        "## Reproduce",
        "```",
        f"lemo-phys train-priors --data {d['root']} --out priors --model {model_flag} "
        f"--minutes {cfg['minutes']:g} --epochs {cfg['epochs']} --seed {cfg['seed']} --threads {cfg['threads']}",
        "```",
        "Training stops at the wall-time budget, so the epoch count depends on the CPU (and its load).",
    ]
    if notes:
        lines += ["", notes]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ LEMO Table 3

#: lower-body joints of :data:`lemo_phys.body.model.CANONICAL_JOINTS` (hips, knees, ankles, feet)
LOWER_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11)
SKATE_SPEED_MPS = 0.10
SKATE_HEIGHT_M = 0.10


def skating_ratio(heels: np.ndarray, fps: float = 30.0, speed: float = SKATE_SPEED_MPS,
                  height: float = SKATE_HEIGHT_M, floor_z: float = 0.0) -> float:
    """Fraction of frames where both heel markers ``heels (T, 2, 3)`` (world z-up metres) are
    lower than ``height`` above the floor while faster than ``speed`` m/s (LEMO's foot skating)."""
    from lemo_phys.body.contacts import marker_speeds

    v = marker_speeds(heels, fps)  # (T, 2)
    low = heels[..., 2] - floor_z < height
    return float(((v > speed) & low).all(1).mean())


def test_windows(data: Path, split: str = "test", length: int = 120, per_clip: int = 1, max_windows: int = 30,
                 whole_up_to: int = 150) -> list[tuple[Path, int, int]]:
    """Evaluation windows ``(clip path, start, frames)``: a clip of at most ``whole_up_to``
    frames (and at least 32) is one window; a longer clip gives ``per_clip`` evenly spaced
    windows of ``length`` frames."""
    from lemo_phys.mocap.ingest import read_manifest

    out = []
    for e in read_manifest(Path(data), split=split):
        n = int(e["frames"])
        if n < 32:
            continue
        if n <= whole_up_to:
            out.append((Path(data) / e["file"], 0, n))
            continue
        starts = np.linspace(0, n - length, per_clip + 2)[1:-1].astype(int)
        out += [(Path(data) / e["file"], int(s), length) for s in starts]
    return out[:max_windows]


def table3(data: Path, body_model, infill_weights: Path | None = None, nocontact_weights: Path | None = None,
           split: str = "test", max_windows: int = 30, finetune_steps: int = 60, finetune_lr: float = 3e-6,
           fit_config=None, seed: int = 0, mask: str = "legs") -> dict:
    """LEMO Table 3 on ``split`` windows (:func:`test_windows`) with lower-body markers and all
    contact labels masked in every frame: ``mask="legs"`` hides the 16 knee, shank and foot
    markers (:data:`lemo_phys.priors.infill.LEG_MARKERS`, the set the training masks cover),
    ``mask="lower_body"`` also the 6 thigh markers
    (:data:`lemo_phys.priors.infill.LOWER_BODY_MARKERS`). Each method infills the 67 markers, then the body (betas fixed to the clip's) is
    fitted to them (:func:`lemo_phys.priors.marker_fit.fit_body_to_markers`, with the method's
    contacts in the contact term). Metrics (metres): MPJPE (22 joints), MPMPE (67 markers), PVE
    (vertices), MPJPE-L / MPMPE-L (lower-body joints / masked markers), and the foot-skating ratio
    of the fitted body's heels. Returns ``{"rows": {method: metrics}, "windows": n, ...}``."""
    from tqdm import tqdm

    from lemo_phys.body.markers import SSM2_67
    from lemo_phys.body.model import BodyParams
    from lemo_phys.io.amass import read_amass
    from lemo_phys.errors import InputFileError, OptionError
    from lemo_phys.priors.infill import (IDX_67_IN_81, MotionInfiller, decode, heuristic_contacts,
                                         lower_body_all_frames_mask, lower_body_markers_mask)

    if mask not in ("legs", "lower_body"):
        raise OptionError(f"mask must be 'legs' or 'lower_body', got {mask!r}")
    make_mask = lower_body_all_frames_mask if mask == "legs" else lower_body_markers_mask
    from lemo_phys.priors.marker_fit import MarkerFitConfig, fit_body_to_markers

    fit_config = fit_config or MarkerFitConfig()
    torch.manual_seed(seed)
    ours = MotionInfiller.load(infill_weights)
    base = MotionInfiller.load(nocontact_weights) if nocontact_weights is not None else None
    heel = [SSM2_67.index("LHEE"), SSM2_67.index("RHEE")]
    wins = test_windows(data, split, 120, 1, max_windows)
    if not wins:
        raise InputFileError(f"{data}: no {split!r} clip has 32 frames or more")
    acc: dict[str, dict[str, list[float]]] = {}
    contact_stats: dict[str, list[np.ndarray]] = {}
    for path, s, T in tqdm(wins, desc="table3", mininterval=5):
        m = read_amass(path)
        sl = slice(s, s + T)
        gt_m67 = m.markers[sl][:, IDX_67_IN_81].astype(np.float32)
        gt_c = np.asarray(m.contacts[sl], bool)
        gt_params = BodyParams(torch.as_tensor(m.root_orient[sl], dtype=torch.float32),
                               torch.as_tensor(m.trans[sl], dtype=torch.float32),
                               torch.as_tensor(m.poses[sl], dtype=torch.float32).reshape(T, -1, 3),
                               torch.as_tensor(m.betas, dtype=torch.float32).reshape(1, -1))
        with torch.no_grad():
            gt_out = body_model(gt_params, markers=SSM2_67)
        gt_j, gt_v = gt_out.joints.numpy(), gt_out.vertices.numpy()
        vis = make_mask(gt_m67)
        hid = ~vis
        masked = np.where(vis[..., None], gt_m67, np.nan)
        methods: dict[str, tuple[np.ndarray, np.ndarray | None]] = {"ground-truth markers (fit floor)": (gt_m67, None)}
        inp = ours.prepare(masked, vis)
        methods["no infilling (mean lower body)"] = (decode(inp.x[:, :1], inp, ours.stats)[0][0].numpy(), None)
        if base is not None:
            methods["contact-free infiller (Kaufmann-style)"] = (base.infill(masked, vis, finetune_steps=0).markers, None)
        r0 = ours.infill(masked, vis, finetune_steps=0)
        methods["ours w/o fine-tuning"] = (r0.markers, r0.contacts)
        methods["ours w/o fine-tuning, fit without contact term"] = (r0.markers, None)
        r1 = ours.infill(masked, vis, finetune_steps=finetune_steps, finetune_lr=finetune_lr)
        methods["ours"] = (r1.markers, r1.contacts)
        methods["ours + heuristic contact rule"] = (r1.markers, heuristic_contacts(r1.markers))
        contact_stats.setdefault("true", []).append(gt_c)
        contact_stats.setdefault("ours", []).append(r1.contacts)
        contact_stats.setdefault("rule", []).append(heuristic_contacts(r1.markers))
        for name, (mk, cont) in methods.items():
            p = fit_body_to_markers(body_model, mk, SSM2_67, m.betas, cont, fit_config)
            with torch.no_grad():
                o = body_model(p, markers=SSM2_67)
            fj, fm, fv = o.joints.numpy(), o.markers.numpy(), o.vertices.numpy()
            jerr = np.linalg.norm(fj - gt_j, axis=-1)
            merr = np.linalg.norm(fm - gt_m67, axis=-1)
            r = acc.setdefault(name, {})
            for k, v in (("MPJPE", jerr.mean()), ("MPMPE", merr.mean()),
                         ("PVE", np.linalg.norm(fv - gt_v, axis=-1).mean()),
                         ("MPJPE-L", jerr[:, list(LOWER_JOINTS)].mean()), ("MPMPE-L", merr[hid].mean()),
                         ("infilled MPMPE-L", np.linalg.norm(mk - gt_m67, axis=-1)[hid].mean()),
                         ("skating", skating_ratio(fm[:, heel]))):
                r.setdefault(k, []).append(float(v))
        r = acc.setdefault("ground truth body", {})
        r.setdefault("skating", []).append(skating_ratio(gt_m67[:, heel]))
    rows = {k: {m_: float(np.mean(v)) for m_, v in d.items()} for k, d in acc.items()}
    t = np.concatenate(contact_stats["true"])
    return {"split": split, "mask": mask, "hidden_markers": int(hid.shape[1] - vis.all(0).sum()),
            "windows": len(wins), "frames": int(sum(w[2] for w in wins)), "finetune_steps": finetune_steps,
            "finetune_lr": finetune_lr, "rows": rows,
            "contacts_vs_labels": {"ours": contact_scores(np.concatenate(contact_stats["ours"]), t),
                                   "heuristic rule on our infilled markers":
                                       contact_scores(np.concatenate(contact_stats["rule"]), t)},
            "fit_config": {k: getattr(fit_config, k) for k in fit_config.__dataclass_fields__}}


def table3_markdown(res: dict) -> str:
    """Markdown table of :func:`table3` results (metres, skating as a ratio)."""
    cols = ["MPJPE", "MPMPE", "PVE", "MPJPE-L", "MPMPE-L", "infilled MPMPE-L", "skating"]
    lines = ["| method | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for name, r in res["rows"].items():
        lines.append(f"| {name} | " + " | ".join(f"{r[c]:.3f}" if c in r else "-" for c in cols) + " |")
    lines.append("")
    lines.append(f"Mask {res['mask']!r} ({res['hidden_markers']} of 67 markers hidden). "
                 f"{res['windows']} {res['split']}-split windows ({res['frames']} frames; whole clips up to 150 "
                 "frames, one 120-frame window of longer ones); "
                 "lower-body markers and all contact labels masked in every frame.")
    for k, v in res["contacts_vs_labels"].items():
        lines.append(f"- contacts, {k}: acc {v['acc']:.3f}, precision {v['precision']:.3f}, "
                     f"recall {v['recall']:.3f}, F1 {v['f1']:.3f}")
    return "\n".join(lines)
