"""Export a trained scene: canonical and posed meshes, poses, instance masks and renders.

Layout under the output directory (see docs/outputs.md):
``people/<id>/canonical.glb``, ``people/<id>/posed.npz`` (faces, per-frame vertices, colours),
``people/<id>/posed/<frame>.glb`` (on request), ``scene.glb``, ``poses.npz``,
``mesh_masks/<frame>.png`` (instance ids of the rasterised meshes, 0 background, p+1 person
p), ``masks/<frame>.png`` (the run's instance masks: the segmenter's, prompted by the exported
meshes, when the run segments; otherwise the mesh masks) and ``renders/<frame>.png``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh

from multiply.deformation.skinning import forward_skin_points, nearest_vertices
from multiply.export.marching import ExtractConfig, extract_sdf_grids, grid_to_mesh
from multiply.export.writer import write_glb, write_png, write_scene_glb
from multiply.rendering.raster import rasterize
from multiply.training.data import RaySampler, SceneData
from multiply.training.model import LayeredScene, pad_batch


@dataclass
class PersonMesh:
    """One person's extracted mesh: canonical vertices, faces, colours, posed vertices per frame."""

    id: str
    canonical: np.ndarray  # [V, 3]
    faces: np.ndarray  # [Fc, 3]
    colors: np.ndarray  # [V, 3] uint8 albedo (the colour field)
    posed: np.ndarray  # [F, V, 3] world
    shaded: np.ndarray | None = None  # [F, V, 3] uint8: albedo under the scene's light per frame

    def frame_colors(self, index: int) -> np.ndarray:
        """[V, 3] uint8 colours as the video shows the person in frame row ``index``."""
        return self.colors if self.shaded is None else self.shaded[index]


@torch.no_grad()
def extract_people(scene: LayeredScene, cfg: ExtractConfig, person_ids: list[str]) -> list[PersonMesh]:
    """Marching cubes per person, colours from the colour field, posed by forward skinning.

    With the scene's shading on, ``colors`` is the albedo and ``shaded`` the per-frame colours
    under the learned light, each vertex lit along the normal of its nearest body vertex (the
    normal the vertex's samples were shaded with in training). With a per-frame appearance
    latent, ``colors`` uses the mean latent and ``shaded`` each frame's own. With a pose code,
    the canonical mesh is the code-0 (canonical pose) surface and each frame's copy is moved
    onto that frame's surface before skinning (:func:`pose_corrected`)."""
    f = scene.fields
    grids = extract_sdf_grids(f.sdf, f.box_lower, f.box_upper, cfg).cpu().numpy()
    level = scene.surface_level()
    meshes = [grid_to_mesh(g, lo, hi, level=level) for g, lo, hi in zip(grids, f.box_lower.cpu().numpy(), f.box_upper.cpu().numpy(), strict=True)]
    bodies = scene.bodies
    canon = bodies.canonical()
    F = bodies.frames
    transforms = bodies.canonical_to_posed_all()
    body_normals = None
    if scene.shading.enabled:
        posed_bodies = bodies.posed_all().vertices.reshape(F, bodies.persons, -1, 3)
        body_normals = torch.stack([scene.body_normals(posed_bodies[:, p]) for p in range(bodies.persons)], 1)
    people = []
    device = scene.scene_centre.device
    all_verts = [torch.from_numpy(np.asarray(m.vertices)).float().to(device).reshape(-1, 3) for m in meshes]
    corrected = pose_corrected(scene, all_verts, level) if f.config.pose_dim else None
    for p, mesh in enumerate(meshes):
        verts = all_verts[p]
        if len(verts) == 0:
            people.append(PersonMesh(person_ids[p], np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 3), np.uint8), np.zeros((F, 0, 3))))
            continue
        colours = _colours(scene, verts, p)
        per_frame = None if corrected is None else corrected[p]
        posed = forward_skin_points(
            verts, canon.vertices[p], bodies.body.skinning_weights, transforms[:, p], k=scene.config.deformer.forward_k,
            per_batch=per_frame,
        )
        shaded = None
        if body_normals is not None or f.config.appearance_dim:
            if f.config.appearance_dim:
                albedo = torch.stack([torch.from_numpy(_colours(scene, verts, p, i)) for i in range(F)]).float().to(device) / 255.0
            else:
                albedo = (torch.from_numpy(colours).float().to(device) / 255.0)[None]
            light = 1.0
            if body_normals is not None:
                idx = nearest_vertices(verts, canon.vertices[p])[0][:, 0].to(device)
                light = scene.shading(body_normals[:, p, idx])  # [F, V, 3]
            shaded = ((albedo * light).clamp(0, 1) * 255 + 0.5).to(torch.uint8).expand(F, -1, -1).cpu().numpy()
        people.append(PersonMesh(person_ids[p], verts.cpu().numpy(), np.asarray(mesh.faces), colours, posed.cpu().numpy(), shaded))
    return people


def pose_corrected(
    scene: LayeredScene, verts: list[torch.Tensor], level: float, iterations: int = 2, max_step: float = 0.02,
    chunk: int = 32768,
) -> list[torch.Tensor]:
    """Each person's canonical vertices [V_p, 3] on the code-0 surface, moved onto every frame's
    pose-conditioned surface -> [F, V_p, 3]: Newton steps along the SDF gradient,
    ``x -= (sdf - level) g / |g|^2``, each at most ``max_step`` metres. Keeps the mesh's
    topology (one face list for every frame), where re-extracting each frame would not. All
    people are evaluated in one batched field call per chunk."""
    f = scene.fields
    n = [len(v) for v in verts]
    out = [[] for _ in verts]
    for i in range(scene.bodies.frames):
        code = scene.pose_code(i)
        for a in range(0, max(n, default=0), chunk):
            x = pad_batch([v[a:a + chunk] for v in verts])  # [P, <= chunk, 3]
            for _ in range(iterations):
                s = (f.sdf(x, code) - level).clamp(-max_step, max_step)
                g = f.sdf_gradient(x, code=code)
                x = x - (s / g.pow(2).sum(-1).clamp_min(1e-6))[..., None] * g
            for p in range(len(verts)):
                out[p].append(x[p, : max(0, min(chunk, n[p] - a))])
    return [_by_frame(rows, scene.bodies.frames) for rows in out]


def _by_frame(rows: list[torch.Tensor], frames: int) -> torch.Tensor:
    """Chunks appended frame-major (frame 0's chunks, then frame 1's...) -> [F, V, 3]."""
    per = len(rows) // frames
    return torch.stack([torch.cat(rows[i * per:(i + 1) * per]) for i in range(frames)])


def _colours(scene: LayeredScene, verts: torch.Tensor, person: int, frame: int | None = None) -> np.ndarray:
    """Colour field at a person's canonical vertices -> uint8 RGB (``frame`` selects the
    appearance latent; None: the mean over frames)."""
    P = scene.fields.persons
    out = []
    for chunk in verts.split(65536):
        x = torch.zeros(P, len(chunk), 3, device=verts.device)
        x[person] = chunk
        out.append(scene.fields(x, frame).rgb[person])
    rgb = torch.cat(out).clamp(0, 1).cpu().numpy()
    return (rgb * 255 + 0.5).astype(np.uint8)


def write_people(out: Path, people: list[PersonMesh], frame_ids: list[int], posed_glb: bool) -> None:
    for person in people:
        base = out / "people" / person.id
        write_glb(base / "canonical.glb", person.canonical, person.faces, person.colors)
        colors = person.colors if person.shaded is None else person.shaded
        np.savez_compressed(
            base / "posed.npz", faces=person.faces.astype(np.int32), vertices=person.posed.astype(np.float32),
            colors=colors, albedo=person.colors, frame_ids=np.array(frame_ids),
        )
        if posed_glb:
            for i, f in enumerate(frame_ids):
                write_glb(base / "posed" / f"{f:04d}.glb", person.posed[i], person.faces, person.frame_colors(i))


def write_scene(out: Path, people: list[PersonMesh], data: SceneData, frame: int = 0) -> None:
    cam = data.cameras[frame]
    meshes = [(p.id, p.posed[frame], p.faces, p.frame_colors(frame)) for p in people if len(p.faces)]
    write_scene_glb(out / "scene.glb", meshes, cam.R.numpy(), cam.t.numpy())


def write_cameras(out: Path, data: SceneData) -> None:
    """``cameras.json``: the camera of every optimised frame, in the reconstruction's world.

    Raw-video runs live in their own camera's frame (focal ``max(H, W)`` unless given), not in
    any ground truth's; ``multiply evaluate`` uses this file to compare them in camera space.
    """
    frames = [{k: v for k, v in data.cameras[f].to_dict().items() if k in ("K", "R", "t")} for f in range(data.frames)]
    cam = data.cameras[0]
    (out / "cameras.json").write_text(json.dumps({"width": cam.width, "height": cam.height, "frame_ids": list(map(int, data.frame_ids)), "frames": frames}))


def write_poses(out: Path, scene: LayeredScene, person_ids: list[str], frame_ids: list[int]) -> None:
    b = scene.bodies
    with torch.no_grad():
        posed = b.posed_all()
    F, P = b.frames, b.persons
    np.savez_compressed(
        out / "poses.npz",
        shape=b.shape.detach().cpu().numpy(), pose=b.pose.detach().cpu().numpy(),
        translation=b.translation.detach().cpu().numpy(),
        joints=posed.joints.reshape(F, P, -1, 3).cpu().numpy(),
        keypoints=posed.keypoints.reshape(F, P, -1, 3).cpu().numpy(),
        frame_ids=np.array(frame_ids), person_ids=np.array(person_ids),
        joint_names=np.array(b.body.joint_names), body_model=np.array(b.body.name),
    )


def write_masks(out: Path, people: list[PersonMesh], data: SceneData, folder: str = "masks") -> np.ndarray:
    """Rasterise the posed meshes of every frame into instance-id PNGs under ``folder``;
    returns [F, H, W] ids."""
    ids = np.zeros((data.frames, data.height, data.width), dtype=np.uint8)
    valid = [p for p in people if len(p.faces)]
    for i in range(data.frames):
        verts = [torch.from_numpy(p.posed[i]).float() for p in valid]
        faces = [torch.from_numpy(p.faces).long() for p in valid]
        frags = rasterize(verts, faces, data.cameras[i]) if valid else None
        if frags is not None:
            inst = frags.instance.numpy()
            index = np.array([people.index(p) for p in valid])
            ids[i] = np.where(inst >= 0, index[np.clip(inst, 0, None)] + 1, 0)
    write_ids(out, ids, data.frame_ids, folder)
    return ids


def write_instance_masks(out: Path, masks: torch.Tensor, frame_ids: list[int], folder: str = "masks") -> np.ndarray:
    """Per-person masks [F, P, H, W] bool as instance-id PNGs (p + 1; the first person wins a
    pixel two masks claim); returns [F, H, W] ids."""
    m = masks.cpu().numpy().astype(bool)
    ids = np.zeros(m.shape[:1] + m.shape[2:], dtype=np.uint8)
    for p in range(m.shape[1] - 1, -1, -1):
        ids[m[:, p]] = p + 1
    write_ids(out, ids, frame_ids, folder)
    return ids


def write_ids(out: Path, ids: np.ndarray, frame_ids: list[int], folder: str) -> None:
    """Instance-id images [F, H, W] uint8 as ``folder/<frame>.png``."""
    for i, f in enumerate(frame_ids):
        write_png(out / folder / f"{f:04d}.png", ids[i])


@torch.no_grad()
def write_renders(out: Path, scene: LayeredScene, data: SceneData, count: int, chunk: int = 4096) -> list[int]:
    """Volume-render ``count`` evenly spaced frames (rgb) into renders/<frame>.png."""
    scene.eval()
    sampler = RaySampler(data, rays=chunk)
    H, W = data.height, data.width
    ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    xs, ys = xs.flatten(), ys.flatten()
    picks = sorted(set(np.linspace(0, data.frames - 1, max(1, min(count, data.frames))).round().astype(int).tolist()))
    device = scene.scene_centre.device
    for i in picks:
        state = scene.frame_state(i)
        rgb = []
        for a in range(0, len(xs), chunk):
            batch = sampler.batch_at(i, xs[a:a + chunk], ys[a:a + chunk], device)
            rgb.append(scene.render(i, batch.origins, batch.dirs, state).rgb.cpu())
        image = (torch.cat(rgb).reshape(H, W, 3).clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
        write_png(out / "renders" / f"{data.frame_ids[i]:04d}.png", image)
    scene.train()
    return [data.frame_ids[i] for i in picks]


def mesh_of(person: PersonMesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(person.canonical, person.faces, process=False)
