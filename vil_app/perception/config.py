"""The perception stage's configuration (one typed tree; YAML presets override the defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vil_app.motion.vmp import VMPConfig
from vil_app.perception.grasp import GraspConfig
from vil_app.perception.hand import HandConfig
from vil_app.perception.objects import ObjectsConfig
from vil_app.perception.scene import TableConfig


@dataclass(frozen=True)
class PerceptionConfig:
    """Everything ``perceive`` needs; sub-configs per part."""

    table: TableConfig = field(default_factory=TableConfig)
    hand: HandConfig = field(default_factory=HandConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    vmp: VMPConfig = field(default_factory=VMPConfig)
    table_frames: int = 3
    """Frames (from the start) whose points are pooled to find the table."""
    skin_calibration_frames: int = 8
    """Frames (spread over the video) used to calibrate the skin colour."""
    min_depth_fraction: float = 0.25
    """A frame whose valid depth covers less of the image than this has 'missing depth'."""
    max_missing_depth_share: float = 0.5
    """More frames than this share with missing depth: the demo is rejected."""
    min_hand_frames: int = 5
    """The hand must be found in at least this many frames."""
