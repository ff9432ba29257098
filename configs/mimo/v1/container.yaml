# MIMO training preset for the container category (overrides the TrainConfig defaults in vil_app/mimo/train.py).
seed: 0
threads: 1
workers: 2
data:
  n_instances: 240
  n_val: 16
  n_views: 4
  crop_px: 320  # the container is larger than the 200 px window at 0.6 m
optim:
  steps: 600
  batch: 8
  n_points: 512
  n_queries: 512
  lr: 0.001
  val_every: 200
  ckpt_every: 100
