"""Grasping: the robot hand model, task-agnostic candidates, retargeting of the demonstrated
grasp, MIMO discrimination / transfer, the Riemannian GMM and the grasp evaluator.

Stage functions (each returns a frozen dataclass; heavy modules are imported from their files):

- ``hand_model.load_hand(name="armar_de_hand", side="right", thumb_preshape=0.0) -> HandGeometry``
- ``collision.HandCollisionChecker(mesh, hand, CollisionConfig())`` (``collides``, ``penetration``,
  ``approach_collides``, ``closing_counts``)
- ``antipodal.sample_antipodal_grasps(mesh, hand, AntipodalConfig(), seed) -> GraspCandidates``
- ``retarget.retarget_grasp(T_obj_humanpalm, mesh, hand, RetargetConfig()) -> RetargetedGrasp``
- ``discriminate.discriminate_and_transfer(mimo, demo_points, T_demo_hand, canonical_points,
  candidates, hand, checker, DiscriminateConfig(), seed) -> FusedGrasps``
- ``rgmm.fit(poses, k_range, seed) -> RGMM`` (``sample``, ``log_prob``, ``save``, ``RGMM.load``)
- ``evaluator.load_evaluator() -> GraspEvaluator`` (``predict``, ``refine``)
"""
