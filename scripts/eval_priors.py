#!/usr/bin/env python
"""LEMO Table 3 for our infiller on the held-out (test) split of ingested clips.

    OMP_NUM_THREADS=1 python scripts/eval_priors.py --data /tmp/ingest_all \
        --out docs/priors_table3.json --max-windows 20

Windows: every test clip of up to 150 frames whole, one 120-frame window of longer ones.
Lower-body markers (``--mask legs``: the 16 knee, shank and foot markers; ``lower_body``:
also the 6 thigh markers) and all contact labels are masked in every frame; each method infills the 67
markers, the Anny body (betas fixed to the clip's) is fitted to them, and MPJPE, MPMPE,
PVE, MPJPE-L, MPMPE-L (metres) and the foot-skating ratio are computed against the clip's
ground-truth body. Rows: the ground-truth markers (the floor set by the body fit), no infilling (the mean lower body the network starts from), a
contact-free infiller of the Kaufmann et al. kind (same network trained without contact
rows: ``priors/infill_nocontact_v1.pt``), ours without fine-tuning (with and without the
contact term in the body fit), ours, and ours with LEMO's heuristic contact rule. Prints a markdown table and writes JSON.

LEMO's numbers (Ours-IP: MPJPE 0.014 m, MPJPE-L 0.034 m, skating 0.182) were measured on
AMASS; ours are on open CMU mocap fitted to the Anny body, so they are not comparable.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import torch

from lemo_phys.priors.evaluate import finetune_study, table3, table3_markdown
from lemo_phys.priors.marker_fit import MarkerFitConfig
from lemo_phys.utils.atomic import write_json

ROOT = Path(__file__).resolve().parents[1]
NOTE = ("LEMO's numbers (Ours-IP: MPJPE 0.014 m, MPJPE-L 0.034 m, skating 0.182) were on AMASS; "
        "ours are on open CMU mocap (ingested onto the Anny body) and are not directly comparable.")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, type=Path, help="ingest output (manifest.json + clips/)")
    ap.add_argument("--infill", type=Path, default=ROOT / "priors" / "infill_v1.pt")
    ap.add_argument("--nocontact", type=Path, default=ROOT / "priors" / "infill_nocontact_v1.pt",
                    help="contact-free baseline weights (row skipped if the file is missing)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--mask", default="legs", choices=["legs", "lower_body"],
                    help="legs: 16 knee/shank/foot markers; lower_body: + 6 thigh markers")
    ap.add_argument("--max-windows", type=int, default=30)
    ap.add_argument("--finetune-steps", type=int, default=60)
    ap.add_argument("--finetune-lr", type=float, default=3e-6)
    ap.add_argument("--fit-iterations", type=int, default=150)
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--finetune-study", action="store_true",
                    help="instead of Table 3: hidden-marker error with and without per-instance fine-tuning "
                         "(LEMO's visible-entry L1 and the masked objective) on the split's eval windows")
    ap.add_argument("--ft-lr", default="1e-5,3e-5", help="masked objective: learning rates (comma list)")
    ap.add_argument("--ft-steps", type=int, default=40, help="masked objective: most Adam steps")
    ap.add_argument("--ft-batch", type=int, default=2, help="masked objective: masks per step")
    ap.add_argument("--ft-trainable", default="all", help="masked objective: all,head (comma list)")
    ap.add_argument("--ft-eval-every", type=int, default=5)
    ap.add_argument("--per-source", type=int, default=12, help="finetune study: windows per source")
    ap.add_argument("--masks-per-window", type=int, default=1, help="finetune study: lower-body mask draws")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    if args.finetune_study:
        return _finetune_study(args)
    from lemo_phys.body.anny_model import AnnyBody

    model = AnnyBody()
    res = table3(args.data, model, args.infill, args.nocontact if args.nocontact.is_file() else None,
                 split=args.split, max_windows=args.max_windows, finetune_steps=args.finetune_steps,
                 finetune_lr=args.finetune_lr, mask=args.mask, fit_config=MarkerFitConfig(iterations=args.fit_iterations))
    res["note"] = NOTE
    md = table3_markdown(res) + "\n\n" + NOTE
    print(md)
    if args.out:
        write_json(args.out, res)
    return 0


def _finetune_study(args) -> int:
    import numpy as np

    from lemo_phys.priors.infill import FinetuneConfig

    configs = {}
    if args.finetune_steps > 0:
        configs[f"visible_l1 {args.finetune_steps} steps lr {args.finetune_lr:g}"] = FinetuneConfig(
            objective="visible_l1", steps=args.finetune_steps, lr=args.finetune_lr)
    for tr in args.ft_trainable.split(","):
        for lr in (float(x) for x in args.ft_lr.split(",")):
            configs[f"masked {tr} lr {lr:g}"] = FinetuneConfig(steps=args.ft_steps, lr=lr, batch=args.ft_batch,
                                                             eval_every=args.ft_eval_every, trainable=tr)
    res = finetune_study(args.infill, args.data, configs, split=args.split, per_source=args.per_source,
                         masks_per_window=args.masks_per_window)
    lines = [f"{res['split']} split, {res['windows']} windows, {len(res['cases'])} window-masks; hidden-marker "
             "error (cm), mean / median; change of the mean versus no fine-tuning; windows better / worse", "",
             "| fine-tuning | mask | mean | median | change | better | worse |", "|---|---|---|---|---|---|---|"]
    for name, by_mask in res["summary"].items():
        for mask, st in by_mask.items():
            lines.append(f"| {name} | {mask} | {100 * st['mean_m']:.2f} | {100 * st['median_m']:.2f} | "
                         f"{100 * st['mean_change_vs_none']:+.1f} % | {st['frac_better']:.2f} | {st['frac_worse']:.2f} |")
    # the masked objective's true hidden error at each evaluation step (no early stopping), per mask
    lines += ["", "Masked objective, mean hidden error (cm) after k steps without early stopping (diagnostic):", ""]
    for name in (n for n in configs if n.startswith("masked")):
        for mask in res["masks"]:
            tr = [c["trace_m"][name] for c in res["cases"] if c["mask"] == mask and name in c.get("trace_m", {})]
            tr = [t for t in tr if len(t) == len(tr[0])] if tr else []
            if tr:
                steps = next(c["eval_steps"][name] for c in res["cases"] if c["mask"] == mask and name in c.get("eval_steps", {}))
                mean = np.mean(np.array(tr), 0)
                lines.append(f"- {name}, {mask}: " + ", ".join(f"{k}: {100 * v:.2f}" for k, v in zip(steps, mean)))
    md = "\n".join(lines)
    print(md)
    if args.out:
        res["markdown"] = md
        write_json(args.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
