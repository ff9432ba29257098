"""Rerun drawing, always on an explicit recording stream: ``core`` (open/close recordings,
meshes, poses, points, timelines, scalars), ``rgbd`` (camera + rgb/depth/seg, axes, frames),
``hand`` (21-keypoint MANO skeleton), ``blueprint`` (viewer layouts in code), ``viewer``
(native / web viewer for ``vil-app view``)."""
