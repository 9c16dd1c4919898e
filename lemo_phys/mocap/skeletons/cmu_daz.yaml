# CMU Graphics Lab mocap, "Daz-friendly" BVH release (cgspeed's conversion for DAZ/Poser),
# checked on ../shared/data/mocap/cmu_daz (subjects 13 and 14, 10 clips): 120 fps,
# centimetres (hip ~85 cm high standing; thigh lThigh->lShin 36.8, shin 45.1), Y up,
# +z forward, +x the subject's left. Root channels Xpos Ypos Zpos Zrot Yrot Xrot, joints
# Zrot Xrot Yrot. Frame 0 of every clip is a zero-rotation reference pose (dropped), and the
# motion blends out of it over the next ~10 frames (the fit trims such a lead-in: see
# SkeletonFitConfig.max_lead_in_frames).
id: cmu_daz
description: >-
  CMU Graphics Lab Motion Capture Database, "Daz-friendly" BVH conversion (hip, abdomen,
  chest, lCollar/lShldr/lForeArm/lHand, lButtock/lThigh/lShin/lFoot, ...; mocap.cs.cmu.edu,
  created with funding from NSF EIA-0196217).
units_to_metres: 0.01
up_axis: y
fps: 120
bvh_reference_frame: true
signature: [hip, abdomen, chest, neck, head, lCollar, rCollar, lShldr, rShldr, lForeArm, rForeArm,
            lHand, rHand, lButtock, rButtock, lThigh, rThigh, lShin, rShin, lFoot, rFoot]
joints:
  # 'hip' (the root) is ~2.6 cm below the femur heads; SMPL's pelvis is ~9 cm above them: loose.
  pelvis: {source: hip, weight: 0.5}
  # lButtock/rButtock are a helper joint 8.8 cm to the side; lThigh/rThigh is the femur head.
  left_hip: lThigh
  right_hip: rThigh
  # abdomen ~18 cm and chest ~30 cm above the femur heads: near SMPL's spine1 / spine2.
  spine1: {source: abdomen, weight: 0.7}
  left_knee: lShin
  right_knee: rShin
  spine2: {source: chest, weight: 0.7}
  left_ankle: lFoot
  right_ankle: rFoot
  # The foot's End Site, 12.7 cm in front of the ankle: roughly the ball of the foot.
  left_foot: {source: lFoot_end, weight: 0.5}
  right_foot: {source: rFoot_end, weight: 0.5}
  # 'neck' sits at the base of the neck, 22 cm above the chest.
  neck: {source: neck, weight: 0.7}
  # The collars start 2.7 cm off the midline (SMPL's ~7 cm): loose.
  left_collar: {source: lCollar, weight: 0.5}
  right_collar: {source: rCollar, weight: 0.5}
  head: {source: head, weight: 0.7}
  left_shoulder: lShldr
  right_shoulder: rShldr
  left_elbow: lForeArm
  right_elbow: rForeArm
  left_wrist: lHand
  right_wrist: rHand
