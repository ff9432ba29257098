"""Camera drawing: an RGB-D frame under a pinhole entity, coordinate-frame axes."""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from typing import Any

import numpy as np
import rerun as rr

from vil_app.errors import VilError
from vil_app.rendering.camera import Intrinsics


def log_camera(
    rec: rr.RecordingStream,
    entity_root: str,
    intrinsics: Intrinsics,
    T_world_cam: np.ndarray | None,
    static: bool = False,
    image_plane_distance: float = 0.15,
) -> None:
    """Log the camera's pose (``T_world_cam``, parent = the entity's parent frame) and its
    pinhole model (OpenCV axes, RDF) at ``entity_root``."""
    if T_world_cam is not None:
        T = np.asarray(T_world_cam, dtype=np.float64)
        rec.log(entity_root, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static)
    rec.log(
        entity_root,
        rr.Pinhole(
            image_from_camera=intrinsics.K,
            resolution=[intrinsics.width, intrinsics.height],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=image_plane_distance,
        ),
        static=static,
    )


def log_rgbd(
    rec: rr.RecordingStream,
    entity_root: str,
    frame: Any,
    intrinsics: Intrinsics,
    T_world_cam: np.ndarray | None,
    jpeg_quality: int | None = None,
    depth_scale: float = 1000.0,
    log_pinhole: bool = True,
) -> None:
    """Log an RGB-D frame: pinhole + pose at ``entity_root``, and ``rgb``, ``depth`` and (if the
    frame has one) ``seg`` images below it (e.g. ``demo/camera/{rgb,depth,seg}``).

    ``frame`` is anything with ``rgb`` (H, W, 3 uint8), ``depth`` (H, W float metres, 0 =
    invalid) and optionally ``seg`` (H, W int) attributes, e.g. a ``RGBDFrame``. Depth is stored
    as uint16 in units of ``1 / depth_scale`` m (smaller files); ``jpeg_quality`` compresses rgb.
    Call at the current time of the recording (``set_frame`` etc.).
    """
    rgb = np.asarray(frame.rgb)
    depth = np.asarray(frame.depth)
    seg = getattr(frame, "seg", None)
    h, w = depth.shape
    if rgb.shape != (h, w, 3) or (w, h) != (intrinsics.width, intrinsics.height):
        raise VilError(
            f"log_rgbd: rgb {rgb.shape}, depth {depth.shape} and intrinsics "
            f"{intrinsics.width}x{intrinsics.height} do not agree"
        )
    if log_pinhole:
        log_camera(rec, entity_root, intrinsics, T_world_cam)
    img = rr.Image(rgb.astype(np.uint8, copy=False))
    rec.log(f"{entity_root}/rgb", img.compress(jpeg_quality=jpeg_quality) if jpeg_quality else img)
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    d_units = np.clip(np.rint(d * depth_scale), 0, 65535).astype(np.uint16)
    rec.log(f"{entity_root}/depth", rr.DepthImage(d_units, meter=float(depth_scale)))
    if seg is not None:
        seg_entity = f"{entity_root}/seg"
        if seg_entity not in _SEG_CONTEXT.get(rec, set()):
            # Background (id 0) transparent, unless log_segmentation_labels already ran here.
            log_segmentation_labels(rec, seg_entity, {})
        rec.log(seg_entity, rr.SegmentationImage(np.asarray(seg).astype(np.uint16)))


_SEG_CONTEXT: weakref.WeakKeyDictionary[rr.RecordingStream, set[str]] = weakref.WeakKeyDictionary()


def log_segmentation_labels(
    rec: rr.RecordingStream,
    entity: str,
    labels: Mapping[int, str],
    colors: Mapping[int, tuple[int, int, int]] | None = None,
) -> None:
    """Static annotation context naming the instance ids of a segmentation image; id 0
    (background) is drawn transparent unless ``labels`` names it. Log it at the segmentation
    image's own entity (e.g. ``demo/camera/seg``): the nearest context wins."""
    infos = [] if 0 in labels else [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0))]
    infos += [
        rr.AnnotationInfo(id=int(i), label=name, color=None if colors is None else colors.get(i))
        for i, name in sorted(labels.items())
    ]
    rec.log(entity, rr.AnnotationContext(infos), static=True)
    _SEG_CONTEXT.setdefault(rec, set()).add(entity)


def log_axes(
    rec: rr.RecordingStream,
    entity: str,
    T_parent_child: np.ndarray,
    length: float = 0.1,
    static: bool = False,
) -> None:
    """Log a pose as an entity transform drawn with RGB (xyz) axes of ``length`` metres."""
    T = np.asarray(T_parent_child, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static)
    rec.log(entity, rr.TransformAxes3D(axis_length=length), static=static)


def log_frames(
    rec: rr.RecordingStream,
    entity: str,
    T_world_frames: np.ndarray,
    length: float = 0.05,
    radius: float = 0.002,
    static: bool = False,
) -> None:
    """Draw many poses ``(N, 4, 4)`` at once as RGB axis arrows (e.g. grasp candidates)."""
    T = np.asarray(T_world_frames, dtype=np.float64).reshape(-1, 4, 4)
    origins = np.repeat(T[:, :3, 3], 3, axis=0)
    vectors = np.transpose(T[:, :3, :3], (0, 2, 1)).reshape(-1, 3) * length
    colors = np.tile(
        np.array([[230, 40, 40], [40, 200, 40], [40, 80, 230]], dtype=np.uint8), (len(T), 1)
    )
    rec.log(
        entity,
        rr.Arrows3D(
            vectors=vectors.astype(np.float32),
            origins=origins.astype(np.float32),
            colors=colors,
            radii=radius,
        ),
        static=static,
    )
