"""Batch processing of many recordings or motion files (local process pool or Ray).

``lemo-phys batch ROOT --out DIR``: see :func:`lemo_phys.app.batch.run.run_batch` and ``docs/batch.md``.
Ray is optional (``pip install ray``); nothing here imports it unless ``executor="ray"``.

The names below are imported on first use (PEP 562), so importing this package (as the CLI
does for ``lemo-phys --help``) does not import torch through the fit pipeline.
"""

from __future__ import annotations

from lemo_phys.utils.lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
