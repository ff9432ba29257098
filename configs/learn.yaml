# `vil-app learn` preset (overrides the LearnConfig defaults in vil_app/pipeline/learn.py).
# Sized for `vil-app learn demos/pour_mug/` on a 2-core CPU; change any key with --set key=value.
seed: 0
workers: 2
mimo_variant: mimo4
reconstruction:
  n_points: 1500
placement:
  n_queries: 150
  n_starts: 8
  iters: 100
candidates:
  n_candidates: 800  # the demonstrated part needs enough of them (a mug handle: 16 of 800)
  max_approach_z: 0.25  # not from below: the robot meets the object on a table
discriminate:
  top_k: 128  # tried in rounds of sim.grasp_batch, most demo-like first
  n_perturb: 12
  n_starts: 10
  iters: 120
sim:
  max_rearrange: 16
  relevance: rearrangement
  record_trials: 3
gmm:
  k_min: 1
  k_max: 12
