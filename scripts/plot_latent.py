#!/usr/bin/env python
"""LEMO Fig. 4-like figure: smoothness-prior latent of a jittery motion before and after smoothing.

    OMP_NUM_THREADS=1 python scripts/plot_latent.py --out docs/img/priors_latent.png

Motion: the held-out CMU 07_05 window in ``tests/data/priors_cmu07_05_window.npz`` (81
markers, world z-up metres, 30 fps; or ``--clip`` any ingested clip npz), plus N(0, 2 cm)
per-coordinate jitter. "After" = the markers optimised for ``--steps`` Adam steps to minimise
``w_smooth * E_smooth + mean |x - x_jittered|^2`` (metres^2), i.e. what the smoothness term
does inside a fit. Columns: jittered, smoothed, clean; rows: the latent channels (64 x 8 x
(T-1) latent) with the largest variance on the jittered motion, each drawn as an
8 x (T-1) image (latent row x frame). No quaternions are involved.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("plot_latent")


def smooth_markers(prior, jittered: torch.Tensor, steps: int, w_smooth: float, lr: float) -> torch.Tensor:
    """Adam on the markers ``(1, T, 81, 3)``: ``w_smooth * E_smooth + mean |x - jittered|^2``."""
    from tqdm import tqdm

    x = jittered.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    for _ in tqdm(range(steps), desc="smoothing", mininterval=5):
        loss = w_smooth * prior.energy(x) + (x - jittered).pow(2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return x.detach()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clip", type=Path, default=None, help="ingested clip .npz (default: the held-out test window)")
    ap.add_argument("--weights", type=Path, default=None, help="smoothness prior (default priors/smoothness_v1.pt)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "priors_latent.png")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--jitter", type=float, default=0.02, help="noise std (m)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--w-smooth", type=float, default=1.0)
    ap.add_argument("--lr", type=float, default=2e-3, help="Adam step (m)")
    ap.add_argument("--channels", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lemo_phys.priors.smoothness import SmoothnessPrior
    from lemo_phys.utils.atomic import atomic_path

    prior = SmoothnessPrior.load(args.weights)
    if args.clip is None:
        clean = np.load(ROOT / "tests" / "data" / "priors_cmu07_05_window.npz")["markers81"].astype(np.float32)
        name = "CMU 07_05 (held-out)"
    else:
        from lemo_phys.io.amass import read_amass

        clean, name = read_amass(args.clip).markers.astype(np.float32), args.clip.stem
    clean_t = torch.from_numpy(clean[: args.frames])[None]
    g = torch.Generator().manual_seed(args.seed)
    jit = clean_t + args.jitter * torch.randn(clean_t.shape, generator=g)
    smoothed = smooth_markers(prior, jit, args.steps, args.w_smooth, args.lr)
    with torch.no_grad():
        lat = {k: prior.latent(v)[0].numpy() for k, v in (("jittered", jit), ("smoothed", smoothed), ("clean", clean_t))}
        energy = {k: float(prior.energy(v)) for k, v in (("jittered", jit), ("smoothed", smoothed), ("clean", clean_t))}
    err = {k: float((v - clean_t).norm(dim=-1).mean()) for k, v in (("jittered", jit), ("smoothed", smoothed))}
    log.info("E_smooth %s; mean marker error vs clean (m) %s", energy, err)
    chans = np.argsort(-lat["jittered"].var(axis=(1, 2)))[: args.channels]
    fig, axes = plt.subplots(len(chans), 3, figsize=(9, 1.3 * len(chans) + 0.8), sharex=True, squeeze=False)
    for r, c in enumerate(chans):
        vmin = min(lat[k][c].min() for k in lat)
        vmax = max(lat[k][c].max() for k in lat)
        for j, k in enumerate(lat):
            ax = axes[r, j]
            ax.imshow(lat[k][c], aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax, interpolation="nearest")
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"{k}: E_smooth {energy[k]:.4f}", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"ch {c}", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("frame", fontsize=8)
    fig.suptitle(f"Smoothness-prior latent, {name}, {args.jitter * 100:.0f} cm jitter; smoothed = "
                 f"{args.steps} Adam steps on E_smooth + fidelity", fontsize=9)
    fig.tight_layout()
    with atomic_path(args.out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=70)
    plt.close(fig)
    log.info("wrote %s", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
