"""The demo directory format (DESIGN.md, docs/demo_format.md): read lazily, validate, write.

```
DEMO/
  task.yaml            TaskSpec
  camera.yaml          CameraSpec (intrinsics, depth_scale, T_world_cam)
  rgb/000000.png|jpg   8-bit colour frames, zero-padded contiguous numbers
  depth/000000.png     16-bit depth frames (value = metres * depth_scale, 0 = invalid)
  hand_keypoints.npz   optional: keypoints (N, 21, 3) MANO order, camera frame, metres; valid (N,)
  masks/000000.png     optional: per-frame instance masks (8/16-bit, 0 = background)
```
``load_demo`` checks the structure and every image header (cheap) and decodes frames only when
asked; ``validate_demo`` also decodes every image and returns the list of problems.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from PIL import Image

from vil_app.errors import VilError
from vil_app.io import atomic_path, atomic_write_text
from vil_app.rendering.camera import Intrinsics
from vil_app.rendering.depth_io import depth_to_uint16

TASK_FILE = "task.yaml"
CAMERA_FILE = "camera.yaml"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
MASKS_DIR = "masks"
HAND_KEYPOINTS_FILE = "hand_keypoints.npz"
RGB_EXTENSIONS = (".png", ".jpg", ".jpeg")
FRAME_NAME_DIGITS = 6
TaskKind = Literal["pour", "place"]
TASK_KINDS: tuple[str, ...] = ("pour", "place")
_DEPTH_MODES = ("I;16", "I;16L", "I;16B", "I;16N")
_NAME_RE = re.compile(r"^\d+$")


@dataclass(frozen=True)
class TaskSpec:
    """``task.yaml``: what the demonstration shows."""

    task: str
    """Task name, e.g. ``pour_mug``."""
    kind: TaskKind
    """``pour`` (tilt the source over the target) or ``place`` (put the source into/onto the target)."""
    source_category: str
    """Category of the grasped, moved object (e.g. ``mug``)."""
    target_category: str
    """Category of the reference object (e.g. ``bowl``)."""
    fps: float
    """Frame rate of the recording (frames per second)."""
    hand: Literal["right", "left"] | None = None
    """Which hand demonstrates, if known."""
    description: str = ""
    """Free text."""
    generated_by: str = ""
    """The exact command that produced a synthetic demo (empty for real recordings)."""


@dataclass(frozen=True)
class CameraSpec:
    """``camera.yaml``: pinhole intrinsics of the (depth-registered) colour image, the depth unit
    and the camera pose ``T_world_cam`` (camera -> world, OpenCV camera axes, world z up)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float
    """Depth PNG units per metre (1000 = millimetres)."""
    T_world_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    @classmethod
    def from_intrinsics(cls, K: Intrinsics, depth_scale: float, T_world_cam: np.ndarray) -> CameraSpec:
        return cls(K.width, K.height, float(K.fx), float(K.fy), float(K.cx), float(K.cy), float(depth_scale),
                   np.asarray(T_world_cam, dtype=np.float64))


@dataclass(frozen=True)
class DemoProblem:
    """One thing wrong with a demo directory: where (a file or folder) and what."""

    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


@dataclass(frozen=True, eq=False)
class DemoFrame:
    """One decoded frame: ``rgb`` uint8 (H, W, 3), ``depth`` float32 metres (H, W), 0 = invalid."""

    index: int
    time_s: float
    rgb: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class HandKeypoints:
    """Optional external hand keypoints: ``keypoints`` (N, 21, 3) camera frame metres (MANO order),
    ``valid`` (N,) bool (frames where the detector found the hand)."""

    keypoints: np.ndarray
    valid: np.ndarray


# ----------------------------------------------------------------------------------------------
# YAML parsing with strict keys and types


def _type_name(tp: Any) -> str:
    return {int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _parse_fields(cls: type, data: Any, where: str, problems: list[DemoProblem]) -> dict[str, Any] | None:
    if not isinstance(data, dict):
        problems.append(DemoProblem(where, f"must be a YAML mapping of keys to values, got {type(data).__name__}"))
        return None
    known = {f.name: f for f in fields(cls)}
    out: dict[str, Any] = {}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        problems.append(DemoProblem(where, f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(known)}"))
    for name, f in known.items():
        required = f.default is MISSING and f.default_factory is MISSING
        if name not in data:
            if required:
                problems.append(DemoProblem(where, f"missing required key {name!r}"))
            continue
        out[name] = data[name]
    return out


def _num(v: Any, name: str, where: str, problems: list[DemoProblem], integer: bool = False, positive: bool = True) -> Any:
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or (not integer and not math.isfinite(float(v))):
        problems.append(DemoProblem(where, f"{name} must be {_type_name(int if integer else float)}, got {v!r}"))
        return None
    if positive and v <= 0:
        problems.append(DemoProblem(where, f"{name} must be > 0, got {v!r}"))
        return None
    return int(v) if integer else float(v)


def parse_task(data: Any, where: str = TASK_FILE) -> tuple[TaskSpec | None, list[DemoProblem]]:
    """TaskSpec from parsed YAML, or the problems found."""
    problems: list[DemoProblem] = []
    d = _parse_fields(TaskSpec, data, where, problems)
    if d is None:
        return None, problems
    for key in ("task", "source_category", "target_category", "description", "generated_by"):
        if key in d and not isinstance(d[key], str):
            problems.append(DemoProblem(where, f"{key} must be a string, got {d[key]!r}"))
    if "kind" in d and d["kind"] not in TASK_KINDS:
        problems.append(DemoProblem(where, f"kind must be one of {', '.join(TASK_KINDS)}, got {d['kind']!r}"))
    if "hand" in d and d["hand"] not in (None, "right", "left"):
        problems.append(DemoProblem(where, f"hand must be right, left or null, got {d['hand']!r}"))
    if "fps" in d:
        d["fps"] = _num(d["fps"], "fps", where, problems)
    if problems:
        return None, problems
    return TaskSpec(**d), []


def parse_camera(data: Any, where: str = CAMERA_FILE) -> tuple[CameraSpec | None, list[DemoProblem]]:
    """CameraSpec from parsed YAML, or the problems found."""
    problems: list[DemoProblem] = []
    d = _parse_fields(CameraSpec, data, where, problems)
    if d is None:
        return None, problems
    for key in ("width", "height"):
        if key in d:
            d[key] = _num(d[key], key, where, problems, integer=True)
    for key in ("fx", "fy", "depth_scale"):
        if key in d:
            d[key] = _num(d[key], key, where, problems)
    for key in ("cx", "cy"):
        if key in d:
            d[key] = _num(d[key], key, where, problems, positive=False)
    if "T_world_cam" not in d:
        problems.append(DemoProblem(where, "missing required key 'T_world_cam' (4x4 camera-to-world pose)"))
    else:
        T = _parse_pose(d["T_world_cam"], where, problems)
        d["T_world_cam"] = T
    if problems:
        return None, problems
    return CameraSpec(**d), []


def _parse_pose(v: Any, where: str, problems: list[DemoProblem]) -> np.ndarray | None:
    try:
        ok = (isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) and len(r) == 4 for r in v)
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for r in v for x in r))
    except TypeError:
        ok = False
    if not ok:
        problems.append(DemoProblem(where, f"T_world_cam must be a 4x4 list of numbers (4 rows of 4), got {v!r}"))
        return None
    T = np.asarray(v, dtype=np.float64)
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6) or not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        problems.append(DemoProblem(where, "T_world_cam must be a rigid transform (orthonormal rotation with det +1, last row 0 0 0 1)"))
        return None
    return T


def _load_yaml(path: Path, problems: list[DemoProblem]) -> Any:
    if not path.is_file():
        what = "the task description" if path.name == TASK_FILE else "the camera intrinsics and pose"
        problems.append(DemoProblem(path.name, f"missing; a demo directory needs {path.name} with {what} (see docs/demo_format.md)"))
        return None
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        problems.append(DemoProblem(path.name, f"is not valid YAML: {e}"))
        return None


# ----------------------------------------------------------------------------------------------
# Frame folders


def _frame_files(folder: Path, exts: tuple[str, ...], problems: list[DemoProblem]) -> dict[int, Path] | None:
    """Map frame number -> file, checking names are zero-padded, contiguous and unique."""
    rel = folder.name
    if not folder.is_dir():
        problems.append(DemoProblem(f"{rel}/", "missing folder"))
        return None
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        problems.append(DemoProblem(f"{rel}/", "is empty; expected frames named 000000" + exts[0]))
        return None
    out: dict[int, Path] = {}
    bad = [p.name for p in files if p.suffix.lower() not in exts or not _NAME_RE.match(p.stem)]
    if bad:
        problems.append(DemoProblem(f"{rel}/", f"unexpected file name(s) {', '.join(bad[:5])}; frames must be "
                                    f"named with digits only and end in {'/'.join(exts)}"))
        return None
    widths = {len(p.stem) for p in files}
    if len(widths) > 1:
        problems.append(DemoProblem(f"{rel}/", f"frame numbers are not zero-padded to one width (widths {sorted(widths)}); "
                                    f"name frames like {0:0{FRAME_NAME_DIGITS}d}{exts[0]} so their order is unambiguous"))
        return None
    suffixes = {p.suffix.lower() for p in files}
    if len(suffixes) > 1:
        problems.append(DemoProblem(f"{rel}/", f"mixes file types {sorted(suffixes)}; use one format per folder"))
    for p in files:
        n = int(p.stem)
        if n in out:
            problems.append(DemoProblem(f"{rel}/", f"frame {n} appears twice ({out[n].name}, {p.name})"))
        out[n] = p
    nums = sorted(out)
    expected = list(range(nums[0], nums[0] + len(nums)))
    if nums != expected:
        missing = sorted(set(expected) - set(nums))[:5]
        problems.append(DemoProblem(f"{rel}/", f"frame numbers are not contiguous (first {nums[0]}, last {nums[-1]}, "
                                    f"{len(nums)} files; missing e.g. {missing}); number frames 0, 1, 2, ... without gaps"))
        return None
    return out


def _header(path: Path, root: Path, problems: list[DemoProblem]) -> tuple[tuple[int, int], str] | None:
    try:
        with Image.open(path) as im:
            return im.size, im.mode
    except (OSError, ValueError) as e:
        problems.append(DemoProblem(str(path.relative_to(root)), f"unreadable image: {e}"))
        return None


@dataclass(frozen=True)
class _Layout:
    task: TaskSpec
    camera: CameraSpec
    rgb: tuple[Path, ...]
    depth: tuple[Path, ...]
    masks: tuple[Path, ...] | None
    hand_keypoints: Path | None


def _inspect(root: Path, decode: bool) -> tuple[_Layout | None, list[DemoProblem]]:
    root = Path(root)
    problems: list[DemoProblem] = []
    if not root.is_dir():
        return None, [DemoProblem(str(root), "is not a directory")]
    task = camera = None
    task_data = _load_yaml(root / TASK_FILE, problems)
    if (root / TASK_FILE).is_file() and not problems:
        task, p1 = parse_task(task_data)
        problems += p1
    n_before = len(problems)
    cam_data = _load_yaml(root / CAMERA_FILE, problems)
    if (root / CAMERA_FILE).is_file() and len(problems) == n_before:
        camera, p2 = parse_camera(cam_data)
        problems += p2
    rgb = _frame_files(root / RGB_DIR, RGB_EXTENSIONS, problems)
    depth = _frame_files(root / DEPTH_DIR, (".png",), problems)
    if rgb is not None and depth is not None:
        if len(rgb) != len(depth):
            problems.append(DemoProblem("depth/", f"has {len(depth)} frames but rgb/ has {len(rgb)}; every rgb frame needs its depth frame"))
        elif sorted(rgb) != sorted(depth):
            problems.append(DemoProblem("depth/", f"frame numbers {min(depth)}..{max(depth)} do not match rgb/ {min(rgb)}..{max(rgb)}"))
    masks = None
    if (root / MASKS_DIR).exists():
        masks = _frame_files(root / MASKS_DIR, (".png",), problems)
        if masks is not None and rgb is not None and sorted(masks) != sorted(rgb):
            problems.append(DemoProblem("masks/", f"has {len(masks)} frames but rgb/ has {len(rgb)}; masks must match the frames"))
    hk = root / HAND_KEYPOINTS_FILE
    if hk.exists() and rgb is not None:
        _check_hand_keypoints(hk, len(rgb), problems)

    size = (camera.width, camera.height) if camera is not None else None
    for folder, files, modes, what in (
        (RGB_DIR, rgb, ("RGB",), "8-bit RGB colour"),
        (DEPTH_DIR, depth, _DEPTH_MODES, "16-bit single-channel depth (mode I;16)"),
        (MASKS_DIR, masks, ("L", "P") + _DEPTH_MODES, "8/16-bit single-channel instance ids"),
    ):
        if files is None:
            continue
        wrong_mode = 0
        for n in sorted(files):
            path = files[n]
            h = _header(path, root, problems)
            if h is None:
                continue
            (w_, h_), mode = h
            rel = f"{folder}/{path.name}"
            if size is not None and (w_, h_) != size:
                problems.append(DemoProblem(rel, f"is {w_}x{h_} but camera.yaml says {size[0]}x{size[1]}"))
            if mode not in modes:
                wrong_mode += 1
                if wrong_mode <= 3:
                    hint = " (8-bit depth loses precision: save depth as uint16, e.g. millimetres with depth_scale 1000)" if folder == DEPTH_DIR else ""
                    problems.append(DemoProblem(rel, f"has image mode {mode}; expected {what}{hint}"))
            elif decode:
                try:
                    with Image.open(path) as im:
                        im.load()
                except (OSError, ValueError) as e:
                    problems.append(DemoProblem(rel, f"unreadable image: {e}"))
        if wrong_mode > 3:
            problems.append(DemoProblem(f"{folder}/", f"{wrong_mode} files in total have the wrong image mode"))
    if problems or task is None or camera is None or rgb is None or depth is None:
        return None, problems
    return _Layout(
        task=task,
        camera=camera,
        rgb=tuple(rgb[n] for n in sorted(rgb)),
        depth=tuple(depth[n] for n in sorted(depth)),
        masks=None if masks is None else tuple(masks[n] for n in sorted(masks)),
        hand_keypoints=hk if hk.exists() else None,
    ), []


def _check_hand_keypoints(path: Path, n_frames: int, problems: list[DemoProblem]) -> None:
    try:
        with np.load(path) as z:
            if "keypoints" not in z:
                problems.append(DemoProblem(path.name, "needs an array 'keypoints' of shape (N, 21, 3)"))
                return
            kp = z["keypoints"]
            if kp.shape != (n_frames, 21, 3):
                problems.append(DemoProblem(path.name, f"keypoints has shape {kp.shape}; expected ({n_frames}, 21, 3)"))
            if "valid" in z and z["valid"].shape != (n_frames,):
                problems.append(DemoProblem(path.name, f"valid has shape {z['valid'].shape}; expected ({n_frames},)"))
    except (OSError, ValueError) as e:
        problems.append(DemoProblem(path.name, f"unreadable npz: {e}"))


# ----------------------------------------------------------------------------------------------
# Public API


def validate_demo(path: str | Path) -> list[DemoProblem]:
    """Every problem in the demo directory (empty list = valid); decodes every image."""
    _, problems = _inspect(Path(path), decode=True)
    return problems


def _raise(path: Path, problems: list[DemoProblem]) -> None:
    shown = "\n  ".join(str(p) for p in problems[:12])
    more = f"\n  ... and {len(problems) - 12} more" if len(problems) > 12 else ""
    raise VilError(f"demo directory {path} is not valid:\n  {shown}{more}\n"
                   "See docs/demo_format.md; `vil-app demo check DIR` lists all problems.", stage="demo")


@dataclass(frozen=True, eq=False)
class Demo:
    """A demo directory opened lazily: metadata in memory, frames decoded on demand."""

    path: Path
    task: TaskSpec
    camera: CameraSpec
    rgb_paths: tuple[Path, ...]
    depth_paths: tuple[Path, ...]
    mask_paths: tuple[Path, ...] | None = None
    hand_keypoints_path: Path | None = None

    def __len__(self) -> int:
        return len(self.rgb_paths)

    @property
    def n_frames(self) -> int:
        return len(self.rgb_paths)

    @property
    def intrinsics(self) -> Intrinsics:
        return self.camera.intrinsics

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.camera.T_world_cam.copy()

    @property
    def fps(self) -> float:
        return self.task.fps

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.task.fps

    def _index(self, i: int) -> int:
        if not -self.n_frames <= i < self.n_frames:
            raise VilError(f"demo {self.path} has {self.n_frames} frames; frame {i} does not exist")
        return i % self.n_frames

    def rgb(self, i: int) -> np.ndarray:
        """Colour frame ``i`` as uint8 (H, W, 3)."""
        p = self.rgb_paths[self._index(i)]
        try:
            with Image.open(p) as im:
                return np.asarray(im.convert("RGB"), dtype=np.uint8)
        except (OSError, ValueError) as e:
            raise VilError(f"cannot read colour frame {p}: {e}", stage="demo") from e

    def depth(self, i: int) -> np.ndarray:
        """Depth frame ``i`` as float32 metres (H, W), 0 = invalid."""
        p = self.depth_paths[self._index(i)]
        try:
            with Image.open(p) as im:
                units = np.asarray(im)
        except (OSError, ValueError) as e:
            raise VilError(f"cannot read depth frame {p}: {e}", stage="demo") from e
        if units.dtype != np.uint16 or units.ndim != 2:
            raise VilError(f"depth frame {p} must be 16-bit single channel, got {units.dtype} {units.shape}", stage="demo")
        return units.astype(np.float32) / np.float32(self.camera.depth_scale)

    def frame(self, i: int) -> DemoFrame:
        """Frame ``i`` decoded (rgb + metric depth)."""
        i = self._index(i)
        return DemoFrame(index=i, time_s=i / self.task.fps, rgb=self.rgb(i), depth=self.depth(i))

    def __iter__(self) -> Iterator[DemoFrame]:
        for i in range(self.n_frames):
            yield self.frame(i)

    def mask(self, i: int) -> np.ndarray | None:
        """Optional instance mask of frame ``i`` (int32, 0 = background), None without ``masks/``."""
        if self.mask_paths is None:
            return None
        p = self.mask_paths[self._index(i)]
        with Image.open(p) as im:
            return np.asarray(im).astype(np.int32)

    def hand_keypoints(self) -> HandKeypoints | None:
        """Optional external hand keypoints (camera frame), None without ``hand_keypoints.npz``."""
        if self.hand_keypoints_path is None:
            return None
        with np.load(self.hand_keypoints_path) as z:
            kp = np.asarray(z["keypoints"], dtype=np.float64)
            valid = np.asarray(z["valid"], dtype=bool) if "valid" in z else np.isfinite(kp).all(axis=(1, 2))
        return HandKeypoints(keypoints=kp, valid=valid)


def load_demo(path: str | Path) -> Demo:
    """Open a demo directory; checks the layout and every image header, raises VilError listing
    the problems. Frames are decoded only by ``frame(i)`` / iteration."""
    path = Path(path)
    layout, problems = _inspect(path, decode=False)
    if layout is None:
        _raise(path, problems)
    assert layout is not None
    return Demo(path=path, task=layout.task, camera=layout.camera, rgb_paths=layout.rgb, depth_paths=layout.depth,
                mask_paths=layout.masks, hand_keypoints_path=layout.hand_keypoints)


# ----------------------------------------------------------------------------------------------
# Writing (synthetic demos, converters)


def task_to_dict(task: TaskSpec) -> dict[str, Any]:
    d: dict[str, Any] = {f.name: getattr(task, f.name) for f in fields(TaskSpec)}
    d["fps"] = float(d["fps"])
    return d


def camera_to_dict(cam: CameraSpec) -> dict[str, Any]:
    return {
        "width": int(cam.width), "height": int(cam.height),
        "fx": float(cam.fx), "fy": float(cam.fy), "cx": float(cam.cx), "cy": float(cam.cy),
        "depth_scale": float(cam.depth_scale),
        "T_world_cam": [[round(float(x), 9) for x in row] for row in np.asarray(cam.T_world_cam)],
    }


def write_task(root: Path, task: TaskSpec) -> None:
    atomic_write_text(Path(root) / TASK_FILE, yaml.safe_dump(task_to_dict(task), sort_keys=False, width=1000))


def write_camera(root: Path, cam: CameraSpec) -> None:
    atomic_write_text(Path(root) / CAMERA_FILE, yaml.safe_dump(camera_to_dict(cam), sort_keys=False, default_flow_style=None))


def frame_name(i: int) -> str:
    return f"{i:0{FRAME_NAME_DIGITS}d}"


def write_frame(
    root: Path,
    i: int,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    depth_scale: float,
    rgb_format: Literal["png", "jpg"] = "jpg",
    jpeg_quality: int = 90,
) -> None:
    """Write colour and depth of frame ``i`` into ``root/rgb`` and ``root/depth``."""
    root = Path(root)
    (root / RGB_DIR).mkdir(parents=True, exist_ok=True)
    (root / DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    name = frame_name(i)
    rgb_path = root / RGB_DIR / f"{name}.{rgb_format}"
    with atomic_path(rgb_path) as tmp:
        im = Image.fromarray(np.asarray(rgb, dtype=np.uint8), mode="RGB")
        if rgb_format == "jpg":
            im.save(tmp, format="JPEG", quality=jpeg_quality, subsampling=0)
        else:
            im.save(tmp, format="PNG", compress_level=6)
    with atomic_path(root / DEPTH_DIR / f"{name}.png") as tmp:
        Image.fromarray(depth_to_uint16(depth_m, depth_scale)).save(tmp, format="PNG", compress_level=6)
