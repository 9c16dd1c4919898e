#!/usr/bin/env python
"""Build the PSKL reference spectra from the held-out (test-split) ingested mocap.

    python scripts/build_pskl_reference.py --clips /tmp/ingest_all --out priors/

For every accepted clip of the manifest's ``--split`` (default ``test``; 30 fps, world z-up,
metres): the normalised acceleration power spectrum (:func:`lemo_phys.fit.metrics.power_spectrum`,
windows of ``--window`` accelerations, stride ``--stride``) of the 22 canonical joints
(``joints``, 66 features) and of the 81 SSM2 markers (``markers``, 243 features). The
reference is the mean of the clips' normalised spectra (each clip weighs the same), so it is
itself a distribution per feature. Writes ``OUT/pskl_reference_v1.npz`` and
``OUT/pskl_reference_v1.md``. No rotations are involved (quaternion order, were any used: wxyz).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections import Counter
from pathlib import Path

import numpy as np

log = logging.getLogger("build_pskl_reference")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", type=Path, required=True, help="ingest folder (manifest.json + clips/)")
    ap.add_argument("--out", type=Path, default=Path("priors"))
    ap.add_argument("--split", default="test")
    ap.add_argument("--window", type=int, default=64)
    ap.add_argument("--stride", type=int, default=32)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    from lemo_phys.mocap.ingest import read_manifest
    from lemo_phys.fit.metrics import PSKLConfig, PSKLReference, power_spectrum, pskl
    from lemo_phys.utils.atomic import write_text

    cfg = PSKLConfig(fps=30.0, window=args.window, stride=args.stride)
    clips = read_manifest(args.clips, args.split)
    if not clips:
        raise SystemExit(f"no accepted {args.split} clips in {args.clips}/manifest.json")
    spec_j, spec_m, names, frames = [], [], [], 0
    for c in clips:
        with np.load(args.clips / c["file"], allow_pickle=False) as z:
            fps = float(z["mocap_frame_rate"])
            if abs(fps - cfg.fps) > 1e-6:
                raise SystemExit(f"{c['file']}: {fps} fps, the reference needs {cfg.fps}")
            j, m = np.asarray(z["joints"]), np.asarray(z["markers"])
        if len(j) < 3:
            continue
        spec_j.append(power_spectrum(j, cfg))
        spec_m.append(power_spectrum(m, cfg))
        names.append(c["clip"])
        frames += len(j)
    ref = PSKLReference(
        joints=np.mean(spec_j, axis=0), markers=np.mean(spec_m, axis=0), config=cfg,
        info={"data": str(args.clips), "split": args.split, "clips": len(names), "frames": frames,
              "minutes": round(frames / cfg.fps / 60, 2), "clip_names": names,
              "sources": dict(Counter(c["source"].split("/")[0] for c in clips))},
    )
    path = ref.save(args.out / "pskl_reference_v1.npz")
    # sanity numbers for the card: each clip against the reference, clean and with 1 cm jitter
    rng = np.random.default_rng(0)
    rows = []
    for c in clips[:: max(1, len(clips) // 6)][:6]:
        with np.load(args.clips / c["file"]) as z:
            j = np.asarray(z["joints"])
        clean = pskl(j, ref.joints, cfg)
        noisy = pskl(j + rng.normal(0, 0.01, j.shape), ref.joints, cfg)
        rows.append((c["clip"], len(j), clean, noisy))
    lines = [
        "# PSKL reference spectra v1",
        "",
        "File: `pskl_reference_v1.npz` (`joints (nfreq, 66)`, `markers (nfreq, 243)` float32, `config`/`info` JSON).",
        "Loaded by `lemo_phys.fit.metrics.PSKLReference.load()`; definitions in `docs/metrics.md`.",
        "",
        "## Data",
        f"- {args.split} split of `{args.clips}` (`lemo-phys ingest`, Anny body, 30 fps, world z-up): "
        f"{len(names)} clips, {frames} frames ({frames / cfg.fps / 60:.1f} min); sources {ref.info['sources']}.",
        "- features: world x, y, z of the 22 canonical joints (PSKL-J) and of the 81 SSM2 markers (PSKL-M).",
        f"- NOT AMASS (LEMO's reference): {frames / cfg.fps / 60:.1f} minutes of real mocap held out by subject, mostly CMU",
        "  locomotion. Near-static motion (idle standing) has a different, flatter acceleration spectrum and",
        "  scores about 2 nats even when it is real (ground truth of the suite's idle recordings): compare",
        "  methods on the same recording, not recordings with each other.",
        "",
        "## Spectrum",
        f"- accelerations (central second differences x fps^2), windows of {cfg.window} accelerations",
        f"  (stride {cfg.stride}, last window aligned to the end, shorter sequences zero-padded), one-sided rfft,",
        f"  power summed over a clip's windows, + {cfg.eps:g}, normalised over the {cfg.window // 2 + 1} frequency bins;",
        "  the reference is the mean of the clips' normalised spectra.",
        "",
        "## Sanity (PSKL-J of single clips of the same split against it; nats, (P,A) / (A,P))",
        "",
        "| clip | frames | clean | + N(0, 1 cm) jitter |",
        "|---|---|---|---|",
    ]
    for name, n, cl, no in rows:
        lines.append(f"| {name} | {n} | {cl[0]:.3f} / {cl[1]:.3f} | {no[0]:.3f} / {no[1]:.3f} |")
    lines += [
        "",
        "## Reproduce",
        "```",
        f"python scripts/build_pskl_reference.py --clips {args.clips} --out priors/ --split {args.split} "
        f"--window {args.window} --stride {args.stride}",
        "```",
        "",
    ]
    write_text(args.out / "pskl_reference_v1.md", "\n".join(lines))
    log.info("wrote %s (%d clips, %.0f kB)", path, len(names), path.stat().st_size / 1024)
    return 0


if __name__ == "__main__":
    sys.exit(main())
