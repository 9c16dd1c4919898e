"""Training and evaluation data of the learned priors: ingested clips and window sampling.

Clips: ``read_manifest(root, split)`` clips read with :func:`lemo_phys.io.amass.read_amass`
(markers ``(T, 81, 3)`` world z-up metres, 30 fps, contacts ``(T, 4)``). Augmentation:
left/right mirroring (x -> -x and L*/R* marker names swapped), speed 0.8-1.2 by linear
resampling in time, random heading (rotation about z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from lemo_phys.body.markers import SSM2_81
from lemo_phys.errors import InputFileError
from lemo_phys.io.amass import read_amass
from lemo_phys.mocap.ingest import read_manifest

_EXTRA_PAIRS = (("LBUST", "RBUSTLO"), ("LIWR", "RFRM2IN"))


def _mirror_perm(names: tuple[str, ...]) -> np.ndarray:
    idx = {n: i for i, n in enumerate(names)}
    swap = dict(_EXTRA_PAIRS)
    swap.update({b: a for a, b in _EXTRA_PAIRS})
    perm = []
    for n in names:
        m = swap.get(n)
        if m is None and n[0] in "LR":
            m = ("R" if n[0] == "L" else "L") + n[1:]
        perm.append(idx.get(m, idx[n]) if m is not None else idx[n])
    return np.asarray(perm)


#: index permutation of SSM2_81 for mirroring (pairs without a namesake: LBUST/RBUSTLO,
#: LIWR/RFRM2IN; midline and face markers CHN*/MTH* are kept in place)
MIRROR_PERM_81 = _mirror_perm(SSM2_81)
MIRROR_PAIRS = tuple((SSM2_81[i], SSM2_81[j]) for i, j in enumerate(MIRROR_PERM_81) if i < j)
CONTACT_MIRROR = np.array([1, 0, 3, 2])  # [LHEE, RHEE, LTOE, RTOE]


@dataclass
class Clips:
    markers: list[np.ndarray]  # (T, 81, 3) float32
    contacts: list[np.ndarray]  # (T, 4) float32
    names: list[str]
    minutes: float
    sources: list[str] = field(default_factory=list)  #: manifest source folder of each clip (cmu, reactidle, ...)


def load_clips(root: str | Path, split: str, exclude_sources: tuple[str, ...] = ()) -> Clips:
    """Accepted clips of ``split`` (markers ``(T, 81, 3)`` world z-up metres, contacts ``(T, 4)``),
    without those whose manifest ``source`` starts with one of ``exclude_sources`` (e.g. "deepmimic")."""
    root = Path(root)
    entries = [e for e in read_manifest(root, split=split) if e["source"].split("/")[0] not in exclude_sources]
    if not entries:
        raise InputFileError(f"{root}: no accepted clips in split {split!r}" +
                         (f" (excluding sources {list(exclude_sources)})" if exclude_sources else ""))
    mk, ct, names, sources = [], [], [], []
    for e in entries:
        m = read_amass(root / e["file"])
        if m.markers is None or tuple(m.marker_names) != SSM2_81:
            raise InputFileError(f"{e['file']}: needs the 81 SSM2 markers in LEMO order")
        if abs(m.fps - 30.0) > 1e-6:
            raise InputFileError(f"{e['file']}: expected 30 fps, got {m.fps}")
        mk.append(m.markers.astype(np.float32))
        c = m.contacts if m.contacts is not None else np.zeros((m.n_frames, 4), bool)
        ct.append(c.astype(np.float32))
        names.append(e["clip"])
        sources.append(e["source"].split("/")[0])
    return Clips(mk, ct, names, sum(len(m) for m in mk) / 30.0 / 60.0, sources)


class WindowSampler:
    """Random (augmented) windows of ``length`` frames from clips.

    ``balance_sources``: draw windows so that every manifest source (cmu, reactidle, ...)
    is equally likely, instead of in proportion to its number of windows (the long
    ReActIdle recordings would otherwise give ~70 % of the windows)."""

    def __init__(self, clips: Clips, length: int, stride: int, seed: int, augment: bool,
                 balance_sources: bool = False):
        self.clips, self.length, self.augment = clips, length, augment
        self.need = int(math.ceil((length - 1) * (1.2 if augment else 1.0))) + 1
        self.index = [
            (c, s) for c, m in enumerate(clips.markers) for s in range(0, len(m) - self.need + 1, stride)
        ]
        if not self.index:
            raise InputFileError(f"no clip is long enough for {self.need}-frame windows")
        self.rng = np.random.default_rng(seed)
        self.p = None
        if balance_sources and clips.sources:
            src = np.array([clips.sources[c] for c, _ in self.index])
            counts = {k: int((src == k).sum()) for k in set(src)}
            w = np.array([1.0 / counts[k] for k in src])
            self.p = w / w.sum()

    def window(self, c: int, s: int, speed: float = 1.0, mirror: bool = False, yaw: float = 0.0):
        m, k = self.clips.markers[c], self.clips.contacts[c]
        t = s + speed * np.arange(self.length)
        i0 = np.minimum(np.floor(t).astype(int), len(m) - 2)
        w = (t - i0).astype(np.float32)
        mk = m[i0] * (1 - w)[:, None, None] + m[i0 + 1] * w[:, None, None]
        ct = np.where(w[:, None] < 0.5, k[i0], k[i0 + 1])
        if mirror:
            mk = mk[:, MIRROR_PERM_81] * np.array([-1.0, 1.0, 1.0], np.float32)
            ct = ct[:, CONTACT_MIRROR]
        if yaw:
            cz, sz = math.cos(yaw), math.sin(yaw)
            rot = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]], np.float32)
            mk = mk @ rot.T
        return mk, ct

    def batch(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        out_m, out_c = [], []
        picks = self.rng.choice(len(self.index), n, p=self.p) if self.p is not None else \
            self.rng.integers(0, len(self.index), n)
        for j in picks:
            c, s = self.index[j]
            if self.augment:
                speed = float(self.rng.uniform(0.8, 1.2))
                mir = bool(self.rng.random() < 0.5)
                yaw = float(self.rng.uniform(-math.pi, math.pi))
            else:
                speed, mir, yaw = 1.0, False, 0.0
            mk, ct = self.window(c, s, speed, mir, yaw)
            out_m.append(mk)
            out_c.append(ct)
        return torch.from_numpy(np.stack(out_m)), torch.from_numpy(np.stack(out_c))
