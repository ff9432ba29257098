"""MIMO network: Vector-Neuron PointNet encoder + rotation-invariant multi-branch decoder.

Encoder (SO(3)-equivariant; translation removed by centring outside): k-NN edge features
[x_j - x_i, x_i, x_j x x_i] -> VN linear + leaky ReLU -> mean over neighbours -> VN ResNet blocks
with global-mean concatenation -> mean over points -> latent Z (C x 3).
Decoder input per query x (invariant): [|x|^2, <Z_m, x>, <Z_m, (W Z)_m>] (2C + 1 values),
shared ResNet-FC blocks, then one head per feature. The point descriptor concatenates the
activations on the path to the descriptor heads (ESCF + CDD for mimo4, SCF for mimo3, occupancy
for ndf), L2-normalised.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from vil_app.errors import VilError
from vil_app.registry import Registry

EPS = 1e-6


@dataclass(frozen=True)
class HeadSpec:
    """One decoder branch: name, output size, output activation, loss kind."""

    name: str
    out_dim: int
    activation: str  # "sigmoid_logit" | "linear" | "tanh"
    loss: str  # "bce" | "l1_clamped" | "l1"


@dataclass(frozen=True)
class VariantSpec:
    """A MIMO variant: its heads and which of them form the point descriptor."""

    name: str
    heads: tuple[HeadSpec, ...]
    descriptor_heads: tuple[str, ...]


VARIANTS: Registry[VariantSpec] = Registry("MIMO variant")


def _variant(spec: VariantSpec) -> VariantSpec:
    VARIANTS.add(spec.name, spec)
    return spec


OCC = HeadSpec("occ", 1, "sigmoid_logit", "bce")
SDF = HeadSpec("sdf", 1, "linear", "l1_clamped")
_variant(VariantSpec("ndf", (OCC,), ("occ",)))
_variant(VariantSpec("mimo3", (OCC, SDF, HeadSpec("scf", 5, "linear", "l1")), ("scf",)))
_variant(VariantSpec(
    "mimo4",
    (OCC, SDF, HeadSpec("escf", 16, "linear", "l1"), HeadSpec("cdd", 1, "tanh", "l1")),
    ("escf", "cdd"),
))


@dataclass(frozen=True)
class ModelConfig:
    """Network sizes (defaults sized for CPU training and inference)."""

    variant: str = "mimo4"
    hidden_enc: int = 32  # VN channels in the encoder
    latent: int = 64  # VN channels of the latent Z
    enc_blocks: int = 2  # VN ResNet blocks with global-mean concat
    knn: int = 8  # neighbours for the edge features
    hidden_dec: int = 128  # decoder width
    shared_blocks: int = 2
    head_blocks: int = 1
    scale: float = 20.0  # metres -> network units (a mug's radius becomes ~1)
    escf_lmax: int = 3  # ESCF degrees 0..lmax -> (lmax+1)^2 coefficients (mimo4 head size)
    scf_degrees: int = 5  # SCF power-spectrum degrees (mimo3 head size)
    sdf_clamp: float = 0.5  # network units (2.5 cm at scale 20)
    fourier: int = 4  # sin/cos frequencies 2^0..2^(F-1) of the invariant query features (0 = off)
    local_k: int = 8  # nearest input points per query for the local invariant features (0 = off)
    # where the local features enter: "trunk" (decoder input; every activation, so every
    # descriptor, then depends on which points were sampled) or "heads" (added to the input of
    # the occupancy and SDF heads only; the descriptor is taken from the global trunk and the
    # ESCF/CDD/SCF heads, so it is a smooth function of the query and the latent)
    local_to: str = "trunk"


class VNLinear(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.map = nn.Linear(c_in, c_out, bias=False)
        # variance-preserving init: VN stacks with the default init shrink vectors towards zero
        nn.init.normal_(self.map.weight, std=(2.0 / c_in) ** 0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., C, 3)
        return self.map(x.transpose(-1, -2)).transpose(-1, -2)


class VNLeakyReLU(nn.Module):
    """Vector-neuron leaky ReLU with a learnt direction per channel."""

    def __init__(self, c: int, slope: float = 0.2) -> None:
        super().__init__()
        self.dir = VNLinear(c, c)
        self.slope = slope

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = self.dir(x)
        dot = (x * d).sum(-1, keepdim=True)
        dsq = (d * d).sum(-1, keepdim=True)
        proj = x - (dot / (dsq + EPS)) * d
        return self.slope * x + (1 - self.slope) * torch.where(dot >= 0, x, proj)


class VNLinearReLU(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.lin = VNLinear(c_in, c_out)
        self.act = VNLeakyReLU(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.lin(x))


class VNResBlock(nn.Module):
    """VN block on [x, mean_points(x)] with a residual connection."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.l1 = VNLinearReLU(2 * c, c)
        self.l2 = VNLinear(c, c)
        self.act = VNLeakyReLU(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, C, 3)
        g = x.mean(dim=1, keepdim=True).expand_as(x)
        return self.act(x + self.l2(self.l1(torch.cat([x, g], dim=2))))


class VNEncoder(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.k = cfg.knn
        self.edge = VNLinearReLU(3, cfg.hidden_enc)
        self.blocks = nn.ModuleList(VNResBlock(cfg.hidden_enc) for _ in range(cfg.enc_blocks))
        self.out = VNLinear(2 * cfg.hidden_enc, cfg.latent)

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        """``pts`` (B, N, 3), centred and scaled -> latent (B, C, 3)."""
        B, N, _ = pts.shape
        k = min(self.k, N)
        with torch.no_grad():
            # rank in float64 so rotated inputs pick the same neighbours (float32 ties would flip)
            pd = pts.double()
            idx = torch.cdist(pd, pd, compute_mode="donot_use_mm_for_euclid_dist").topk(k, dim=-1, largest=False).indices
        nb = torch.gather(pts.unsqueeze(1).expand(B, N, N, 3), 2, idx.unsqueeze(-1).expand(B, N, k, 3))
        xi = pts.unsqueeze(2).expand_as(nb)
        feat = torch.stack([nb - xi, xi, torch.cross(nb, xi, dim=-1)], dim=3)  # (B, N, k, 3, 3)
        h = self.edge(feat).mean(dim=2)  # (B, N, C, 3)
        for blk in self.blocks:
            h = blk(h)
        g = h.mean(dim=1, keepdim=True).expand_as(h)
        return self.out(torch.cat([h, g], dim=2)).mean(dim=1)


class ResFC(nn.Module):
    def __init__(self, d: int) -> None:
        super().__init__()
        self.fc0 = nn.Linear(d, d)
        self.fc1 = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc1(F.relu(self.fc0(F.relu(x))))


def _unit_rms(z: torch.Tensor) -> torch.Tensor:
    """The latent (B, C, 3) divided by its RMS channel norm (a rotation-invariant scalar)."""
    return z / (z.pow(2).sum(-1).mean(-1).sqrt()[:, None, None] + EPS)


class Code(NamedTuple):
    """What the decoder conditions on: the latent ``z`` (B, C, 3) and the (centred, scaled) input
    cloud ``pts`` (B, N, 3) for the local features."""

    z: torch.Tensor
    pts: torch.Tensor

    def expand(self, b: int) -> "Code":
        return Code(self.z.expand(b, -1, -1), self.pts.expand(b, -1, -1))


class MimoNet(nn.Module):
    """Encoder + invariant multi-branch decoder. Units: network units (centred, x scale)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.spec = VARIANTS.get(cfg.variant)
        self.encoder = VNEncoder(cfg)
        self.z_dir = VNLinear(cfg.latent, cfg.latent)
        d_in = self.input_dim
        H = cfg.hidden_dec
        self.fc_in = nn.Linear(d_in, H)
        self.shared = nn.ModuleList(ResFC(H) for _ in range(cfg.shared_blocks))
        self.heads = nn.ModuleDict()
        self.head_out = nn.ModuleDict()
        self.local_in = nn.ModuleDict()
        for h in self.spec.heads:
            self.heads[h.name] = nn.ModuleList(ResFC(H) for _ in range(cfg.head_blocks))
            self.head_out[h.name] = nn.Linear(H, h.out_dim)
            if h.name in self.local_heads:
                self.local_in[h.name] = nn.Linear(self.local_dim, H)
        # Kendall et al. 2018: s_i = log sigma_i^2, one per branch, initialised to 0
        self.log_vars = nn.Parameter(torch.zeros(len(self.spec.heads)))

    @property
    def local_heads(self) -> tuple[str, ...]:
        """Heads that receive the local features directly (``local_to == "heads"``)."""
        if self.cfg.local_to not in ("trunk", "heads"):
            raise VilError(f"model.local_to must be 'trunk' or 'heads', got {self.cfg.local_to!r}")
        if self.cfg.local_to != "heads" or not self.cfg.local_k:
            return ()
        return tuple(h.name for h in self.spec.heads if h.name in ("occ", "sdf"))

    @property
    def local_dim(self) -> int:
        c = self.cfg
        return (c.latent + 1 + c.local_k) if c.local_k else 0

    @property
    def input_dim(self) -> int:
        c = self.cfg
        local = self.local_dim if c.local_to == "trunk" else 0
        return 2 * c.latent + 1 + 2 * c.fourier * (c.latent + 1) + local

    @property
    def descriptor_head_names(self) -> tuple[str, ...]:
        """Heads whose activations join the descriptor (never one fed by the local features)."""
        return tuple(n for n in self.spec.descriptor_heads if n not in self.local_heads)

    @property
    def descriptor_dim(self) -> int:
        H = self.cfg.hidden_dec
        d_in = self.input_dim
        return d_in + H * (1 + self.cfg.shared_blocks) + H * self.cfg.head_blocks * len(self.descriptor_head_names)

    def encode(self, pts: torch.Tensor) -> Code:
        return Code(self.encoder(pts), pts)

    def invariant_input(self, z: torch.Tensor, q: torch.Tensor, pts: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, C, 3), q (B, M, 3), input cloud pts (B, N, 3) -> (B, M, D_in).

        Global part (NDF): [|x|^2, <Z_m, x>, <Z_m, (W Z)_m>], plus sin/cos of |x| and the
        projections. Projections use Z divided by its RMS channel norm (a rotation-invariant
        scalar), so they live on the scale of the query and the frequencies are meaningful.
        Local part: the mean offset d from x to its k nearest input points projected on the
        normalised latent directions, |d|, and the sorted k distances. All rotation invariant."""
        zd = self.z_dir(z)
        zz = (z * zd).sum(-1)  # (B, C)
        zn = _unit_rms(z)
        qz = torch.einsum("bmi,bci->bmc", q, zn)
        qn = (q * q).sum(-1, keepdim=True).sqrt()
        feats = [qn * qn, qz, zz.unsqueeze(1).expand(-1, q.shape[1], -1)]
        if self.cfg.fourier:
            base = torch.cat([qn, qz], dim=-1)
            for k in range(self.cfg.fourier):
                feats += [torch.sin(base * (torch.pi * 2**k)), torch.cos(base * (torch.pi * 2**k))]
        if self.cfg.local_k and self.cfg.local_to == "trunk":
            feats.append(self.local_features(z, q, pts))
        return torch.cat(feats, dim=-1)

    def local_features(self, z: torch.Tensor, q: torch.Tensor, pts: torch.Tensor | None) -> torch.Tensor:
        """(B, M, local_dim): the mean offset d from x to its k nearest input points projected on
        the normalised latent directions, |d|, and the sorted k distances (rotation invariant)."""
        if pts is None:
            raise ValueError("local features need the input cloud")
        zn = _unit_rms(z)
        k = min(self.cfg.local_k, pts.shape[1])
        with torch.no_grad():
            idx = torch.cdist(q.detach().double(), pts.double(), compute_mode="donot_use_mm_for_euclid_dist") \
                .topk(k, dim=-1, largest=False).indices  # (B, M, k), nearest first
        nb = torch.gather(pts, 1, idx.reshape(idx.shape[0], -1, 1).expand(-1, -1, 3)).reshape(*idx.shape, 3)
        dist = (nb - q.unsqueeze(2)).norm(dim=-1)
        if k < self.cfg.local_k:  # fewer input points than k: pad with the farthest distance
            dist = torch.cat([dist, dist[..., -1:].expand(-1, -1, self.cfg.local_k - k)], dim=-1)
        d = nb.mean(dim=2) - q
        return torch.cat([torch.einsum("bmi,bci->bmc", d, zn), d.norm(dim=-1, keepdim=True), dist], dim=-1)

    def trunk(self, code: Code, q: torch.Tensor, acts: list[torch.Tensor] | None = None) -> torch.Tensor:
        x = self.invariant_input(code.z, q, code.pts)
        if acts is not None:
            acts.append(x)
        h = self.fc_in(x)
        if acts is not None:
            acts.append(h)
        for blk in self.shared:
            h = blk(h)
            if acts is not None:
                acts.append(h)
        return h

    def head(self, name: str, h: torch.Tensor, acts: list[torch.Tensor] | None = None,
             local: torch.Tensor | None = None) -> torch.Tensor:
        if name in self.local_in:
            if local is None:
                raise ValueError(f"head {name} needs the local features")
            h = h + self.local_in[name](local)
        for blk in self.heads[name]:
            h = blk(h)
            if acts is not None:
                acts.append(h)
        return self.head_out[name](F.relu(h))

    def forward(self, code: Code, q: torch.Tensor, heads: tuple[str, ...] | None = None) -> dict[str, torch.Tensor]:
        """Raw head outputs (occ as logits, cdd after tanh)."""
        h = self.trunk(code, q)
        want = [s for s in self.spec.heads if heads is None or s.name in heads]
        local = self.local_features(code.z, q, code.pts) if any(s.name in self.local_in for s in want) else None
        out = {}
        for spec in want:
            y = self.head(spec.name, h, local=local)
            if spec.activation == "tanh":
                y = torch.tanh(y)
            out[spec.name] = y.squeeze(-1) if spec.out_dim == 1 else y
        return out

    def descriptor(self, code: Code, q: torch.Tensor) -> torch.Tensor:
        """L2-normalised concatenated activations (B, M, D)."""
        acts: list[torch.Tensor] = []
        h = self.trunk(code, q, acts)
        for name in self.descriptor_head_names:
            self.head(name, h, acts)
        d = torch.cat(acts, dim=-1)
        return d * torch.rsqrt(d.pow(2).sum(-1, keepdim=True) + 1e-12)

    def losses(self, code: Code, q: torch.Tensor, targets: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-branch losses and the Kendall-weighted total under key ``total``."""
        pred = self.forward(code, q)
        out: dict[str, torch.Tensor] = {}
        total = torch.zeros((), device=q.device)
        c = self.cfg.sdf_clamp
        for i, spec in enumerate(self.spec.heads):
            p, t = pred[spec.name], targets[spec.name]
            if spec.loss == "bce":
                li = F.binary_cross_entropy_with_logits(p, t)
            elif spec.loss == "l1_clamped":
                li = (p.clamp(-c, c) - t.clamp(-c, c)).abs().mean()
            else:
                li = (p - t).abs().mean()
            out[spec.name] = li
            total = total + torch.exp(-self.log_vars[i]) * li + self.log_vars[i]
        out["total"] = total
        return out
