#!/usr/bin/env python
"""The infiller's learning curve: train on 1/4, 1/2 and all of the train minutes, score on the test split.

    OMP_NUM_THREADS=1 nice -n 5 python scripts/learning_curve.py --data INGEST_DIR --test TEST_DIR \\
        --out OUT [--fractions 0.25,0.5,1] [--epochs 12] [--seed 0]

Subsets are whole train-split clips (never parts of a clip, never val or test clips): per
manifest source (cmu, reactidle, ...) the clips are shuffled once with ``--seed`` and taken
in that order until the subset holds its fraction of the source's minutes (at least one clip
per source), so the 1/4 subset is inside the 1/2 subset and each subset has every source in
the same proportion as the whole. Every run gets the same training budget: ``--epochs`` epochs
of 50 Adam steps of batch 8 (the shipped recipe: lr 3e-4 with a cosine decay to 3e-5, windows
balanced across sources, DeepMimic left out, same seed), the val split of ``--data`` selects the
epoch. A fixed step count, not wall time, so the budget is equal on a loaded machine.

Score: the hidden-marker error on the windows of ``--test`` (its test split;
:func:`lemo_phys.priors.evaluate.eval_windows`) with training-style lower-body occlusions
(two seeded draws per window) and with the shank and foot markers hidden in every frame; the
shipped ``priors/infill_v1.pt`` (100 min of training on all 33 min) is scored the same way.

Resumable: each run trains in ``OUT/<run>/`` (checkpoint after every epoch) and its result is
kept in ``OUT/learning_curve.json``; a rerun skips finished runs. Writes
``OUT/learning_curve.json`` and ``OUT/learning_curve.png``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("learning_curve")


def select_subsets(entries: list[dict], fractions: list[float], seed: int = 0,
                   exclude_sources: tuple[str, ...] = ("deepmimic",)) -> dict[float, list[str]]:
    """Clip names of each fraction's subset of the ``train``-split manifest ``entries``.

    Per source, the clips are shuffled with ``seed`` and the first ones taken until their
    frames reach ``fraction`` of the source's frames (at least one clip); the subsets of
    growing fractions are nested. Clips of other splits and of ``exclude_sources`` are never chosen."""
    by_source: dict[str, list[dict]] = {}
    for e in sorted(entries, key=lambda e: e["clip"]):
        src = e["source"].split("/")[0]
        if e["split"] == "train" and e.get("accepted", True) and src not in exclude_sources:
            by_source.setdefault(src, []).append(e)
    rng = np.random.default_rng(seed)
    order = {src: [clips[i] for i in rng.permutation(len(clips))] for src, clips in sorted(by_source.items())}
    out: dict[float, list[str]] = {}
    for f in sorted(fractions):
        if not 0 < f <= 1:
            raise ValueError(f"fractions must be in (0, 1], got {f}")
        chosen = []
        for src, clips in order.items():
            total = sum(int(c["frames"]) for c in clips)
            acc = 0
            for c in clips:
                if acc >= f * total - 1e-9 and acc > 0:
                    break
                chosen.append(c["clip"])
                acc += int(c["frames"])
        out[f] = sorted(chosen)
    return out


def subset_root(data: Path, clips: list[str], out: Path) -> Path:
    """A manifest root under ``out`` with the chosen train clips and every val clip of ``data``
    (files are symlinks; the manifest's other fields are kept)."""
    man = json.loads((data / "manifest.json").read_text())
    keep = set(clips)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for e in man["clips"]:
        if not e.get("accepted", True) or not (e["clip"] in keep or e["split"] == "val"):
            continue
        dst = out / e["file"]
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists():
            os.symlink((data / e["file"]).resolve(), dst)
        entries.append(e)
    man["clips"] = entries
    (out / "manifest.json").write_text(json.dumps(man, indent=1))
    return out


def score(weights: Path, test: Path, per_source: int) -> dict:
    from lemo_phys.priors.evaluate import finetune_study

    res = finetune_study(weights, test, {}, split="test", per_source=per_source)
    return {mask: res["summary"]["none"][mask] | {"linear_mean_m": res["summary"]["linear"][mask]["mean_m"]}
            for mask in res["masks"]} | {"windows": res["windows"]}


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lemo_phys.utils.atomic import atomic_path

    runs = sorted((r for r in results["runs"].values() if "test" in r), key=lambda r: r["train_minutes"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for mask, style in (("lower_body", "o-"), ("legs_all_frames", "s-")):
        ax.plot([r["train_minutes"] for r in runs], [100 * r["test"][mask]["mean_m"] for r in runs], style,
                label=f"{mask} ({results['epochs']} epochs each)")
        if "shipped" in results:
            ax.axhline(100 * results["shipped"]["test"][mask]["mean_m"], ls=":", color=ax.lines[-1].get_color(),
                       label=f"{mask}, shipped v1 (33.4 min data, 911 epochs)")
    ax.set_xlabel("training data (minutes of mocap)")
    ax.set_ylabel("hidden-marker error, test split (cm)")
    ax.set_title("infiller learning curve")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, type=Path, help="ingest output with train and val clips")
    ap.add_argument("--test", required=True, type=Path, help="ingest output whose test split is scored")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--fractions", default="0.25,0.5,1")
    ap.add_argument("--epochs", type=int, default=12, help="epochs of 50 steps per run (the equal budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--per-source", type=int, default=9, help="test windows per source")
    ap.add_argument("--shipped", type=Path, default=ROOT / "priors" / "infill_v1.pt")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import torch

    from lemo_phys.mocap.ingest import read_manifest
    from lemo_phys.priors.train import MODEL_DEFAULTS, TrainConfig, make_task, run_training
    from lemo_phys.utils.atomic import write_json

    torch.set_num_threads(args.threads)
    fractions = [float(f) for f in args.fractions.split(",")]
    entries = read_manifest(args.data)
    subsets = select_subsets(entries, fractions, args.seed)
    frames = {e["clip"]: int(e["frames"]) for e in entries}
    res_path = args.out / "learning_curve.json"
    results = json.loads(res_path.read_text()) if res_path.is_file() else {"runs": {}}
    results.update({"data": str(args.data), "test": str(args.test), "epochs": args.epochs, "seed": args.seed,
                    "steps_per_epoch": 50, "batch": 8})
    d = MODEL_DEFAULTS["infill"]
    for f in sorted(fractions):
        name = f"frac_{f:g}"
        run = results["runs"].get(name, {})
        if "test" in run:
            log.info("%s done: %s", name, run["test"])
            continue
        out = args.out / name
        root = subset_root(args.data, subsets[f], out / "data")
        cfg = TrainConfig(model="infill", epochs=args.epochs, minutes=1e6, seed=args.seed, threads=args.threads,
                          train_window=d["train_window"], batch=d["batch"], lr=d["lr"],
                          steps_per_epoch=d["steps_per_epoch"], lr_min_frac=d["lr_min_frac"],
                          exclude_sources=d["exclude_sources"], balance_sources=d["balance_sources"])
        t0 = time.monotonic()
        payload = run_training(make_task("infill"), cfg, root, out, log=log.info)
        run = {"fraction": f, "clips": subsets[f], "train_minutes": sum(frames[c] for c in subsets[f]) / 1800.0,
               "selected_epoch": payload["selected_epoch"], "wall_s_this_process": time.monotonic() - t0,
               "train_elapsed_s": payload["history"][-1]["elapsed_s"] if payload["history"] else 0.0}
        run["test"] = score(out / "infill_v1.pt", args.test, args.per_source)
        results["runs"][name] = run
        write_json(res_path, results)
        log.info("%s: %.2f min of data, test %s", name, run["train_minutes"], run["test"])
    if args.shipped.is_file() and "shipped" not in results:
        results["shipped"] = {"weights": str(args.shipped), "test": score(args.shipped, args.test, args.per_source)}
    write_json(res_path, results)
    plot(results, args.out / "learning_curve.png")
    rows = sorted(results["runs"].values(), key=lambda r: r["train_minutes"])
    print("| run | train clips | train min | lower-body mean cm | legs-all-frames mean cm |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['fraction']:g} | {len(r['clips'])} | {r['train_minutes']:.2f} | "
              f"{100 * r['test']['lower_body']['mean_m']:.2f} | {100 * r['test']['legs_all_frames']['mean_m']:.2f} |")
    if "shipped" in results:
        s = results["shipped"]["test"]
        print(f"| shipped v1 | 60 | 33.4 | {100 * s['lower_body']['mean_m']:.2f} | "
              f"{100 * s['legs_all_frames']['mean_m']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
