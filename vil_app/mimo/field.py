"""A trained MIMO model behind a world-frame API (metres, numpy in, numpy out).

``MimoField.encode`` centres the cloud (keeping the centre in the latent) and scales it to network
units; every query method takes world-frame points and maps them the same way, so results are
independent of where the object is and, by the Vector-Neuron construction, of how it is rotated.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh

from vil_app.config import from_dict
from vil_app.errors import VilError
from vil_app.mimo.model import Code, MimoNet, ModelConfig
from vil_app.paths import WEIGHTS_DIR

MIMO_WEIGHTS_DIR = WEIGHTS_DIR / "mimo"
THRESHOLD_KEY = "occupancy_threshold"  # in a weight file's meta: the calibrated surface level
VALIDATION_IOU_KEY = "occupancy_validation_iou"  # the IoU at that level: how far to trust the field


@dataclass(frozen=True)
class Latent:
    """Encoded cloud: network code (latent + centred scaled cloud), the cloud centre and radius (m)."""

    z: Code
    centre: np.ndarray
    radius: float


@dataclass(frozen=True)
class MiseConfig:
    """Multi-resolution iso-surface extraction (Occupancy Networks)."""

    resolution_0: int = 16  # coarse grid cells per axis
    upsampling_steps: int = 2  # each doubles the resolution near the surface
    threshold: float | None = None
    """Occupancy probability of the surface; None: the model's own, calibrated on its validation
    instances (``vil_app.mimo.calibrate``; 0.5 for a model without one)."""
    box_scale: float = 1.6  # half-size of the cube = box_scale x the cloud radius
    chunk: int = 65536


class MimoField:
    """Trained MIMO network with world-frame encode / occupancy / descriptors / reconstruction."""

    def __init__(self, net: MimoNet, category: str = "", variant: str = "", device: str = "cpu",
                 meta: dict | None = None, n_points: int = 512) -> None:
        """``n_points``: clouds are subsampled (seeded, by index) to the training cloud size, since
        the local features depend on the point density."""
        self.net = net.to(device).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.category = category
        self.variant = variant
        self.device = device
        self.scale = float(net.cfg.scale)
        self.meta = meta or {}
        self.n_points = n_points
        self.threshold = float(self.meta.get(THRESHOLD_KEY, 0.5))
        """Occupancy level of the surface that reconstructions use by default."""
        iou = self.meta.get(VALIDATION_IOU_KEY)
        self.validation_iou: float | None = None if iou is None else float(iou)
        """IoU of the occupancy at ``threshold`` on the model's validation views (None: not calibrated)."""
        # the encoder runs in float64: mean pooling of centred features cancels, and float32
        # round-off there (~1e-5) is what would dominate the equivariance error
        import copy

        self._encoder64 = copy.deepcopy(self.net.encoder).double()

    @property
    def descriptor_dim(self) -> int:
        return self.net.descriptor_dim

    def _t(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)

    def to_net(self, latent: Latent, x: np.ndarray | torch.Tensor) -> torch.Tensor:
        """World points (..., 3) -> network units (differentiable for tensors)."""
        if not isinstance(x, torch.Tensor):  # centre in float64 before the cast
            return self._t((np.asarray(x, dtype=np.float64) - latent.centre) * self.scale)
        c = torch.as_tensor(latent.centre, dtype=x.dtype, device=self.device)
        return (x - c) * self.scale

    @torch.no_grad()
    def encode(self, points_world: np.ndarray) -> Latent:
        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 16:
            raise VilError(f"MIMO needs an (N, 3) point cloud with N >= 16, got shape {p.shape}")
        if len(p) > self.n_points:  # index-based, so rotated copies pick the same points
            p = p[np.random.default_rng(0).choice(len(p), self.n_points, replace=False)]
        c = p.mean(axis=0)
        x64 = torch.as_tensor((p - c) * self.scale, dtype=torch.float64, device=self.device)[None]
        code = Code(self._encoder64(x64).float(), x64.float())
        return Latent(code, c, float(np.linalg.norm(p - c, axis=1).max()))

    @torch.no_grad()
    def occupancy(self, latent: Latent, queries: np.ndarray, chunk: int = 65536) -> np.ndarray:
        q = self.to_net(latent, queries)
        out = [torch.sigmoid(self.net(latent.z, q[None, i : i + chunk], heads=("occ",))["occ"][0])
               for i in range(0, len(q), chunk)]
        return torch.cat(out).cpu().numpy() if out else np.zeros(0, np.float32)

    @torch.no_grad()
    def predict(self, latent: Latent, queries: np.ndarray) -> dict[str, np.ndarray]:
        """All head outputs (occ as probability, sdf in metres)."""
        out = self.net(latent.z, self.to_net(latent, queries)[None])
        res = {k: v[0].cpu().numpy() for k, v in out.items()}
        res["occ"] = 1.0 / (1.0 + np.exp(-res["occ"]))
        if "sdf" in res:
            res["sdf"] = res["sdf"] / self.scale
        return res

    @torch.no_grad()
    def point_descriptors(self, latent: Latent, queries: np.ndarray, chunk: int = 16384) -> np.ndarray:
        q = self.to_net(latent, queries)
        out = [self.net.descriptor(latent.z, q[None, i : i + chunk])[0] for i in range(0, len(q), chunk)]
        return torch.cat(out).cpu().numpy()

    def pose_descriptor_t(self, latent: Latent, T: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """Differentiable: T (B, 4, 4) world poses, X (Q, 3) query points in the pose frame ->
        (B, Q, D) descriptors of the transformed queries."""
        c = torch.as_tensor(latent.centre, dtype=T.dtype, device=T.device)
        q = (torch.einsum("bij,qj->bqi", T[:, :3, :3], X) + (T[:, None, :3, 3] - c)) * self.scale
        return self.net.descriptor(latent.z.expand(q.shape[0]), q)

    @torch.no_grad()
    def pose_descriptor(self, latent: Latent, T: np.ndarray, X: np.ndarray) -> np.ndarray:
        T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4).copy()
        T[:, :3, 3] -= latent.centre  # relative to the centre in float64, then cast
        rel = Latent(latent.z, np.zeros(3), latent.radius)
        return self.pose_descriptor_t(rel, self._t(T), self._t(X)).cpu().numpy()

    def reconstruct(self, points: np.ndarray, mise: MiseConfig = MiseConfig(),
                    latent: Latent | None = None) -> trimesh.Trimesh:
        """Watertight mesh of the object in the input's world frame (MISE + marching cubes)."""
        from vil_app.mimo.reconstruct import extract_mesh

        lat = latent or self.encode(points)
        if mise.threshold is None:
            mise = dataclasses.replace(mise, threshold=self.threshold)
        return extract_mesh(lambda x: self.occupancy(lat, x, mise.chunk), lat.centre,
                            mise.box_scale * lat.radius, mise)


def complete_cloud(field: MimoField, partial_points: np.ndarray, n: int = 1500, seed: int = 0,
                   mise: MiseConfig = MiseConfig()) -> np.ndarray:
    """Points sampled on the reconstruction of a (partial) cloud: the P_r of the paper."""
    mesh = field.reconstruct(partial_points, mise)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def weights_path(category: str, variant: str) -> Path:
    return MIMO_WEIGHTS_DIR / f"{category}_{variant}.pt"


def available_weights() -> list[tuple[str, str]]:
    return sorted(tuple(p.stem.rsplit("_", 1)) for p in MIMO_WEIGHTS_DIR.glob("*.pt"))  # type: ignore[misc]


def load_field_file(path: Path, device: str = "cpu") -> MimoField:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    cfg = ck["config"]
    mcfg = from_dict(ModelConfig, cfg["model"])
    net = MimoNet(mcfg)
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["state"].items()})
    return MimoField(net, cfg["data"]["category"], mcfg.variant, device, ck.get("meta", {}),
                     n_points=int(cfg["optim"]["n_points"]))


def load_mimo(category: str, variant: str = "mimo4", device: str = "cpu") -> MimoField:
    """The shipped MIMO model of ``category`` / ``variant`` (``ndf``, ``mimo3``, ``mimo4``)."""
    path = weights_path(category, variant)
    if not path.exists():
        have = ", ".join(f"{c}/{v}" for c, v in available_weights()) or "none"
        raise VilError(f"no MIMO weights for category {category} variant {variant} (shipped: {have}); "
                       f"train with: vil-app train-mimo --category {category} --variant {variant} --ship")
    return load_field_file(path, device)
