"""Body models: one :class:`BodyModel` interface, Anny (default) and SMPL-X backends."""

from __future__ import annotations

from pathlib import Path

from lemo_phys.body.model import CANONICAL_JOINTS, CANONICAL_PARENTS, BodyModel, BodyOutput, BodyParams
from lemo_phys.errors import OptionError

BACKENDS = ("anny", "smplx")
_CACHE: dict[tuple, BodyModel] = {}


def load_body_model(name: str = "anny", model_path: str | Path | None = None, gender: str = "neutral", cache: bool = True, **kwargs) -> BodyModel:
    """Return a body model by backend name.

    Args:
        name: ``"anny"`` (default, offline) or ``"smplx"`` (needs the licensed model files).
        model_path: for SMPL-X, the folder holding ``SMPLX_NEUTRAL.npz`` (or ``smplx/`` or
            ``models/smplx/`` inside it, as the official zip unpacks), or the ``.npz`` itself.
        gender: SMPL-X model gender (``neutral``, ``male``, ``female``).
        cache: reuse an already constructed model in this process.
        kwargs: backend options (SMPL-X: ``num_betas``, ``dtype``; Anny: ``dtype``).
    """
    key = (name, str(model_path), gender, tuple(sorted(kwargs.items())))
    if cache and key in _CACHE:
        return _CACHE[key]
    if name == "anny":
        from lemo_phys.body.anny_model import AnnyBody

        model: BodyModel = AnnyBody(**kwargs)
    elif name == "smplx":
        from lemo_phys.body.smplx_model import SmplxBody

        model = SmplxBody(model_path, gender=gender, **kwargs)
    else:
        raise OptionError(f"unknown body model {name!r}; choose one of {', '.join(BACKENDS)}")
    if cache:
        _CACHE[key] = model
    return model


__all__ = ["BodyModel", "BodyOutput", "BodyParams", "CANONICAL_JOINTS", "CANONICAL_PARENTS", "load_body_model", "BACKENDS"]
