"""lemo-phys: 4D human motion capture in 3D scenes, checked against MuJoCo physics.

Conventions used everywhere in the package (see README.md, "Data conventions"):

* world frame z-up, right-handed, metres; seconds; 30 fps unless a file says otherwise;
* quaternions are **wxyz** (scalar first, MuJoCo's order) unless a field name says ``xyzw``;
* rotations of body joints are axis-angle vectors (radians) in the parent's rest frame axes.
"""

__version__ = "0.1.0"

import os as _os

# MuJoCo offscreen rendering: without a display GLFW cannot open a context and MuJoCo aborts
# the process, so default to EGL (Mesa, headless) unless the user chose a backend. Takes effect
# when lemo_phys is imported before mujoco (the CLI always is).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
