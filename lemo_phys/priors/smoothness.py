"""LEMO's marker-based motion smoothness prior (Sec. 3.3, Eq. 2-3).

A fully convolutional autoencoder over the normalised marker velocity map
``(B, 1, 243, T-1)`` (:func:`lemo_phys.priors.canonical.smooth_features`). The map is
reflect-padded by 8 frames on each side in time and 1 row on each side of the marker axis
(245 x (T+15)). Encoder: 5 blocks of conv3x3-LeakyReLU(0.2)-conv3x3-LeakyReLU-MaxPool(3,
stride (2, 1), pad 1), channels 1-32-64-64-64-64, so the marker axis shrinks
245 -> 123 -> 62 -> 31 -> 16 -> 8 and time keeps its full (padded) resolution: the latent is
``(B, 64, 8, T+15)``; :meth:`SmoothnessAE.encode` crops the 8 padding frames on each side and
returns ``(B, 64, 8, T-1)``, one latent column per input velocity frame. The decoder mirrors
the encoder with stride-(2, 1) transposed convolutions and crops back to ``243 x (T-1)``.

Energy (Eq. 3): ``E_smooth = mean_{c, h, t} |z_{t+1} - z_t|^2`` of the frozen encoder.
Windows of any length ``T >= 3`` work directly (the network is fully convolutional in time;
the canonical frame is that of frame 0 of the window). For long sequences pass
``window=120`` to :meth:`SmoothnessPrior.energy` to average over sliding 120-frame windows
(stride ``window // 2``, the last window aligned to the end), matching the training
distribution.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from lemo_phys.body.markers import SSM2_81
from lemo_phys.errors import InputFileError, MissingModelFilesError
from lemo_phys.priors.canonical import NormStats, smooth_features
from lemo_phys.paths import PRIORS_DIR

PAD_T, PAD_M = 8, 1
CHANNELS = (1, 32, 64, 64, 64, 64)
DEFAULT_WEIGHTS = PRIORS_DIR / "smoothness_v1.pt"
TRAIN_HINT = (
    "train it with `lemo-phys train-priors --data INGEST_DIR --out priors --model smoothness` "
    "(or scripts/train_priors.py) "
    "(INGEST_DIR from `lemo-phys ingest`), or pass path= to an existing smoothness_v1.pt"
)


def init_leaky(module: nn.Module) -> None:
    """He (Kaiming) normal init for LeakyReLU(0.2), zero biases: keeps the signal alive through
    the 20-odd layers (PyTorch's default init shrinks it by orders of magnitude)."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            mode = "fan_in" if isinstance(m, nn.Conv2d) else "fan_out"
            nn.init.kaiming_normal_(m.weight, a=0.2, mode=mode, nonlinearity="leaky_relu")
            nn.init.zeros_(m.bias)


def _block(cin: int, cout: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, 1, 1),
        nn.LeakyReLU(0.2),
        nn.Conv2d(cout, cout, 3, 1, 1),
        nn.LeakyReLU(0.2),
    ]


class SmoothnessAE(nn.Module):
    def __init__(self, channels: tuple[int, ...] = CHANNELS):
        super().__init__()
        self.channels = tuple(channels)
        enc: list[nn.Module] = []
        for cin, cout in zip(channels[:-1], channels[1:]):
            enc += _block(cin, cout) + [nn.MaxPool2d(3, stride=(2, 1), padding=1)]
        self.encoder = nn.Sequential(*enc)
        dec: list[nn.Module] = []
        rev = channels[::-1]
        for k, (cin, cout) in enumerate(zip(rev[:-1], rev[1:])):
            last = k == len(rev) - 2
            dec += [
                nn.ConvTranspose2d(cin, cin, 3, stride=(2, 1), padding=1, output_padding=(1, 0)),
                nn.LeakyReLU(0.2),
                nn.Conv2d(cin, cout if not last else 32, 3, 1, 1),
                nn.LeakyReLU(0.2),
            ]
        dec += [nn.Conv2d(32, 1, 3, 1, 1)]
        self.decoder = nn.Sequential(*dec)
        init_leaky(self)

    @staticmethod
    def pad(x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] <= PAD_T:
            raise ValueError(f"smoothness prior needs at least {PAD_T + 2} frames, got {x.shape[-1] + 1}")
        return F.pad(x, (PAD_T, PAD_T, PAD_M, PAD_M), mode="reflect")

    def encode_padded(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 1, 243, T-1)`` -> latent over the padded time axis ``(B, 64, 8, T+15)``."""
        return self.encoder(self.pad(x))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 1, 243, T-1)`` -> latent ``(B, 64, 8, T-1)`` (padding frames cropped)."""
        return self.encode_padded(x)[..., PAD_T:-PAD_T]

    def decode_padded(self, z: torch.Tensor, rows: int, frames: int) -> torch.Tensor:
        y = self.decoder(z)
        return y[:, :, PAD_M : PAD_M + rows, PAD_T : PAD_T + frames]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (reconstruction ``(B, 1, 243, T-1)``, padded latent)."""
        z = self.encode_padded(x)
        return self.decode_padded(z, x.shape[2], x.shape[3]), z


def latent_smoothness(z: torch.Tensor) -> torch.Tensor:
    """Mean squared first time-difference of a latent ``(B, C, H, T)`` (Eq. 3)."""
    return ((z[..., 1:] - z[..., :-1]) ** 2).mean()


def smoothness_loss(model: SmoothnessAE, x: torch.Tensor, alpha_s: float) -> tuple[torch.Tensor, dict]:
    """Training loss ``L1(rec, x) + alpha_s * mean(dz_t^2)`` on the unpadded latent."""
    rec, zp = model(x)
    l1 = (rec - x).abs().mean()
    sm = latent_smoothness(zp[..., PAD_T:-PAD_T])
    return l1 + alpha_s * sm, {"l1": float(l1.detach()), "latent_smooth": float(sm.detach())}


class SmoothnessPrior(nn.Module):
    """Frozen encoder + normalisation stats; :meth:`energy` is differentiable in the markers."""

    def __init__(self, model: SmoothnessAE, stats: NormStats, config: dict | None = None):
        super().__init__()
        self.model = model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.stats = stats
        self.config = dict(config or {})

    @classmethod
    def load(cls, path: str | Path | None = None, map_location: str = "cpu") -> "SmoothnessPrior":
        path = Path(path) if path is not None else DEFAULT_WEIGHTS
        if not path.is_file():
            raise MissingModelFilesError(f"smoothness prior weights not found at {path}: {TRAIN_HINT}")
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
        if tuple(ckpt.get("marker_names", ())) != SSM2_81:
            raise InputFileError(f"{path}: marker_names do not match SSM2_81")
        model = SmoothnessAE(tuple(ckpt["config"].get("channels", CHANNELS)))
        model.load_state_dict(ckpt["state_dict"])
        return cls(model, NormStats.from_dict(ckpt["norm"]), ckpt["config"])

    def latent(self, markers: torch.Tensor) -> torch.Tensor:
        """World markers ``(B, T, 81, 3)`` -> latent ``(B, 64, 8, T-1)``."""
        return self.model.encode(smooth_features(markers, self.stats))

    def energy(self, markers: torch.Tensor, window: int | None = None) -> torch.Tensor:
        """``E_smooth`` (scalar) of world markers ``(B, T, 81, 3)`` or ``(T, 81, 3)``.

        ``window=None`` encodes the whole sequence as one window; ``window=W`` averages the
        energy over sliding W-frame windows (stride W // 2, last one aligned to the end).
        """
        if markers.ndim == 3:
            markers = markers[None]
        t = markers.shape[1]
        if window is None or t <= window:
            return latent_smoothness(self.latent(markers))
        starts = list(range(0, t - window + 1, max(1, window // 2)))
        if starts[-1] != t - window:
            starts.append(t - window)
        return torch.stack([latent_smoothness(self.latent(markers[:, s : s + window])) for s in starts]).mean()
