"""Canonical person fields: SDF as a residual over the body SDF, and colour, batched over persons.

Each person ``p`` owns a field over its canonical box (the canonical body's bounds plus padding).
``sdf(x) = body_sdf_p(x) + r_p(x)`` where the residual ``r_p`` starts at zero, so training
starts from the body shape and the field only has to learn clothing, hair and shape error.
Two encodings are offered: ``triplane`` (default, fast) and ``mlp`` (the paper's 8x256 MLP with
Fourier features and a skip at layer 4, kept as the reference configuration).

Two optional per-frame conditionings (both off by default):

* **pose code** (``pose_dim``): a per-person linear map of the body pose, relative to the
  canonical pose (root excluded), to a few numbers fed to the SDF decoder, for pose-dependent
  clothing deformation (V2A and MultiPly condition their SDF on the SMPL pose). No bias, so the
  canonical pose has code 0 and the canonical mesh is extracted at code 0.
* **appearance latent** (``appearance_dim``): a learned vector per frame fed to the colour
  decoder, for lighting that changes over the clip; exports use the mean over frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from multiply.body.sdf import GridSDF
from multiply.fields.encoding import BatchedMLP, Fourier, TriPlane


@dataclass
class PersonFieldConfig:
    """Architecture of the per-person canonical fields."""

    kind: str = "triplane"  # "triplane" (fast default) or "mlp" (the paper's reference field)
    channels: int = 16  # tri-plane feature channels
    resolution: int = 128  # tri-plane resolution per axis
    hidden: int = 64  # decoder width (triplane); the mlp reference uses 256
    layers: int = 2  # decoder hidden layers (triplane); the mlp reference uses 8
    mlp_frequencies: int = 6  # Fourier frequencies of the mlp reference
    appearance_dim: int = 0  # per-frame appearance latent for lighting changes (0: off)
    pose_dim: int = 0  # low-dimensional pose code fed to the SDF decoder (0: off)
    residual_scale: float = 0.1  # metres; bounds the residual via tanh so early steps stay sane


@dataclass
class FieldOutput:
    """Field values at canonical points, batched over persons."""

    sdf: Tensor  # [P, N]
    rgb: Tensor  # [P, N, 3] in [0, 1]


class PersonFields(nn.Module):
    """SDF and colour fields of ``P`` people in their canonical spaces."""

    def __init__(
        self,
        config: PersonFieldConfig,
        body_sdf: GridSDF,
        box_lower: Tensor,
        box_upper: Tensor,
        frames: int = 1,
        joints: int = 0,
    ) -> None:
        super().__init__()
        self.config = config
        self.body_sdf = body_sdf
        self.register_buffer("box_lower", box_lower)  # [P, 3]
        self.register_buffer("box_upper", box_upper)  # [P, 3]
        P = box_lower.shape[0]
        self.persons = P
        code = config.pose_dim
        if code:
            if joints < 2:
                raise ValueError("pose_dim > 0 needs the body's joint count (joints >= 2)")
            n_in = (joints - 1) * 3
            self.pose_map = nn.Parameter(torch.randn(P, n_in, code) / n_in**0.5)
        if config.kind == "triplane":
            self.encoding = TriPlane(P, config.channels, config.resolution)
            feat_dim = self.encoding.out_dim + 3 + code
            self.geometry = BatchedMLP(P, feat_dim, config.hidden, config.layers, 1 + 16)
            colour_in = 16 + config.channels
        elif config.kind == "mlp":
            self.encoding = Fourier(config.mlp_frequencies)
            self.geometry = BatchedMLP(
                P, self.encoding.out_dim + code, 256, 8, 1 + 256, activation="softplus", skip=4
            )
            colour_in = 256
        else:
            raise ValueError(f"unknown field kind {config.kind!r}")
        self.geometry.zero_last()
        self.colour = BatchedMLP(P, colour_in + config.appearance_dim, config.hidden, 2, 3)
        if config.appearance_dim:
            self.appearance = nn.Parameter(torch.zeros(frames, config.appearance_dim))

    def normalise(self, x: Tensor) -> Tensor:
        """Canonical points [P, N, 3] -> box coordinates in [-1, 1]."""
        lo, hi = self.box_lower[:, None], self.box_upper[:, None]
        return (x - lo) / (hi - lo) * 2.0 - 1.0

    def pose_code(self, pose_offset: Tensor) -> Tensor | None:
        """Pose code [P, pose_dim] of body poses relative to the canonical pose, root row
        excluded ([P, J - 1, 3] axis-angle differences); None when ``pose_dim`` is 0."""
        if not self.config.pose_dim:
            return None
        return torch.einsum("pi,pid->pd", pose_offset.reshape(self.persons, -1), self.pose_map)

    def _with_code(self, inputs: Tensor, code: Tensor | None) -> Tensor:
        """Append the pose code (zeros, the canonical pose, when None) to decoder inputs [P, N, C]."""
        if not self.config.pose_dim:
            return inputs
        P, N, _ = inputs.shape
        if code is None:
            code = inputs.new_zeros(P, self.config.pose_dim)
        return torch.cat([inputs, code[:, None].expand(P, N, -1).to(inputs)], dim=-1)

    def _geometry(self, x: Tensor, code: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        u = self.normalise(x)
        if self.config.kind == "triplane":
            enc = self.encoding(u)
            h = self.geometry(self._with_code(torch.cat([enc, u], dim=-1), code))
        else:
            enc = None
            h = self.geometry(self._with_code(self.encoding(u), code))
        residual = self.config.residual_scale * torch.tanh(h[..., 0] / self.config.residual_scale)
        return self.body_sdf(x) + residual, h[..., 1:], enc

    def sdf(self, x: Tensor, code: Tensor | None = None) -> Tensor:
        """Signed distance [P, N] at canonical points [P, N, 3] under pose code ``code``
        ([P, pose_dim]; None: the canonical pose)."""
        return self._geometry(x, code)[0]

    def forward(self, x: Tensor, frame: int | None = None, code: Tensor | None = None) -> FieldOutput:
        """SDF and colour at canonical points x [P, N, 3] in ``frame`` (its appearance latent;
        None: the mean latent) under pose code ``code`` (None: the canonical pose)."""
        sdf, geo_feat, enc = self._geometry(x, code)
        parts = [geo_feat] if enc is None else [geo_feat, enc]
        if self.config.appearance_dim:
            latent = self.appearance.mean(0) if frame is None else self.appearance[frame]
            parts.append(latent.expand(*sdf.shape, -1))
        rgb = torch.sigmoid(self.colour(torch.cat(parts, dim=-1)))
        return FieldOutput(sdf=sdf, rgb=rgb)

    def sdf_gradient(self, x: Tensor, eps: float = 2e-3, code: Tensor | None = None) -> Tensor:
        """Central finite-difference gradient of the SDF [P, N, 3] (cheaper than double backward)."""
        P, N, _ = x.shape
        offsets = torch.eye(3, dtype=x.dtype, device=x.device) * eps
        pts = torch.cat([x[:, :, None] + offsets, x[:, :, None] - offsets], dim=2)  # [P,N,6,3]
        vals = self.sdf(pts.reshape(P, N * 6, 3), code).reshape(P, N, 6)
        return (vals[..., :3] - vals[..., 3:]) / (2 * eps)
