# Unitree G1 29-DoF as a retargeting target (lemo_phys.retarget.robots documents the format).
# The MJCF is third-party (GMR's g1_mocap_29dof.xml + meshes) and is never copied into the repo.
name: g1
description: Unitree G1 humanoid, 29 DoF (GMR g1_mocap_29dof.xml), 1.32 m
mjcf: unitree_g1/g1_mocap_29dof.xml
get_it: >-
  Get g1_mocap_29dof.xml and its meshes/ folder from GMR (github.com/YanjieZe/GMR, assets/unitree_g1)
  or the G1 model from github.com/unitreerobotics/unitree_mujoco / mujoco_menagerie unitree_g1,
  and place it as <DIR>/unitree_g1/g1_mocap_29dof.xml.
root_body: pelvis
velocity_limit: 20.0      # rad/s, every hinge joint (G1 motors: 20-37 rad/s no-load)
posture_weight: 0.05
frames:
  pelvis:         {body: pelvis, human: pelvis, weight: 10.0, orientation: 5.0, offset: [0.0, 0.0, -0.12]}
  torso:          {body: torso_link, human: spine3, weight: 1.0, orientation: 1.0, offset: [0.0, 0.0, 0.10]}
  head:           {body: head_mocap, human: head, weight: 1.0}
  left_hip:       {body: left_hip_roll_link, human: left_hip, weight: 1.0}
  right_hip:      {body: right_hip_roll_link, human: right_hip, weight: 1.0}
  left_knee:      {body: left_knee_link, human: left_knee, weight: 2.0}
  right_knee:     {body: right_knee_link, human: right_knee, weight: 2.0}
  left_ankle:     {body: left_ankle_roll_link, human: left_ankle, weight: 5.0}
  right_ankle:    {body: right_ankle_roll_link, human: right_ankle, weight: 5.0}
  left_toe:       {body: left_toe_link, human: left_foot, weight: 3.0}
  right_toe:      {body: right_toe_link, human: right_foot, weight: 3.0}
  left_shoulder:  {body: left_shoulder_roll_link, human: left_shoulder, weight: 1.0}
  right_shoulder: {body: right_shoulder_roll_link, human: right_shoulder, weight: 1.0}
  left_elbow:     {body: left_elbow_link, human: left_elbow, weight: 1.5}
  right_elbow:    {body: right_elbow_link, human: right_elbow, weight: 1.5}
  left_wrist:     {body: left_wrist_yaw_link, human: left_wrist, weight: 2.0}
  right_wrist:    {body: right_wrist_yaw_link, human: right_wrist, weight: 2.0}
feet:
  left:  {body: left_ankle_roll_link, ankle: left_ankle, toe: left_toe, contacts: [LHEE, LTOE]}
  right: {body: right_ankle_roll_link, ankle: right_ankle, toe: right_toe, contacts: [RHEE, RTOE]}
