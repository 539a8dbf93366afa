"""Assemble a :class:`LayeredScene` for a clip from its data and a body model.

Per person: the canonical body mesh (shape from the initialisation) gives the body SDF grid
the field is a residual over, and the canonical box the field covers. The scene centre and the
background sphere come from the initial bodies and the cameras: the sphere must contain every
camera and every person.
"""

from __future__ import annotations

import torch
import trimesh

from multiply.body.base import BodyModel, canonical_body
from multiply.body.sdf import GridSDF, SDFGridConfig
from multiply.fields.background import BackgroundField
from multiply.fields.person import PersonFields
from multiply.training.bodies import BodyParams
from multiply.training.data import SceneData
from multiply.training.model import LayeredScene, SceneConfig


def canonical_meshes(body: BodyModel, shape: torch.Tensor) -> list[trimesh.Trimesh]:
    """Canonical body meshes, one per row of ``shape``."""
    with torch.no_grad():
        out = canonical_body(body, shape.float())
    faces = body.faces.cpu().numpy()
    return [trimesh.Trimesh(v.cpu().numpy(), faces, process=False) for v in out.vertices]


def build_scene(
    data: SceneData, body: BodyModel, config: SceneConfig, device: torch.device, sdf_resolution: int = 64
) -> LayeredScene:
    """Create the scene model on ``device`` with fields initialised at the body shapes."""
    meshes = canonical_meshes(body, data.init.shape)
    body_sdf = GridSDF.from_meshes(meshes, SDFGridConfig(resolution=sdf_resolution))
    pad = config.sampler.box_padding + 0.05
    lower = torch.stack([torch.tensor(m.bounds[0]).float() for m in meshes]) - pad
    upper = torch.stack([torch.tensor(m.bounds[1]).float() for m in meshes]) + pad
    fields = PersonFields(config.fields, body_sdf, lower, upper, frames=data.frames, joints=data.init.pose.shape[2])
    bodies = BodyParams(body, data.init)
    centre = data.init.translation.reshape(-1, 3).float().mean(0)
    cam_centres = data.cameras.center.reshape(-1, 3)
    radius = float(((cam_centres - centre).norm(dim=-1).max() + 2.0).clamp_min(4.0))
    bounds = _view_bounds(data, centre, radius)
    background = BackgroundField(config.background, radius, data.frames, bounds)
    scene = LayeredScene(config, bodies, fields, background, centre)
    return scene.to(device)


def _view_bounds(data: SceneData, centre: torch.Tensor, radius: float) -> torch.Tensor:
    """Direction window the cameras see on the background sphere (corner and edge rays)."""
    W, H = data.width, data.height
    xs = torch.linspace(0, W, 9)
    ys = torch.linspace(0, H, 9)
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    pixels = torch.stack([gx.flatten(), gy.flatten()], -1)
    origins, dirs = [], []
    for f in range(data.frames):
        o, d = data.cameras[f].pixel_rays(pixels)
        origins.append(o)
        dirs.append(d)
    return BackgroundField.view_bounds_for(torch.cat(origins) - centre, torch.cat(dirs), radius)
