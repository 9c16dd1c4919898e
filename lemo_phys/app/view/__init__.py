"""``lemo-phys view``: an interactive 4D viewer of a capture (the `Rerun <https://rerun.io>`_ viewer).

One timeline holds what a lemo-phys run made of a recording: the scene mesh, the fitted
body of each LEMO stage, the ground truth of a synthetic recording, the physically refined
motion, the retargeted robot, and the camera with its 2D keypoints. ``--save view.rrd``
writes it all into one file that ``rerun view.rrd`` (or the web viewer) opens anywhere,
offline.

Modules, one per concept:

* :mod:`lemo_phys.app.view.sources`: what a folder holds (a ``lemo-phys demo`` output, a fit
  folder, a physics or retarget folder, motion files, a PROX-layout recording);
* :mod:`lemo_phys.app.view.bodies`: body-model motions posed into joints, skeletons and meshes;
* :mod:`lemo_phys.app.view.robot`: a robot motion (MuJoCo qpos) posed into its geoms;
* :mod:`lemo_phys.app.view.rrd`: everything logged to a Rerun recording stream;
* :mod:`lemo_phys.app.commands.view`: the CLI command.

rerun-sdk is an optional dependency (``pip install -e ".[view]"``); nothing here imports it
before the command runs.
"""
