"""MIMO, the multi-feature implicit model (paper section "Multi-feature Implicit Model").

Public API (world frame, metres, numpy arrays):

- ``load_mimo(category, variant="mimo4", device="cpu") -> MimoField``: shipped weights from
  ``vil_app/weights/mimo/<category>_<variant>.pt`` (VilError with the training command if missing).
  Variants: ``ndf`` (occupancy only), ``mimo3`` (occupancy + SDF + SCF power spectrum),
  ``mimo4`` (occupancy + SDF + ESCF + CDD).
- ``MimoField.encode(points (N, 3)) -> Latent`` (centring inside; ``Latent.centre`` kept),
  ``.occupancy(latent, queries (M, 3)) -> (M,)`` probabilities,
  ``.predict(latent, queries) -> dict`` of all heads,
  ``.point_descriptors(latent, queries) -> (M, D)`` L2-normalised,
  ``.pose_descriptor(latent, T (B, 4, 4), X (Q, 3)) -> (B, Q, D)`` descriptors of ``T @ X``,
  ``.reconstruct(points, mise=MiseConfig()) -> trimesh.Trimesh`` (MISE + marching cubes,
  watertight, in the input's world frame).
- ``complete_cloud(field, partial_points, n=1500, seed=0) -> (n, 3)``: P_r sampled from the
  reconstruction (use it on partial views before computing descriptors).
- ``transfer_pose(field, ref_points, T_ref, query_X, target_points, n_starts=10, iters=60, seed=0)
  -> TransferResult(T, loss, all_T, all_loss, iters, seconds)``.
- ``relational_transfer(source_field, target_field, demo_source_points, demo_target_points,
  test_source_points, test_target_points, ...) -> RelationalResult(T_move, keypoint, ...)``:
  ``T_move`` moves the test source object into the demonstrated relation to the test target.
- Query sets: ``box_queries(half_extent, n, seed)``, ``gaussian_queries(sigma, n, seed)``.
- Labels (``vil_app.mimo.labels``): ``MeshLabeler(mesh, principal_axis).labels(queries)``.
- Training: ``vil-app train-mimo --category mug --variant mimo4`` (``vil_app.mimo.train``).
"""

from vil_app.mimo.field import Latent, MiseConfig, MimoField, available_weights, complete_cloud, load_mimo
from vil_app.mimo.transfer import (
    RelationalResult,
    TransferResult,
    box_queries,
    closest_region_keypoint,
    gaussian_queries,
    relational_transfer,
    transfer_pose,
)

__all__ = [
    "Latent", "MiseConfig", "MimoField", "available_weights", "complete_cloud", "load_mimo",
    "RelationalResult", "TransferResult", "box_queries", "closest_region_keypoint", "gaussian_queries",
    "relational_transfer", "transfer_pose",
]
