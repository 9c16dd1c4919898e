"""Mocap ingestion: skeleton clips (BVH, DeepMimic) to body-model motion on the floor.

* :mod:`~lemo_phys.mocap.skeleton` -- :class:`SkeletonMotion` (joint positions, metres,
  world z-up), :func:`load_mocap`, resampling;
* :mod:`~lemo_phys.mocap.bvh`, :mod:`~lemo_phys.mocap.deepmimic` -- the file readers;
* :mod:`~lemo_phys.mocap.skeletons` -- skeleton-to-body joint mappings (YAML data files);
* :mod:`~lemo_phys.mocap.skeleton_fit` -- fit body-model parameters to mapped joints;
* :mod:`~lemo_phys.mocap.grounding` -- level the capture floor and put stance feet on z = 0;
* :mod:`~lemo_phys.mocap.ingest` -- a folder of clips to AMASS-style npz with a manifest
  and the subject splits of ``splits.yaml``.
"""
