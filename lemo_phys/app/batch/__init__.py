"""Batch processing of many recordings or motion files (local process pool or Ray).

``lemo-phys batch ROOT --out DIR``: see :func:`lemo_phys.app.batch.run.run_batch` and ``docs/batch.md``.
Ray is optional (``pip install ray``); nothing here imports it unless ``executor="ray"``.

The names below are imported on first use (PEP 562), so importing this package (as the CLI
does for ``lemo-phys --help``) does not import torch through the fit pipeline.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "BatchConfig": "lemo_phys.app.batch.worker",
    "BatchItem": "lemo_phys.app.batch.items",
    "BatchResult": "lemo_phys.app.batch.run",
    "discover_items": "lemo_phys.app.batch.items",
    "process_item": "lemo_phys.app.batch.worker",
    "run_batch": "lemo_phys.app.batch.run",
    "write_summary": "lemo_phys.app.batch.summary",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
