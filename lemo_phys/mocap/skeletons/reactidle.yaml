# ReActIdle "acted" idle clips (Atxa Landa et al., arXiv:2509.05023; MIT licence).
# Checked on ../shared/data/mocap/reactidle (12 clips): 24 fps, 19-joint Blender
# (Rigify-metarig) skeleton, Y up, +z forward, +x the subject's left.
# Units: already metres. Bone proportions are human (femur / hip height = 0.46-0.49) and
# the feet land on y = 0, but each clip has its own skeleton size: hip height 0.66-0.93 m,
# femur 0.31-0.44 m. No single scale factor brings all clips into the usual adult range
# without making the tallest subject ~2.2 m, so no factor is applied.
# The root's OFFSET holds its rest height (y ~0.72) and its position channels only the
# displacement from it (~ +-0.1 m); taken literally the pelvis would be at the floor and the
# feet 0.7 m below it. Hence offset_plus_channels. Non-root position channels equal the
# OFFSETs and are read as usual (they replace the OFFSET).
id: reactidle
description: >-
  ReActIdle acted idle-standing clips, 19-joint Blender-style skeleton (pelvis, spine,
  neck, face, shoulder/upper_arm/forearm, thigh/shin/foot L/R; no hands or toes).
units_to_metres: 1.0
up_axis: y
fps: 24
bvh_root_position: offset_plus_channels
signature: [pelvis, spine, spine.001, neck, face, shoulder.L, shoulder.R, upper_arm.L, upper_arm.R,
            forearm.L, forearm.R, thigh.L, thigh.R, shin.L, shin.R, foot.L, foot.R]
joints:
  # Root at the level of the hip joints (thigh offsets have y = 0); SMPL's pelvis is
  # ~0.09 m higher.
  pelvis: {source: pelvis, weight: 0.5}
  left_hip: thigh.L
  right_hip: thigh.R
  # 'spine' coincides with 'pelvis' (zero offset), so nothing matches spine1.
  left_knee: shin.L
  right_knee: shin.R
  # spine.001 is ~0.21-0.31 m above the pelvis: roughly SMPL spine2.
  spine2: {source: spine.001, weight: 0.5}
  left_ankle: foot.L
  right_ankle: foot.R
  # No toe joints: foot.L's End Site is the toe TIP, not the ball of the foot, so
  # left_foot/right_foot are left out.
  neck: {source: neck, weight: 0.8}
  # shoulder.L/R start at the neck base centre (same offset as 'neck'), while SMPL's
  # collars sit ~0.07 m to each side: loose.
  left_collar: {source: shoulder.L, weight: 0.3}
  right_collar: {source: shoulder.R, weight: 0.3}
  # 'face' is ~0.15-0.24 m above the neck base, about mid-head.
  head: {source: face, weight: 0.5}
  left_shoulder: upper_arm.L
  right_shoulder: upper_arm.R
  left_elbow: forearm.L
  right_elbow: forearm.R
  # No hand joints: the forearm's End Site is the wrist.
  left_wrist: {source: forearm.L_end, weight: 0.8}
  right_wrist: {source: forearm.R_end, weight: 0.8}
