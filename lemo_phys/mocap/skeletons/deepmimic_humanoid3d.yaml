# DeepMimic humanoid3d (Xue Bin Peng 2018, MIT licence). Skeleton from
# humanoid3d_character.txt, kept in deepmimic_humanoid3d_skeleton.json beside this file
# (built by scripts/build_deepmimic_skeleton.py). Metres, Y up, +x forward, +z the
# character's right. Clips store their own frame durations (16-120 fps); fps below is
# only nominal.
id: deepmimic_humanoid3d
description: >-
  DeepMimic humanoid3d reference clips (15 joints: root, chest, neck, hips, knees,
  ankles, shoulders, elbows, wrists).
units_to_metres: 1.0
up_axis: y
fps: 30
signature: [root, chest, neck, right_hip, right_knee, right_ankle, right_shoulder, right_elbow,
            right_wrist, left_hip, left_knee, left_ankle, left_shoulder, left_elbow, left_wrist]
joints:
  # Root at the level of the hip joints (hip offsets have y = 0); SMPL's pelvis is higher.
  pelvis: {source: root, weight: 0.5}
  left_hip: left_hip
  right_hip: right_hip
  left_knee: left_knee
  right_knee: right_knee
  # 'chest' is 0.24 m above the root: roughly SMPL spine2. Nothing for spine1/spine3.
  spine2: {source: chest, weight: 0.5}
  left_ankle: left_ankle
  right_ankle: right_ankle
  # No toes (the foot is one box) and no collars or head joint (the head is a sphere on 'neck').
  # 'neck' is 0.46 m above the root, at the base of the neck.
  neck: {source: neck, weight: 0.8}
  left_shoulder: left_shoulder
  right_shoulder: right_shoulder
  left_elbow: left_elbow
  right_elbow: right_elbow
  left_wrist: left_wrist
  right_wrist: right_wrist
