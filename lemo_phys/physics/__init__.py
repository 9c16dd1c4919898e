"""lemo_phys.physics: MuJoCo worlds of a body in a scene, physics checks and refinement.

This module imports nothing, so the command line can show :data:`CONCAVITY_THRESHOLD`
in its ``--help`` without loading MuJoCo.
"""

#: CoACD's concavity threshold for scene decompositions (:func:`lemo_phys.physics.scene.decompose_scene`),
#: the default of every stage that decomposes a scene and of the CLI's ``--threshold``.
CONCAVITY_THRESHOLD: float = 0.05
