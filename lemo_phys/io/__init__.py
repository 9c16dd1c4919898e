"""Input/output of motion, camera and capture files.

* :mod:`~lemo_phys.io.amass` reads and writes body-model motion files (AMASS layout);
* :mod:`~lemo_phys.io.motion` converts between a motion record and body-model parameters;
* :mod:`~lemo_phys.io.camera` -- intrinsics, rigid transforms, projection;
* :mod:`~lemo_phys.io.prox` -- PROX-layout recordings; :mod:`~lemo_phys.io.gt` -- the
  ground-truth file ``gt.npz`` of a synthetic recording;
* :mod:`~lemo_phys.io.keypoints`, :mod:`~lemo_phys.io.body25` -- OpenPose BODY_25 keypoints
  and their places on the body.

Mocap skeleton files (BVH, DeepMimic) are read by :mod:`lemo_phys.mocap`.
"""
