"""The layered scene: P canonical person fields, their bodies, and the background.

``render`` takes rays of one frame and returns the layer-wise composite: each person's samples
are mapped to canonical space by inverse skinning, evaluated in that person's field (all
persons in one batched call), turned into opacity with VolSDF's Laplace density and coloured
by the field's albedo times the scene's light (:mod:`multiply.fields.shading`), then merged
with the other people's samples by depth and composited in front of the background.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from multiply.body.base import BodyOutput, canonical_to_posed
from multiply.deformation.nearest import NearestCache, NearestGridConfig
from multiply.deformation.skinning import DeformerConfig, InverseSkinning
from multiply.fields.background import BackgroundConfig, BackgroundField
from multiply.fields.density import LaplaceDensity, silhouette_level
from multiply.fields.encoding import BatchedMLP
from multiply.fields.person import PersonFieldConfig, PersonFields
from multiply.fields.shading import Shading, ShadingConfig
from multiply.rendering.raster import vertex_normals
from multiply.rendering.volume import (
    RenderOutput,
    composite,
    own_alpha,
    ray_box_intersect,
    stratified,
    surface_samples,
)
from multiply.training.bodies import BodyParams


@dataclass
class SamplerConfig:
    """Samples per ray and person."""

    coarse: int = 24  # stratified, no gradient: finds the surface
    fine: int = 20  # near the surface estimate
    spread: int = 8  # stratified over the whole box, with gradient
    band: float = 0.06  # metres around the surface estimate
    box_padding: float = 0.12  # metres around the posed body (clothing, hair)


@dataclass
class SceneConfig:
    """Everything that shapes the layered scene model."""

    fields: PersonFieldConfig = field(default_factory=PersonFieldConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    deformer: DeformerConfig = field(default_factory=DeformerConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    shading: ShadingConfig = field(default_factory=ShadingConfig)
    beta_init: float = 0.1
    beta_min: float = 1e-3
    # Curvature radius (m) of a typical body part for the surface level (see
    # LayeredScene.surface_level); None: the zero level set.
    silhouette_radius: float | None = 0.05


PRECISIONS: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16}


@dataclass
class FrameState:
    """Per-frame quantities shared by all rays of a step."""

    body: BodyOutput
    canonical: BodyOutput
    inverse: InverseSkinning
    box_centre: Tensor  # [P, 3]
    box_axes: Tensor  # [P, 3, 3]
    box_half: Tensor  # [P, 3]
    normals: Tensor | None = None  # [P, V, 3] posed body vertex normals (world), for shading
    frame: int | None = None  # the frame these are of (selects its appearance latent)
    pose_code: Tensor | None = None  # [P, pose_dim] the fields' pose code (None: unconditioned)


class LayeredScene(nn.Module):
    """Person fields + bodies + background for one video."""

    def __init__(
        self,
        config: SceneConfig,
        bodies: BodyParams,
        fields: PersonFields,
        background: BackgroundField,
        scene_centre: Tensor,
    ) -> None:
        super().__init__()
        self.config = config
        self.bodies = bodies
        self.fields = fields
        self.background = background
        self.density = LaplaceDensity(config.beta_init, config.beta_min)
        self.shading = Shading(config.shading)
        self.register_buffer("scene_centre", scene_centre.float())
        self.nearest = NearestCache(NearestGridConfig(padding=config.deformer.cutoff + 0.02))

    def surface_level(self) -> float:
        """The SDF level of the surface this scene renders: where a grazing ray is half opaque
        (:func:`multiply.fields.density.silhouette_level` at the current beta). Meshes are
        extracted, and people kept apart, at this level rather than at 0."""
        r = self.config.silhouette_radius
        return silhouette_level(float(self.density.beta.detach()), r) if r else 0.0

    @contextmanager
    def decoder_precision(self, name: str) -> Iterator[None]:
        """Run every field decoder (person SDF / colour, background) in ``name`` precision
        inside the block: "fp32", or "bf16" (hidden layers in bfloat16, see
        :class:`multiply.fields.encoding.BatchedMLP`). Only the decoders: skinning, ray
        geometry, feature lookups and compositing need float32 (a bfloat16 point 2 m from the
        origin is only good to 8 mm)."""
        if name not in PRECISIONS:
            raise ValueError(f"unknown precision {name!r}; use one of {', '.join(PRECISIONS)}")
        mlps = [m for m in self.modules() if isinstance(m, BatchedMLP)]
        saved = [m.compute_dtype for m in mlps]
        for m in mlps:
            m.compute_dtype = PRECISIONS[name]
        try:
            yield
        finally:
            for m, dtype in zip(mlps, saved, strict=True):
                m.compute_dtype = dtype

    def frame_state(self, frame: int) -> FrameState:
        body = self.bodies.posed(frame)
        canon = self.bodies.canonical()
        transforms = canonical_to_posed(canon, body)
        lookups = [self.nearest.get(frame, p, body.vertices[p]) for p in range(body.vertices.shape[0])]
        inverse = InverseSkinning(
            body.vertices, self.bodies.body.skinning_weights, transforms, self.config.deformer.cutoff, lookups
        )
        with torch.no_grad():
            axes = body.transforms[:, 0, :3, :3]  # root orientation
            local = torch.einsum("pji,pvj->pvi", axes, body.vertices - body.joints[:, :1])
            pad = self.config.sampler.box_padding
            lo, hi = local.amin(1) - pad, local.amax(1) + pad
            centre = body.joints[:, 0] + torch.einsum("pij,pj->pi", axes, (lo + hi) / 2)
        normals = self.body_normals(body.vertices) if self.shading.enabled else None
        return FrameState(body, canon, inverse, centre, axes, (hi - lo) / 2, normals, frame, self.pose_code(frame))

    def pose_code(self, frame: int) -> Tensor | None:
        """The fields' pose code [P, pose_dim] of one frame's bodies (None when unconditioned).

        The pose enters detached: rendering moves a pose only through skinning, so the code
        cannot explain a misplaced limb away as a pose-dependent change of shape."""
        if not self.fields.config.pose_dim:
            return None
        canonical = self.bodies.body.canonical_pose().to(self.bodies.pose)
        return self.fields.pose_code((self.bodies.pose[frame] - canonical).detach()[:, 1:])

    def body_normals(self, vertices: Tensor) -> Tensor:
        """Unit vertex normals [B, V, 3] of posed bodies [B, V, 3] (differentiable in the pose)."""
        faces = self.bodies.body.faces.to(vertices.device)
        return torch.stack([vertex_normals(v, faces) for v in vertices])

    def _query(
        self, state: FrameState, origins: Tensor, dirs: Tensor, t: Tensor, hit: Tensor, colour: bool
    ) -> tuple[Tensor, Tensor | None, Tensor]:
        """Evaluate every person's field at its samples t [R, P, S] -> sdf, rgb, valid.

        With shading on, ``rgb`` is the field's albedo times the scene's light on the normal
        of the sample's nearest posed body vertex."""
        R, P, S = t.shape
        shade = colour and state.normals is not None
        canon, valid, counts, normals = [], [], [], []
        for p in range(P):
            rays = hit[:, p].nonzero()[:, 0]
            pts = origins[rays, None] + t[rays, p, :, None] * dirs[rays, None]
            x, ok, idx = state.inverse.map(pts.reshape(-1, 3), p)
            canon.append(x)
            valid.append(ok)
            counts.append(rays)
            if shade:
                normals.append(state.normals[p][idx])
        padded = pad_batch(canon)
        if colour:
            out = self.fields(padded, state.frame, state.pose_code)
            sdf_p, rgb_p = out.sdf, out.rgb
            if shade:
                rgb_p = rgb_p * self.shading(pad_batch(normals))
        else:
            sdf_p, rgb_p = self.fields.sdf(padded, state.pose_code), None
        sdf = torch.full((R, P, S), 1.0, dtype=t.dtype, device=t.device)
        ok_all = torch.zeros((R, P, S), dtype=torch.bool, device=t.device)
        rgb = torch.zeros((R, P, S, 3), dtype=t.dtype, device=t.device) if colour else None
        for p, rays in enumerate(counts):
            n = len(canon[p])
            sdf = _put(sdf, rays, p, sdf_p[p, :n].reshape(-1, S))
            ok_all[rays, p] = valid[p].reshape(-1, S)
            if colour:
                rgb = _put(rgb, rays, p, rgb_p[p, :n].reshape(-1, S, 3))
        return sdf, rgb, ok_all

    def render(
        self, frame: int, origins: Tensor, dirs: Tensor, state: FrameState | None = None,
        generator: torch.Generator | None = None,
    ) -> RenderOutput:
        """Render rays [R, 3] (world) of one frame; ``generator`` drives the sample jitter."""
        cfg = self.config.sampler
        state = state or self.frame_state(frame)
        t_near, t_far, hit = ray_box_intersect(origins, dirs, state.box_centre, state.box_axes, state.box_half)
        with torch.no_grad():
            t_c = stratified(t_near, t_far, cfg.coarse, self.training, generator)
            sdf_c, _, ok_c = self._query(state, origins, dirs, t_c, hit, colour=False)
            sdf_c = torch.where(ok_c, sdf_c, torch.ones_like(sdf_c))
            t = surface_samples(t_c, sdf_c, t_near, t_far, cfg.band, cfg.fine, cfg.spread, self.training, generator)
        sdf, rgb, ok = self._query(state, origins, dirs, t, hit, colour=True)
        sigma = self.density(sdf) * ok
        alpha = own_alpha(t, sigma)
        t = torch.where(hit[..., None], t, torch.full_like(t, float("inf")))
        frame_idx = torch.full((origins.shape[0],), frame, dtype=torch.long, device=origins.device)
        bg = self.background(origins - self.scene_centre, dirs, frame_idx)
        return composite(t, alpha, rgb, bg)


def pad_batch(rows: list[Tensor]) -> Tensor:
    """Per-person point lists [N_p, C] -> one zero-padded batch [P, max N_p (at least 1), C]."""
    n_max = max(1, max(len(x) for x in rows))
    out = rows[0].new_zeros(len(rows), n_max, rows[0].shape[-1])
    for p, x in enumerate(rows):
        out[p, : len(x)] = x
    return out


def _put(target: Tensor, rays: Tensor, person: int, values: Tensor) -> Tensor:
    """Differentiable ``target[rays, person] = values`` (out of place)."""
    index = torch.zeros(target.shape[:2], dtype=torch.bool, device=target.device)
    index[rays, person] = True
    full = torch.zeros_like(target)
    full = full.index_put((rays, torch.full_like(rays, person)), values)
    mask = index.reshape(*index.shape, *([1] * (target.dim() - 2)))
    return torch.where(mask, full, target)
