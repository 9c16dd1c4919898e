# CMU Graphics Lab mocap, 31-joint "mb2" (MotionBuilder-friendly) BVH conversion.
# Checked on ../shared/data/mocap/cmu (98 clips): 120 fps, ZYX Euler channels, Y up,
# +z forward, +x the subject's left; 1 BVH unit = 0.056444 m (Hips ~1.0 m high standing,
# femur LeftUpLeg->LeftLeg 0.40 m).
id: cmu_mb2
description: >-
  CMU Graphics Lab Motion Capture Database, 31-joint "mb2" BVH conversion
  (mocap.cs.cmu.edu; created with funding from NSF EIA-0196217).
units_to_metres: 0.056444
up_axis: y
fps: 120
# Frame 0 of every clip is the same reference (T-like) pose, not part of the action; in
# 07_12 and 09_10 it sits at the origin and is followed by 1 and 4 all-zero blank rows.
# These are dropped on loading.
bvh_reference_frame: true
# Joint names found together only in this skeleton (LHipJoint, LowerBack, Neck1, *Thumb).
signature: [Hips, LHipJoint, RHipJoint, LeftUpLeg, RightUpLeg, LowerBack, Spine1, Neck1, Head,
            LeftToeBase, RightToeBase, LeftHandIndex1, RightHandIndex1, LThumb, RThumb]
joints:
  # 'Hips' is the pelvis centre, ~0.10 m above and ~0.05 m behind the hip joints; SMPL's
  # pelvis joint is ~0.09 m above the hips, so a fair but not exact match.
  pelvis: {source: Hips, weight: 0.7}
  # Real hip (femur head) joints. LHipJoint/RHipJoint sit at the pelvis centre (zero offset).
  left_hip: LeftUpLeg
  right_hip: RightUpLeg
  # Spine joints only roughly match SMPL's: Spine is ~0.11 m above Hips (~SMPL spine1),
  # Spine1 ~0.23 m (~SMPL spine2). LowerBack coincides with Hips; nothing matches spine3.
  spine1: {source: Spine, weight: 0.5}
  left_knee: LeftLeg
  right_knee: RightLeg
  spine2: {source: Spine1, weight: 0.5}
  left_ankle: LeftFoot
  right_ankle: RightFoot
  # Toe base (ball of the foot), as SMPL's "foot" joint.
  left_foot: LeftToeBase
  right_foot: RightToeBase
  # CMU 'Neck' coincides with Spine1 (zero offset); Neck1 (upper neck, ~0.10 m higher) is
  # closer to SMPL's neck joint at the base of the neck, but still loose.
  neck: {source: Neck1, weight: 0.5}
  # The clavicles start at the thorax centre (zero offset from Spine1), while SMPL's collar
  # joints sit ~0.07 m to each side: loose.
  left_collar: {source: LeftShoulder, weight: 0.3}
  right_collar: {source: RightShoulder, weight: 0.3}
  # Head joint is the base of the skull (SMPL head is a little higher).
  head: {source: Head, weight: 0.7}
  left_shoulder: LeftArm
  right_shoulder: RightArm
  left_elbow: LeftForeArm
  right_elbow: RightForeArm
  left_wrist: LeftHand
  right_wrist: RightHand
