"""``vil-app bench render``: frame time of the ray-cast RGB-D camera on a table scene.

The scene: a wood-textured table, a mug, a bowl and a bottle (procedural instances) and the
articulated human hand + forearm (``vil_app.objects.human_hand``) whose pose and finger joints
change every frame (a new mesh each frame, as in a synthetic demonstration). Timed per frame:
``render`` (scene build + ray cast + shading [+ noise]); the hand mesh generation is reported
separately. Cases: Azure Kinect NFOV 640x576 and binned 320x288, each without and with noise.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.noise import DepthNoise
from vil_app.rendering.raycast import Light, Renderer, SceneObject
from vil_app.rendering.textures import WoodTexture

TARGET_MS = 100.0


@dataclass(frozen=True)
class BenchScene:
    static_objects: tuple[SceneObject, ...]
    T_world_cam: np.ndarray
    hand_triangles: int


def table_scene(seed: int) -> tuple[BenchScene, HandPoser]:
    """The benchmark scene and a per-frame hand poser (deterministic in ``seed``)."""
    import trimesh

    from vil_app.objects import get_category

    rng = np.random.default_rng(seed)
    table = trimesh.creation.box((1.2, 0.8, 0.04))
    table.apply_translation((0.0, 0.0, -0.02))
    objs = [SceneObject("table", table, np.eye(4), texture=WoodTexture(), instance_id=1)]
    layout = (
        ("mug", (-0.18, 0.05), (200, 60, 50)),
        ("bowl", (0.12, 0.12), (60, 110, 200)),
        ("bottle", (0.22, -0.08), (50, 150, 80)),
    )
    for k, (cat, xy, color) in enumerate(layout):
        inst = get_category(cat).sample("train", int(rng.integers(0, 1000)))
        R = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        objs.append(
            SceneObject(cat, inst.mesh, make_T(R, (*xy, 0.0)), color=color, instance_id=k + 2)
        )
    T_world_cam = look_at(np.array([0.0, -0.62, 0.78]), np.array([0.0, 0.05, 0.0]))
    poser = HandPoser(seed)
    return BenchScene(tuple(objs), T_world_cam, len(poser.mesh(0).faces)), poser


class HandPoser:
    """A right hand moving over the table with changing finger joints."""

    def __init__(self, seed: int) -> None:
        from vil_app.objects.human_hand import HandModel, closed_shape, preshape

        self.model = HandModel("right")
        self.open = preshape("open")
        self.closed = closed_shape("power")
        self.rng = np.random.default_rng(seed + 1)

    def pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        s = 0.5 + 0.5 * np.sin(0.3 * i)
        # palm facing down-ish (+z of the hand frame towards the table), fingers away from the body
        R = rotvec_to_matrix(np.array([np.pi, 0.0, 0.0])) @ rotvec_to_matrix(
            np.array([0.3 * s, 0.0, 0.0])
        )
        T = make_T(R, (-0.1 + 0.2 * s, -0.15 + 0.1 * s, 0.15 + 0.05 * s))
        joints = (1.0 - s) * self.open + s * self.closed
        return T, joints

    def mesh(self, i: int):
        T, q = self.pose(i)
        return self.model.mesh(T, q)


def _time_case(
    renderer: Renderer,
    scene: BenchScene,
    poser: HandPoser,
    K: Intrinsics,
    noise: DepthNoise | None,
    frames: int,
    seed: int,
    light: Light | None = None,
) -> dict[str, Any]:
    light = light or Light()
    rng = np.random.default_rng(seed)
    render_ms: list[float] = []
    cpu_ms: list[float] = []
    hand_ms: list[float] = []
    for i in range(frames + 1):
        t0 = time.perf_counter()
        hand = SceneObject("hand", poser.mesh(i), np.eye(4), color=(224, 172, 140), instance_id=9)
        t1 = time.perf_counter()
        c1 = time.process_time()
        renderer.render(
            (*scene.static_objects, hand), K, scene.T_world_cam, noise=noise, rng=rng, light=light
        )
        t2 = time.perf_counter()
        c2 = time.process_time()
        if i > 0:  # frame 0 warms the caches (rays, meshes)
            hand_ms.append((t1 - t0) * 1e3)
            render_ms.append((t2 - t1) * 1e3)
            cpu_ms.append((c2 - c1) * 1e3)
    r = np.asarray(render_ms)
    return {
        "resolution": f"{K.width}x{K.height}",
        "noise": noise is not None,
        "shadows": light.shadows,
        "frames": frames,
        "mean_ms": float(r.mean()),
        "median_ms": float(np.median(r)),
        "min_ms": float(r.min()),
        "max_ms": float(r.max()),
        "cpu_median_ms": float(np.median(cpu_ms)),
        "hand_mesh_median_ms": float(np.median(hand_ms)),
    }


def run(out_dir: Path, quick: bool, seed: int, trials: int = 30) -> dict[str, Any]:
    """Time ``trials`` frames per case (``quick``: 3 frames) and print the table."""
    from rich.console import Console
    from rich.table import Table

    frames = 3 if quick else max(int(trials), 1)
    load_before = os.getloadavg()[0]
    scene, poser = table_scene(seed)
    renderer = Renderer()
    cases = []
    for K in (Intrinsics.azure_kinect_nfov(), Intrinsics.azure_kinect_nfov_binned()):
        for noise in (None, DepthNoise()):
            cases.append(_time_case(renderer, scene, poser, K, noise, frames, seed))
    # Extra (not part of the target): hard shadows cost a second ray cast.
    shadow_light = Light(shadows=True)
    cases.append(
        _time_case(
            renderer,
            scene,
            poser,
            Intrinsics.azure_kinect_nfov(),
            DepthNoise(),
            frames,
            seed,
            light=shadow_light,
        )
    )

    load_after = os.getloadavg()[0]
    table = Table(
        title=f"RGB-D render time per frame (table + mug + bowl + bottle + hand of "
        f"{scene.hand_triangles} triangles; ms; target {TARGET_MS:.0f} ms at 640x576)",
        caption=f"{os.cpu_count()} CPUs, load average {load_before:.1f} -> {load_after:.1f}; "
        "cpu = process CPU time per frame, all threads",
    )
    for col in ("size", "noise", "frames", "mean", "median", "min", "max", "cpu", "hand mesh"):
        table.add_column(col, justify="right")
    for c in cases:
        table.add_row(
            c["resolution"],
            ("yes" if c["noise"] else "no") + (" + shadows" if c["shadows"] else ""),
            str(c["frames"]),
            f"{c['mean_ms']:.1f}",
            f"{c['median_ms']:.1f}",
            f"{c['min_ms']:.1f}",
            f"{c['max_ms']:.1f}",
            f"{c['cpu_median_ms']:.1f}",
            f"{c['hand_mesh_median_ms']:.1f}",
        )
    Console().print(table)
    full = [c for c in cases if c["resolution"] == "640x576" and not c["shadows"]]
    worst_median = max(c["median_ms"] for c in full)
    return {
        "suite": "render",
        "seed": seed,
        "quick": quick,
        "scene_triangles": int(
            sum(len(o.mesh.faces) for o in scene.static_objects) + scene.hand_triangles
        ),
        "hand_triangles": scene.hand_triangles,
        "target_ms": TARGET_MS,
        "median_ms_640x576": worst_median,
        "meets_target": bool(worst_median < TARGET_MS),
        "cpu_count": os.cpu_count(),
        "load_average": [load_before, load_after],
        "cases": cases,
    }


SUITE = BenchSuite(
    "render", "RGB-D ray-cast camera frame time (640x576 and 320x288, with/without noise)", run
)
