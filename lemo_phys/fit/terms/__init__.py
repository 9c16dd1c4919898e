"""The fit's energy terms, one module and one :class:`Term` per term.

:meth:`lemo_phys.fit.problem.FitProblem.energy` poses the body once (:class:`EvalContext`)
and sums ``weight * term.value(ctx)`` over the terms of :data:`TERMS` whose weight in
:class:`lemo_phys.fit.problem.Weights` is > 0 and that apply to the evaluation; each term's
unweighted value is reported under its name. The numerical kernels are in
:mod:`lemo_phys.fit.energies`.

===================  ===============================================================  ========  =====================
term                 definition (means over frames unless stated)                     units     scale
===================  ===============================================================  ========  =====================
``joints``           E_J: per frame, sum over the BODY_25 keypoints of                px^2      rho 100 px
                     ``(w c)^2 gmof(|r|^2, rho)``, ``r`` the reprojection error,
                     ``c`` the confidence (times Stage 3's ``keypoint_scale``),
                     ``w`` the keypoint's weight
``depth``            E_D: mean robust squared distance from each person point to its  m^2       rho 0.2 m / 0.5 m
                     nearest visible surface vertex plus from each visible vertex to
                     its nearest point (needs depth images)
``pose``             E_prior: the pose prior's max-mixture energy of the body pose    nats
``bend``             ``exp(-phi)^2`` summed over the elbow and knee flexion angles    1         phi in rad
``shape``            ``sum ((beta - 0.5) / 0.5)^2`` plus 100 x the squared            1         0.5 per beta
                     violation of [0, 1]
``collision``        E_coll: per frame, penetration depth ``relu(-sdf)`` summed       m
                     over the surface and contact vertices
``contact``          E_contact: per frame, ``gmof(sdf^2, rho)`` summed over the       m^2       rho 0.05 m; 0.05 m,
                     contact vertices within ``contact_distance_m`` of the scene                45 deg
                     with a normal opposing the scene's by ``contact_normal_cos``
``fric_normal``      E_fric (LEMO Eq. 5): mean over contact vertices in contact of    m/s       contact 0.01 m
                     their speed into the surface, ``relu(-v . n)``
``fric_tangent``     E_fric: mean over contact vertices in contact of their           m/s       3 mm/s
                     tangential speed above ``sigma_m_per_s``
``smooth``           E_smooth (LEMO Eq. 3): the frozen smoothness encoder's latent    latent^2  >= 10 frames
                     smoothness of the 81 markers
``l2_velocity``      mean squared joint velocity (L2-V baseline)                      m^2/s^2
``l2_acceleration``  mean squared joint acceleration (L2-A baseline; the floor        m^2/s^4
                     under E_smooth)
``dct``              frames x mean squared DCT-II coefficient of the joints above     m^2       lowest 25 % free
                     the lowest quarter of the frequencies (DCT baseline; the
                     high-frequency floor under E_smooth)
``infill``           E_infill (LEMO Eq. 8): mean over occluded (frame, marker)        m
                     pairs of the L1 distance of the 67 markers to the infilled ones
``infill_contact``   E_infill: mean over (frame, foot marker) pairs in predicted      m/s       0.1 m/s
                     contact of the foot speed above ``speed_m_per_s``
``clearance``        Stage 3 (not in LEMO): mean over swinging (frame, foot) pairs    m^2       ``clearance_m``
                     (no predicted contact, moving along the floor) of
                     ``relu(clearance_m - sdf)^2`` at the foot joint
``depth_anchor``     mean squared difference of the pelvis' camera depth from the     m^2
                     reference (Stages 2 and 3)
``anchor``           frame-weighted mean over the window overlap of the mean          m^2
                     squared joint distance to the previous window's joints
===================  ===============================================================  ========  =====================

Velocities are forward differences times the frame rate; ``gmof(x, rho) = rho^2 x / (x +
rho^2)`` (Geman-McClure of a squared residual); signed distances are positive outside the
scene. World frame z-up, metres, seconds. Weights are not normalised: each multiplies the
value in the units above (the stages' weights are in :mod:`lemo_phys.fit.stage1` and
:mod:`lemo_phys.fit.temporal`).
"""

from __future__ import annotations

from lemo_phys.fit.terms.anchor import Anchor
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.bend import Bend
from lemo_phys.fit.terms.collision import Collision
from lemo_phys.fit.terms.contact import Contact
from lemo_phys.fit.terms.context import EvalContext
from lemo_phys.fit.terms.dct import Dct
from lemo_phys.fit.terms.depth import Depth
from lemo_phys.fit.terms.depth_anchor import DepthAnchor
from lemo_phys.fit.terms.fric_normal import FrictionNormal
from lemo_phys.fit.terms.fric_tangent import FrictionTangent
from lemo_phys.fit.terms.infill import Infill
from lemo_phys.fit.terms.infill_clearance import InfillClearance
from lemo_phys.fit.terms.infill_contact import InfillContact
from lemo_phys.fit.terms.joints import Joints
from lemo_phys.fit.terms.l2_acceleration import L2Acceleration
from lemo_phys.fit.terms.l2_velocity import L2Velocity
from lemo_phys.fit.terms.pose import Pose
from lemo_phys.fit.terms.shape import Shape
from lemo_phys.fit.terms.smooth import MIN_SMOOTH_FRAMES, Smooth

#: every term, in the order the energy sums them
TERMS: tuple[Term, ...] = (
    Joints(), Depth(), Pose(), Bend(), Shape(), Collision(), Contact(), FrictionNormal(), FrictionTangent(),
    Smooth(), L2Velocity(), L2Acceleration(), Dct(), Infill(), InfillContact(), InfillClearance(), DepthAnchor(), Anchor(),
)  # fmt: skip

__all__ = ["MIN_SMOOTH_FRAMES", "TERMS", "EvalContext", "Term"]
