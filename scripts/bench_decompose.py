#!/usr/bin/env python
"""Benchmark the convex scene decomposition: first decomposition and cached load.

Usage (one core, as everything heavy on the shared development machine):

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_decompose.py [SCENE.ply ...] [--repeats 3] [--json OUT.json]

Without scene arguments it times the shipped demo room (a furnished AWS small-house crop:
sofa, chairs, tables, decor). ``first`` runs without the cache (``use_cache=False``), so each
repeat is a real decomposition; ``cached`` times :func:`decompose_scene` after one
cache-filling call. Prints medians (seconds), hull counts and volume coverage.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lemo_phys.physics.scene import decompose_scene  # noqa: E402
from lemo_phys.scene import DEMO_SCENE_PLY, load_scene  # noqa: E402

log = logging.getLogger("bench_decompose")


def bench(path: Path, repeats: int, threshold: float) -> dict:
    """Median seconds of ``repeats`` uncached decompositions and cached loads of ``path``."""
    mesh = load_scene(path).mesh
    first, cached = [], []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = decompose_scene(mesh, threshold=threshold, use_cache=False)
        first.append(time.perf_counter() - t0)
    decompose_scene(mesh, threshold=threshold)  # fill the cache
    for _ in range(repeats):
        t0 = time.perf_counter()
        decompose_scene(mesh, threshold=threshold)
        cached.append(time.perf_counter() - t0)
    assert result is not None
    return {
        "scene": str(path),
        "faces": int(mesh.n_faces),
        "objects": int(result.stats["objects"]),
        "components": int(result.stats["components"]),
        "decomposed_components": int(result.stats["decomposed"]),
        "hulls": len(result.hulls),
        "coverage": result.stats["coverage"],
        "threshold": threshold,
        "first_s": first,
        "first_median_s": statistics.median(first),
        "cached_s": cached,
        "cached_median_s": statistics.median(cached),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", type=Path, help="scene .ply files (with .json sidecars); default: the demo room")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threshold", type=float, default=0.05)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    results = [bench(p, args.repeats, args.threshold) for p in (args.scenes or [DEMO_SCENE_PLY])]
    for r in results:
        cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
        sys.stdout.write(
            f"{Path(r['scene']).name}: {r['faces']} faces, {r['objects']} objects, {r['components']} components "
            f"({r['decomposed_components']} decomposed) -> {r['hulls']} hulls, coverage {cov}; "
            f"first decomposition median {r['first_median_s']:.1f} s {[round(x, 1) for x in r['first_s']]}, "
            f"cached load median {r['cached_median_s'] * 1000:.1f} ms\n"
        )
    if args.json is not None:
        from lemo_phys.utils.atomic import write_json

        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
