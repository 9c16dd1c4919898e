# dm_control's CMU humanoid (56 hinge DoF) as a retargeting target; its MJCF ships in the
# dm_control wheel, so this target is always available (lemo_phys.retarget.robots documents the format).
name: cmu_humanoid
description: dm_control CMU humanoid (suite/humanoid_CMU.xml), 56 hinge DoF, ~1.7 m
mjcf: {package: dm_control, file: suite/humanoid_CMU.xml}
get_it: Install dm_control (pip install dm_control), which ships suite/humanoid_CMU.xml.
root_body: root
velocity_limit: 20.0
posture_weight: 0.05
frames:
  pelvis:         {body: root, human: pelvis, weight: 10.0, orientation: 5.0}
  torso:          {body: thorax, human: spine3, weight: 1.0, orientation: 1.0}
  head:           {body: head, human: head, weight: 1.0}
  left_hip:       {body: lfemur, human: left_hip, weight: 1.0}
  right_hip:      {body: rfemur, human: right_hip, weight: 1.0}
  left_knee:      {body: ltibia, human: left_knee, weight: 2.0}
  right_knee:     {body: rtibia, human: right_knee, weight: 2.0}
  left_ankle:     {body: lfoot, human: left_ankle, weight: 5.0}
  right_ankle:    {body: rfoot, human: right_ankle, weight: 5.0}
  left_toe:       {body: ltoes, human: left_foot, weight: 3.0}
  right_toe:      {body: rtoes, human: right_foot, weight: 3.0}
  left_shoulder:  {body: lhumerus, human: left_shoulder, weight: 1.0}
  right_shoulder: {body: rhumerus, human: right_shoulder, weight: 1.0}
  left_elbow:     {body: lradius, human: left_elbow, weight: 1.5}
  right_elbow:    {body: rradius, human: right_elbow, weight: 1.5}
  left_wrist:     {body: lwrist, human: left_wrist, weight: 2.0}
  right_wrist:    {body: rwrist, human: right_wrist, weight: 2.0}
feet:
  left:  {body: lfoot, ankle: left_ankle, toe: left_toe, contacts: [LHEE, LTOE]}
  right: {body: rfoot, ankle: right_ankle, toe: right_toe, contacts: [RHEE, RTOE]}
