"""Batch processing of many recordings or motion files (local process pool or Ray).

``lemo-phys batch ROOT --out DIR``: see :func:`lemo_phys.batch.run.run_batch` and ``docs/batch.md``.
Ray is optional (``pip install ray``); nothing here imports it unless ``executor="ray"``.
"""

from lemo_phys.batch.items import BatchItem, discover_items
from lemo_phys.batch.run import BatchResult, run_batch
from lemo_phys.batch.summary import write_summary
from lemo_phys.batch.worker import BatchConfig, process_item

__all__ = ["BatchConfig", "BatchItem", "BatchResult", "discover_items", "process_item", "run_batch", "write_summary"]
