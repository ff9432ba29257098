"""Where the app keeps files it makes that are not outputs: caches (CoACD decompositions,
MIMO datasets). Never inside the source tree."""

from __future__ import annotations

from pathlib import Path

import platformdirs

PACKAGE_ROOT = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
WEIGHTS_DIR = PACKAGE_ROOT / "weights"


def cache_dir(sub: str = "") -> Path:
    """The user cache directory (``~/.cache/vil-app`` on Linux, honouring XDG_CACHE_HOME)."""
    d = Path(platformdirs.user_cache_dir("vil-app")) / sub
    d.mkdir(parents=True, exist_ok=True)
    return d


def robots_dir() -> Path:
    """Robot descriptions as data files (``robots/<name>/``: URDF, SRDF, README, hand.yaml)."""
    return REPO_ROOT / "robots"
