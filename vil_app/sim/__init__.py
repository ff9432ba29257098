"""SAPIEN simulation (CPU PhysX, no renderer): scenes, the ARMAR-DE hand and robot.

- ``scene``: physics config, CoACD-decomposed mesh actors (cache in ``cache_dir("coacd")``), table.
- ``hand``: coupled finger drives, the drive-controlled floating hand.
- ``grasp_trial``: ``run_grasp_trial`` / ``run_grasp_trials`` (worker processes), reasons.
- ``rearrange``: ``run_rearrange_trial`` (pour, place) and the pure ``check_pour`` / ``check_place``.
- ``robot_sim``: ``RobotSim`` (ARMAR-DE + table + objects, IK-driven PD tracking, hands,
  ``look_at``, head-camera RGB-D from the ray caster, grasping with the robot's hand).
- ``reference_grasps``: hand-designed grasps on mugs and bottles (benchmarks, tests).
- ``viz``: Rerun logging on the ``sim_time`` timeline.
"""
