"""From a raw RGB-D capture and a room scan to a PROX-layout recording (``lemo-phys prepare``):
input layouts (:mod:`.capture`), offline 2D keypoints (:mod:`.keypoints`, MediaPipe
BlazePose), person masks from depth against the scan (:mod:`.masks`) and the pipeline
(:mod:`.pipeline`). See ``docs/prepare.md``.
"""
