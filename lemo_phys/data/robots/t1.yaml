# Booster T1 as a retargeting target (lemo_phys.retarget.robots documents the format).
# The MJCF is third-party (t1_mocap.xml + meshes) and is never copied into the repo.
name: t1
description: Booster Robotics T1 humanoid, 23 DoF (t1_mocap.xml), 1.2 m
mjcf: booster_t1/t1_mocap.xml
get_it: >-
  Get t1_mocap.xml and its meshes/ folder from GMR (github.com/YanjieZe/GMR, assets/booster_t1)
  or Booster's T1 model in mujoco_menagerie (booster_t1), and place it as <DIR>/booster_t1/t1_mocap.xml.
root_body: Waist
velocity_limit: 20.0
posture_weight: 0.05
frames:
  pelvis:         {body: Waist, human: pelvis, weight: 10.0, orientation: 5.0}
  torso:          {body: Trunk, human: spine3, weight: 1.0, orientation: 1.0, offset: [0.0, 0.0, 0.12]}
  head:           {body: H2, human: head, weight: 1.0, offset: [0.0, 0.0, 0.08]}
  left_hip:       {body: Hip_Roll_Left, human: left_hip, weight: 1.0}
  right_hip:      {body: Hip_Roll_Right, human: right_hip, weight: 1.0}
  left_knee:      {body: Shank_Left, human: left_knee, weight: 2.0}
  right_knee:     {body: Shank_Right, human: right_knee, weight: 2.0}
  left_ankle:     {body: left_foot_link, human: left_ankle, weight: 5.0}
  right_ankle:    {body: right_foot_link, human: right_ankle, weight: 5.0}
  left_toe:       {body: left_toe_link, human: left_foot, weight: 3.0}
  right_toe:      {body: right_toe_link, human: right_foot, weight: 3.0}
  left_shoulder:  {body: AL2, human: left_shoulder, weight: 1.0}
  right_shoulder: {body: AR2, human: right_shoulder, weight: 1.0}
  left_elbow:     {body: AL4, human: left_elbow, weight: 1.5}
  right_elbow:    {body: AR4, human: right_elbow, weight: 1.5}
  left_wrist:     {body: left_hand_link, human: left_wrist, weight: 2.0}
  right_wrist:    {body: right_hand_link, human: right_wrist, weight: 2.0}
feet:
  left:  {body: left_foot_link, ankle: left_ankle, toe: left_toe, contacts: [LHEE, LTOE]}
  right: {body: right_foot_link, ankle: right_ankle, toe: right_toe, contacts: [RHEE, RTOE]}
