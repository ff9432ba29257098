"""Hand skeleton drawing: 21 keypoints in MANO order with an annotation context.

MANO / FreiHAND keypoint order: 0 wrist; thumb 1-4 (CMC, MCP, IP, tip); index 5-8 (MCP, PIP,
DIP, tip); middle 9-12; ring 13-16; little 17-20 (same joints as index).
"""

from __future__ import annotations

import weakref

import numpy as np
import rerun as rr

from vil_app.errors import VilError

HAND_CLASS_ID = 1
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
_JOINTS: dict[str, tuple[str, ...]] = {
    "thumb": ("cmc", "mcp", "ip", "tip"),
    "index": ("mcp", "pip", "dip", "tip"),
    "middle": ("mcp", "pip", "dip", "tip"),
    "ring": ("mcp", "pip", "dip", "tip"),
    "little": ("mcp", "pip", "dip", "tip"),
}
KEYPOINT_NAMES: tuple[str, ...] = ("wrist",) + tuple(
    f"{f}_{j}" for f in FINGERS for j in _JOINTS[f]
)
"""The 21 keypoint names in MANO order."""

FINGER_COLORS: dict[str, tuple[int, int, int]] = {
    "thumb": (230, 80, 60),
    "index": (240, 190, 40),
    "middle": (80, 200, 90),
    "ring": (60, 150, 230),
    "little": (170, 90, 220),
}

HAND_BONES: tuple[tuple[int, int], ...] = tuple(
    pair
    for k in range(5)
    for pair in (
        (0, 1 + 4 * k),
        (1 + 4 * k, 2 + 4 * k),
        (2 + 4 * k, 3 + 4 * k),
        (3 + 4 * k, 4 + 4 * k),
    )
) + ((5, 9), (9, 13), (13, 17))
"""Skeleton connections (wrist to each finger base, finger chains, knuckle line)."""


def hand_annotation_context() -> rr.AnnotationContext:
    """The annotation context that names, colours and connects the 21 hand keypoints."""
    kp = [rr.AnnotationInfo(id=0, label="wrist", color=(240, 240, 240))]
    for i, name in enumerate(KEYPOINT_NAMES[1:], start=1):
        kp.append(rr.AnnotationInfo(id=i, label=name, color=FINGER_COLORS[name.split("_")[0]]))
    return rr.AnnotationContext(
        [
            rr.ClassDescription(
                info=rr.AnnotationInfo(id=HAND_CLASS_ID, label="hand", color=(235, 190, 160)),
                keypoint_annotations=kp,
                keypoint_connections=list(HAND_BONES),
            )
        ]
    )


def log_hand_annotation_context(rec: rr.RecordingStream, entity: str) -> None:
    """Log the hand skeleton's annotation context (static) at ``entity``; keypoints logged at or
    below it pick up names, colours and bones."""
    rec.log(entity, hand_annotation_context(), static=True)


def log_hand_skeleton(
    rec: rr.RecordingStream,
    entity: str,
    keypoints_21x3: np.ndarray,
    radius: float = 0.004,
    with_context: bool = True,
    static: bool = False,
) -> None:
    """Log 21 hand keypoints (MANO order, in the entity's frame) as a skeleton.

    The annotation context is logged once per entity (static) when ``with_context`` is true; call
    this at each ``frame`` time for an animated hand.
    """
    kp = np.asarray(keypoints_21x3, dtype=np.float32)
    if kp.shape != (21, 3):
        raise VilError(f"hand skeleton needs (21, 3) keypoints in MANO order, got shape {kp.shape}")
    if with_context:
        _log_context_once(rec, entity)
    rec.log(
        entity,
        rr.Points3D(
            kp, radii=radius, class_ids=HAND_CLASS_ID, keypoint_ids=np.arange(21), show_labels=False
        ),
        static=static,
    )


_CONTEXT_LOGGED: weakref.WeakKeyDictionary[rr.RecordingStream, set[str]] = (
    weakref.WeakKeyDictionary()
)


def _log_context_once(rec: rr.RecordingStream, entity: str) -> None:
    done = _CONTEXT_LOGGED.setdefault(rec, set())
    if entity not in done:
        log_hand_annotation_context(rec, entity)
        done.add(entity)
