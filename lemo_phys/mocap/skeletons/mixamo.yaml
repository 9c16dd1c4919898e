# Adobe Mixamo characters and animations exported to BVH (through Blender or FBX converters).
# Joint names carry a namespace, usually "mixamorig:" (also "mixamorig1:", ... or none, after
# a rename): strip_namespace matches them all. Exports differ in units (centimetres from the
# FBX, metres after Blender's unit scale) and up axis (Y, or Z from Blender), so both are
# measured per file. Y Bot proportions (cm): Hips ~104 high, LeftUpLeg 9 aside and 7 below
# Hips, thigh 41, shin 42; Spine / Spine1 / Spine2 every ~10-13 cm up the back.
id: mixamo
description: >-
  Adobe Mixamo rig (mixamorig:Hips, Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm,
  LeftForeArm, LeftHand, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase, ...), any namespace.
units_to_metres: auto
up_axis: auto
fps: 30
strip_namespace: true
signature: [Hips, Spine, Spine1, Spine2, Neck, Head, LeftShoulder, RightShoulder, LeftArm, RightArm,
            LeftForeArm, RightForeArm, LeftHand, RightHand, LeftUpLeg, RightUpLeg, LeftLeg, RightLeg,
            LeftFoot, RightFoot, LeftToeBase, RightToeBase]
joints:
  # Hips is ~7 cm above the femur heads; SMPL's pelvis ~9 cm: a fair match.
  pelvis: {source: Hips, weight: 0.7}
  left_hip: LeftUpLeg
  right_hip: RightUpLeg
  spine1: {source: Spine, weight: 0.7}
  left_knee: LeftLeg
  right_knee: RightLeg
  spine2: {source: Spine1, weight: 0.7}
  left_ankle: LeftFoot
  right_ankle: RightFoot
  spine3: {source: Spine2, weight: 0.5}
  # Toe base = ball of the foot, as SMPL's "foot" joint.
  left_foot: LeftToeBase
  right_foot: RightToeBase
  neck: {source: Neck, weight: 0.8}
  # LeftShoulder is the clavicle, starting ~6 cm off the midline.
  left_collar: {source: LeftShoulder, weight: 0.5}
  right_collar: {source: RightShoulder, weight: 0.5}
  head: {source: Head, weight: 0.7}
  left_shoulder: LeftArm
  right_shoulder: RightArm
  left_elbow: LeftForeArm
  right_elbow: RightForeArm
  left_wrist: LeftHand
  right_wrist: RightHand
