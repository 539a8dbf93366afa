"""``multiply synth``: build a scene, render both cameras and write the ground-truth layout.

The on-disk format is documented in ``docs/synthetic.md`` and read back by
:func:`multiply.synthetic.gt.load_ground_truth`. Everything under ``gt/`` and ``novel/`` is
byte-identical for the same arguments (``video.mp4`` is a lossy encode of ``gt/images``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from multiply.body.base import COCO17
from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera
from multiply.synthetic.appearance import albedo
from multiply.synthetic.garments import MATERIALS
from multiply.synthetic.render import RenderConfig, SceneRenderer
from multiply.synthetic.scene import Scene, SceneConfig, build_scene
from multiply.synthetic.writer import VideoEncoding, save_json, save_npz, save_png, save_video

FORMAT_VERSION = 1


@dataclass
class SynthConfig:
    """A full ``multiply synth`` run."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    video: bool = True  # also write OUT/video.mp4
    video_encoding: VideoEncoding = field(default_factory=VideoEncoding)
    self_occlusion: float = 0.12  # m: a keypoint is hidden by its own body this far in front of it
    other_occlusion: float = 0.0  # m: ... or by another person this far in front of it
    threads: int = 1  # torch threads while synthesising (small ops; machine-independent bytes)


def keypoint_visibility(
    uv: Tensor, z: Tensor, instance: Tensor, depth: Tensor, cfg: SynthConfig
) -> Tensor:
    """[P, K] bool: in the image and not occluded according to the depth buffer.

    ``uv`` [P, K, 2] pixels, ``z`` [P, K] camera depth, ``instance`` / ``depth`` [H, W].
    """
    H, W = depth.shape
    col, row = torch.floor(uv[..., 0]).long(), torch.floor(uv[..., 1]).long()
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H) & (z > 0)
    c, r = col.clamp(0, W - 1), row.clamp(0, H - 1)
    who, surface = instance[r, c], depth[r, c]
    person = torch.arange(uv.shape[0])[:, None].expand_as(who)
    tol = torch.where(who == person, cfg.self_occlusion, cfg.other_occlusion)
    return inside & ((who < 0) | (surface >= z - tol))


def _validate(cfg: SceneConfig) -> None:
    checks = [
        (1 <= cfg.num_people <= 4, "--people must be between 1 and 4"),
        (cfg.num_frames >= 1, "--frames must be at least 1"),
        (
            32 <= cfg.size <= 4096,
            "--size must be between 32 and 4096 (128..1080 is the supported range)",
        ),
        (cfg.fps > 0, "--fps must be positive"),
        (cfg.focal is None or cfg.focal > 0, "--focal must be positive"),
        (cfg.camera in ("static", "orbit"), "--camera must be static or orbit"),
    ]
    for ok, message in checks:
        if not ok:
            raise MultiplyError("invalid_options", message)


def _cameras_json(cams: Camera) -> dict:
    frames = [cams[f].to_dict() for f in range(cams.K.shape[0])]
    return {
        "width": cams.width,
        "height": cams.height,
        "convention": "opencv world->camera: x_cam = R x + t",
        "frames": frames,
    }


def _scene_json(scene: Scene) -> dict:
    cfg = scene.config
    people = []
    for p, spec in enumerate(scene.people):
        looks = dict(zip(MATERIALS, spec.look, strict=True))
        slots = [
            ("top", spec.outfit.top),
            ("bottom", spec.outfit.bottom),
            ("hair", spec.outfit.hair),
        ]
        garments = [
            {
                "slot": slot,
                "kind": kind,
                "pattern": looks["skirt" if kind == "skirt" else slot].pattern,
                "color": list(looks[slot].color),
                "color2": list(looks[slot].color2),
            }
            for slot, kind in slots
        ]
        people.append(
            {
                "id": spec.id,
                "shape": spec.shape,
                "stature_m": round(spec.stature, 4),
                "garments": garments,
                "colors": {m: list(looks[m].color) for m in MATERIALS},
                "num_vertices": int(len(scene.meshes[p].rest)),
                "body_vertex_count": scene.meshes[p].body_vertex_count,
            }
        )
    return {
        "format_version": FORMAT_VERSION,
        "generator": "multiply synth",
        "num_frames": cfg.num_frames,
        "fps": cfg.fps,
        "width": cfg.size,
        "height": cfg.size,
        "focal": cfg.resolved_focal,
        "num_people": cfg.num_people,
        "motion": cfg.resolved_motion,
        "camera": cfg.camera,
        "seed": cfg.seed,
        "body_model": "anny",
        "joint_names": list(scene.joint_names),
        "coco17": list(COCO17),
        "materials": list(MATERIALS),
        "world": {"up": "+z", "ground_z": 0.0, "units": "metres"},
        "people": people,
    }


def _mesh_arrays(scene: Scene, p: int) -> dict[str, np.ndarray]:
    mesh, perf = scene.meshes[p], scene.performance
    canonical = scene.canonical[p]
    material = torch.tensor(mesh.material)
    colors = albedo(scene.looks, torch.full_like(material, p), material, canonical)
    return {
        "faces": mesh.faces.astype(np.int32),
        "canonical": canonical.numpy().astype(np.float32),
        "posed": perf.clothed[p].numpy().astype(np.float32),
        "colors": (colors.numpy() * 255.0 + 0.5).astype(np.uint8),
        "material": mesh.material.astype(np.uint8),
        "skinning_weights": mesh.weights.astype(np.float32),
        "body_faces": scene.body_faces.astype(np.int32),
        "body_vertex_count": np.array(mesh.body_vertex_count, dtype=np.int64),
        "body_canonical": scene.body_canonical[p].numpy().astype(np.float32),
        "body_posed": perf.body.vertices[:, p].numpy().astype(np.float32),
    }


def _render_all(scene: Scene, cfg: SynthConfig, out: Path) -> None:
    """Render every frame from both cameras; write images, masks, depth, keypoints, video."""
    renderer = SceneRenderer(scene, cfg.render)
    F, P = scene.performance.pose.shape[:2]
    frames, depth, novel_depth, visible = [], [], [], []
    for f in range(F):
        main, novel = renderer.render(f, [scene.cameras[f], scene.novel[f]])
        for root, view in ((out / "gt", main), (out / "novel", novel)):
            save_png(root / "images" / f"{f:04d}.png", view.image.numpy())
            save_png(root / "masks" / f"{f:04d}.png", (view.instance + 1).to(torch.uint8).numpy())
        frames.append(main.image.numpy())
        depth.append(main.depth.numpy())
        novel_depth.append(novel.depth.numpy())
        uv, z = scene.cameras[f].project(scene.performance.body.keypoints[f])
        visible.append(keypoint_visibility(uv, z, main.instance, main.depth, cfg).numpy())
    save_npz(out / "gt" / "depth.npz", {"depth": np.stack(depth).astype(np.float32)})
    save_npz(out / "novel" / "depth.npz", {"depth": np.stack(novel_depth).astype(np.float32)})
    _write_keypoints(scene, out, np.stack(visible))
    if cfg.video:
        save_video(out / "video.mp4", np.stack(frames), scene.config.fps, cfg.video_encoding)


def _project_all(cams: Camera, points: Tensor) -> Tensor:
    """Per-frame projection of [F, P, K, 3] world points -> [F, P, K, 2] pixels."""
    out = []
    for f in range(points.shape[0]):
        out.append(cams[f].project(points[f])[0])
    return torch.stack(out)


def _write_keypoints(scene: Scene, out: Path, visible: np.ndarray) -> None:
    body = scene.performance.body
    save_npz(
        out / "gt" / "keypoints.npz",
        {
            "coco3d": body.keypoints.numpy().astype(np.float32),
            "coco2d": _project_all(scene.cameras, body.keypoints).numpy().astype(np.float32),
            "joints3d": body.joints.numpy().astype(np.float32),
            "joints2d": _project_all(scene.cameras, body.joints).numpy().astype(np.float32),
            "coco_visible": visible.astype(bool),
        },
    )


def write_scene(scene: Scene, out: Path, cfg: SynthConfig) -> None:
    """Write the whole ground-truth layout of a built scene under ``out``."""
    gt = out / "gt"
    perf = scene.performance
    save_json(gt / "scene.json", _scene_json(scene))
    save_json(gt / "config.json", dataclasses.asdict(cfg))
    save_json(gt / "cameras.json", _cameras_json(scene.cameras))
    save_json(out / "novel" / "cameras.json", _cameras_json(scene.novel))
    save_npz(
        gt / "body_params.npz",
        {
            "shape": perf.shape.numpy().astype(np.float32),
            "pose": perf.pose.numpy().astype(np.float32),
            "translation": perf.translation.numpy().astype(np.float32),
            "body_model": np.array("anny"),
        },
    )
    for p in range(len(scene.people)):
        save_npz(gt / "meshes" / f"person_{p}.npz", _mesh_arrays(scene, p))
    _render_all(scene, cfg, out)


def synth(
    out: str | Path,
    people: int = 2,
    frames: int = 16,
    size: int = 256,
    seed: int = 0,
    motion: str | None = None,
    camera: str = "static",
    fps: float = 10.0,
    focal: float | None = None,
    *,
    config: SynthConfig | None = None,
    model=None,
) -> Path:
    """Generate one synthetic scene under ``out`` and return ``out``.

    ``size`` is the width and height of the square frames; ``focal`` defaults to 1.3 * size
    pixels; ``motion`` defaults to ``hug`` for two or more people and ``walk`` for one.
    ``config`` overrides everything but the named arguments; ``model`` reuses a loaded
    :class:`~multiply.body.anny_body.AnnyBody`.
    """
    cfg = dataclasses.replace(config or SynthConfig())
    cfg.scene = dataclasses.replace(
        cfg.scene,
        num_people=people,
        num_frames=frames,
        size=size,
        seed=seed,
        motion=motion,
        camera=camera,
        fps=fps,
        focal=focal,
    )
    _validate(cfg.scene)
    if model is None:
        from multiply.body.anny_body import AnnyBody

        model = AnnyBody()
    previous = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        try:
            scene = build_scene(model, cfg.scene)
        except ValueError as exc:
            raise MultiplyError("invalid_options", str(exc)) from exc
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_scene(scene, out, cfg)
    finally:
        torch.set_num_threads(previous)
    return out


def main_synth(args) -> int:
    """CLI entry: ``args`` has out, people, frames, size, seed, motion, camera, fps, focal."""
    start = time.perf_counter()
    out = synth(
        args.out,
        people=args.people,
        frames=args.frames,
        size=args.size,
        seed=args.seed,
        motion=args.motion,
        camera=args.camera,
        fps=args.fps,
        focal=args.focal,
    )
    print(f"wrote {out}/video.mp4, {out}/gt, {out}/novel in {time.perf_counter() - start:.1f} s")
    return 0
