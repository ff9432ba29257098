# MIMO training preset for the mug category: the shipped recipe (descriptors free of local features,
# no sin/cos latent features, latent-consistency loss; docs/method.md). configs/mimo/v1/ holds the first recipe.
seed: 0
threads: 1
workers: 2
data:
  n_instances: 240
  n_val: 16
  n_views: 4
model:
  local_to: heads  # descriptors free of the sampling-dependent local features
  fourier: 0  # no sin/cos of latent projections: they amplify latent noise
optim:
  steps: 4000
  batch: 8
  n_points: 512
  n_queries: 512
  lr: 0.001
  val_every: 500
  ckpt_every: 250
  consistency: 10.0  # latent consistency between two subsamples of one cloud (see OptimConfig)
