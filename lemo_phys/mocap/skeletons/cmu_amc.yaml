# CMU Graphics Lab mocap converted to BVH with the joint names of CMU's own ASF/AMC files
# (hip, lhipjoint, lfemur, ltibia, lfoot, ltoes, lowerback, upperback, thorax, lowerneck,
# upperneck, head, lclavicle, lhumerus, lradius, lwrist, ...). Checked on
# ../shared/data/mocap/cmu_daz/16 (2 clips): 30 fps, ASF length units (1 unit = 1/0.45 inch
# = 0.056444 m, as the mb2 release: femur lfemur->ltibia 7.03 units = 0.40 m), Y up, +x the
# subject's left; no reference frame. Arms along +-x in the rest pose (T-pose).
id: cmu_amc
description: >-
  CMU Graphics Lab Motion Capture Database in BVH with the ASF/AMC joint names (lfemur,
  ltibia, lhumerus, lradius, ...; mocap.cs.cmu.edu, created with funding from NSF EIA-0196217).
units_to_metres: 0.056444
up_axis: y
fps: 120
signature: [hip, lhipjoint, rhipjoint, lfemur, rfemur, ltibia, rtibia, lfoot, rfoot, ltoes, rtoes,
            lowerback, upperback, thorax, lowerneck, upperneck, head, lclavicle, rclavicle,
            lhumerus, rhumerus, lradius, rradius, lwrist, rwrist]
joints:
  # The root is ~10 cm above the femur heads, close to SMPL's pelvis (~9 cm).
  pelvis: {source: hip, weight: 0.7}
  # lhipjoint sits at the root (zero offset); lfemur is the femur head.
  left_hip: lfemur
  right_hip: rfemur
  # upperback ~12 cm and thorax ~24 cm above the root: roughly SMPL spine1 / spine2.
  spine1: {source: upperback, weight: 0.5}
  left_knee: ltibia
  right_knee: rtibia
  spine2: {source: thorax, weight: 0.5}
  left_ankle: lfoot
  right_ankle: rfoot
  # ltoes is the ball of the foot (SMPL's "foot" joint).
  left_foot: ltoes
  right_foot: rtoes
  # lowerneck coincides with thorax; upperneck is ~9 cm higher: loose for SMPL's neck base.
  neck: {source: upperneck, weight: 0.5}
  # The clavicles start at the thorax centre (zero offset); SMPL's collars are ~7 cm aside.
  left_collar: {source: lclavicle, weight: 0.3}
  right_collar: {source: rclavicle, weight: 0.3}
  head: {source: head, weight: 0.7}
  left_shoulder: lhumerus
  right_shoulder: rhumerus
  left_elbow: lradius
  right_elbow: rradius
  left_wrist: lwrist
  right_wrist: rwrist
