# Ubisoft La Forge Animation dataset (LAFAN1, Harvey et al. 2020, CC BY-NC-ND 4.0) and
# other rigs with its 22 joint names (Hips, LeftUpLeg, LeftLeg, LeftFoot, LeftToe, ...,
# Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, ...).
# LAFAN1 itself: 30 fps, centimetres, Y up; its bones lie along each joint's local x axis
# (the zero-rotation pose does not stand), so units and axes are declared, not measured.
# LeftToe (no "Base") tells it from Mixamo.
id: lafan1
description: >-
  Ubisoft LAFAN1-style 22-joint skeleton (Hips, LeftUpLeg, LeftLeg, LeftFoot, LeftToe,
  Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, ...).
units_to_metres: 0.01
up_axis: y
fps: 30
signature: [Hips, LeftUpLeg, LeftLeg, LeftFoot, LeftToe, RightUpLeg, RightLeg, RightFoot, RightToe,
            Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand,
            RightShoulder, RightArm, RightForeArm, RightHand]
joints:
  # Hips is at about the height of the femur heads; SMPL's pelvis is ~9 cm higher.
  pelvis: {source: Hips, weight: 0.5}
  left_hip: LeftUpLeg
  right_hip: RightUpLeg
  # Spine ~7 cm, Spine1 ~20 cm, Spine2 ~32 cm above Hips: loosely SMPL's spine1-3.
  spine1: {source: Spine, weight: 0.5}
  left_knee: LeftLeg
  right_knee: RightLeg
  spine2: {source: Spine1, weight: 0.5}
  left_ankle: LeftFoot
  right_ankle: RightFoot
  spine3: {source: Spine2, weight: 0.5}
  # LeftToe is ~17 cm in front of the ankle: the toes rather than the ball of the foot.
  left_foot: {source: LeftToe, weight: 0.7}
  right_foot: {source: RightToe, weight: 0.7}
  neck: {source: Neck, weight: 0.8}
  left_collar: {source: LeftShoulder, weight: 0.5}
  right_collar: {source: RightShoulder, weight: 0.5}
  head: {source: Head, weight: 0.7}
  left_shoulder: LeftArm
  right_shoulder: RightArm
  left_elbow: LeftForeArm
  right_elbow: RightForeArm
  left_wrist: LeftHand
  right_wrist: RightHand
