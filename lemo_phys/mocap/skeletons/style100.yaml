# 100STYLE locomotion dataset (Mason et al. 2022, CC BY 4.0) and rigs with its 23 joint
# names: Hips, Chest, Chest2, Chest3, Chest4, Neck, Head, Left/RightCollar, -Shoulder,
# -Elbow, -Wrist, Left/RightHip, -Knee, -Ankle, -Toe. Exports are seen in metres and in
# centimetres, so units and the up axis are measured per file.
id: style100
description: >-
  100STYLE 23-joint skeleton (Hips, Chest..Chest4, Neck, Head, LeftCollar, LeftShoulder,
  LeftElbow, LeftWrist, LeftHip, LeftKnee, LeftAnkle, LeftToe, ...).
units_to_metres: auto
up_axis: auto
fps: 60
signature: [Hips, Chest, Chest2, Chest3, Chest4, Neck, Head, LeftCollar, RightCollar, LeftShoulder,
            RightShoulder, LeftElbow, RightElbow, LeftWrist, RightWrist, LeftHip, RightHip, LeftKnee,
            RightKnee, LeftAnkle, RightAnkle, LeftToe, RightToe]
joints:
  # Hips at the height of the femur heads (LeftHip is ~8.5 cm aside, level): SMPL's pelvis is higher.
  pelvis: {source: Hips, weight: 0.5}
  left_hip: LeftHip
  right_hip: RightHip
  spine1: {source: Chest, weight: 0.5}
  left_knee: LeftKnee
  right_knee: RightKnee
  spine2: {source: Chest2, weight: 0.5}
  left_ankle: LeftAnkle
  right_ankle: RightAnkle
  spine3: {source: Chest4, weight: 0.5}
  # LeftToe ~16 cm in front of the ankle.
  left_foot: {source: LeftToe, weight: 0.7}
  right_foot: {source: RightToe, weight: 0.7}
  neck: {source: Neck, weight: 0.8}
  left_collar: {source: LeftCollar, weight: 0.5}
  right_collar: {source: RightCollar, weight: 0.5}
  head: {source: Head, weight: 0.7}
  left_shoulder: LeftShoulder
  right_shoulder: RightShoulder
  left_elbow: LeftElbow
  right_elbow: RightElbow
  left_wrist: LeftWrist
  right_wrist: RightWrist
