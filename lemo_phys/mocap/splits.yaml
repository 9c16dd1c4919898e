# Train / validation / test split of the open mocap, by SUBJECT (never by clip), so no
# person's motion is in two splits. Subjects are derived from file paths by
# lemo_phys.mocap.ingest.subject_of: CMU "cmu/07/07_01.bvh" -> cmu07,
# ReActIdle "reactidle/013_acted.bvh" -> reactidle013, DeepMimic clips -> deepmimic.
# Subjects not listed are in "train".
version: 1
test:
  - cmu07        # walking (held out for the synthetic benchmark suite)
  - cmu08        # walking, turning
  - reactidle013 # idle standing
  - reactidle014
val:
  - cmu09        # running
  - reactidle012
