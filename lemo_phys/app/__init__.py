"""The application layer: what a user runs.

``cli`` (the ``lemo-phys`` command), ``commands/`` (the commands of each stage, each
module with ``register(app)``), ``runs`` (one item of work end to end, shared by the CLI
and the batch runner: check a motion's physics, retarget a motion), ``demo``, ``batch/``
(many items on a process pool or Ray) and ``view/`` (the rerun viewer). Stage packages
below export functions and result types; only this layer chooses paths and writes
report files.
"""
