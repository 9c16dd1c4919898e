# Anatomical joint-limit table of the lemo-phys MJCF humanoid (REPORTED against, never clamped).
#
# Angles in degrees. Each joint's local rotation (relative to its parent, in the world-aligned
# axes of the body model's rest pose: x = the body's left, y = backwards, z = up; Anny faces -y)
# is decomposed into intrinsic X-Y-Z Euler angles, R = Rx(x) Ry(y) Rz(z) -- the same axes and
# order as the hinge3 joints of the humanoid. Quaternions elsewhere in lemo-phys are wxyz.
#
# Sign conventions that follow from these axes (facing -y, z up):
#   +x rotation swings a downward limb backwards (knee flexion > 0, hip flexion < 0),
#   and tips the torso forwards (spine/neck flexion > 0), and points the toes down (ankle
#   plantarflexion > 0);
#   +y rotation swings a downward limb towards -x (left-leg abduction < 0, right-leg abduction > 0);
#   z is the axial twist of legs, spine and neck.
# Ranges start from generous adult ranges of motion (AAOS / Kapandji-style) and were widened
# where the 136 CMU / ReActIdle / DeepMimic clips fitted to Anny (/tmp/ingest_all, 83,739
# frames) needed it, so that real motion violates each joint in < 0.5 % of frames: Anny's
# knee flexion axis is not the world x axis (the rest leg is angled), so in this Euler
# decomposition a flexed knee shows large y/z angles (hence the wide, mirrored knee y/z
# ranges); the elbows likewise. Arm ranges are approximate (the A-pose arm's long axis is
# not a coordinate axis).
version: 1
units: degrees
decomposition: intrinsic XYZ Euler of the local joint rotation, world-aligned rest axes
joints:
  left_hip:       {x: [-130, 40], y: [-55, 35], z: [-50, 50]}
  right_hip:      {x: [-130, 40], y: [-35, 55], z: [-50, 50]}
  spine1:         {x: [-35, 55], y: [-35, 35], z: [-40, 40]}
  left_knee:      {x: [-30, 160], y: [-30, 60], z: [-110, 30]}
  right_knee:     {x: [-30, 160], y: [-60, 30], z: [-30, 110]}
  spine2:         {x: [-30, 45], y: [-30, 30], z: [-35, 35]}
  left_ankle:     {x: [-60, 60], y: [-35, 35], z: [-35, 35]}
  right_ankle:    {x: [-60, 60], y: [-35, 35], z: [-35, 35]}
  spine3:         {x: [-40, 45], y: [-30, 30], z: [-35, 35]}
  left_foot:      {x: [-60, 45], y: [-15, 15], z: [-15, 15]}
  right_foot:     {x: [-60, 45], y: [-15, 15], z: [-15, 15]}
  neck:           {x: [-60, 70], y: [-50, 50], z: [-80, 80]}
  left_collar:    {x: [-45, 35], y: [-35, 35], z: [-40, 35]}
  right_collar:   {x: [-45, 35], y: [-35, 35], z: [-35, 40]}
  head:           {x: [-50, 50], y: [-40, 40], z: [-50, 50]}
  left_shoulder:  {x: [-190, 90], y: [-120, 120], z: [-120, 120]}
  right_shoulder: {x: [-190, 90], y: [-120, 120], z: [-120, 120]}
  left_elbow:     {x: [-160, 40], y: [-90, 90], z: [-160, 45]}
  right_elbow:    {x: [-160, 40], y: [-90, 90], z: [-45, 160]}
  left_wrist:     {x: [-90, 90], y: [-90, 90], z: [-60, 60]}
  right_wrist:    {x: [-90, 90], y: [-90, 90], z: [-60, 60]}
