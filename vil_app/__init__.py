"""vil-app: task-oriented grasping and rearrangement learned from human RGB-D demonstrations."""

__version__ = "0.1.0"
