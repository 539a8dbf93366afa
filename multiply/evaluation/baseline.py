"""The initial-body baseline: the noisy initial bodies written as if they were a reconstruction.

Every benchmark row is compared against it: the optimiser must beat the body meshes it started
from (no neural field, no refinement). Written in the layout of ``multiply reconstruct`` so the
same protocol scores both.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch

from multiply.body import load_body_model
from multiply.export.writer import write_png
from multiply.init_from import perturb
from multiply.rendering.camera import Camera
from multiply.rendering.raster import rasterize
from multiply.training.bodies import BodyInit


def write_initial_bodies(gt_dir: Path, out: Path, noise: float = 1.0, seed: int = 0) -> Path:
    """Write the perturbed initial bodies of ``gt_dir`` (same noise as ``--init-from``) to ``out``."""
    gt_dir, out = Path(gt_dir), Path(out)
    params = np.load(gt_dir / "body_params.npz")
    init = perturb(params["shape"], params["pose"], params["translation"], noise, seed)
    return write_bodies(gt_dir, out, init, {"baseline": "initial_bodies", "init_noise": noise, "seed": seed})


def write_bodies(gt_dir: Path, out: Path, init: BodyInit, report: dict, cameras: Path | None = None) -> Path:
    """Write naked Anny bodies ``init`` (all frames of ``gt_dir``) to ``out`` as a reconstruction.

    ``cameras``: the ``cameras.json`` of the frame ``init`` lives in (a raw-video run's camera
    frame), copied to ``out`` and used for the masks; default the ground truth's world."""
    gt_dir, out = Path(gt_dir), Path(out)
    F = init.pose.shape[0]
    body = load_body_model("anny")
    scene = json.loads((gt_dir / "scene.json").read_text())
    ids = [str(p.get("id", i)) for i, p in enumerate(scene.get("people", []))]
    P = init.shape.shape[0]
    ids = ids or [str(p) for p in range(P)]
    with torch.no_grad():
        posed = body.forward(
            init.shape[None].expand(F, -1, -1).reshape(F * P, -1), init.pose.reshape(F * P, -1, 3),
            init.translation.reshape(F * P, 3),
        )
    verts = posed.vertices.reshape(F, P, -1, 3).numpy()
    faces = body.faces.numpy().astype(np.int32)
    grey = np.full((verts.shape[2], 3), 160, np.uint8)
    frames = np.arange(F)
    for p, pid in enumerate(ids):
        d = out / "people" / pid
        d.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(d / "posed.npz", faces=faces, vertices=verts[:, p].astype(np.float32), colors=grey, frame_ids=frames)
    np.savez_compressed(
        out / "poses.npz", shape=init.shape.numpy(), pose=init.pose.numpy(), translation=init.translation.numpy(),
        joints=posed.joints.reshape(F, P, -1, 3).numpy(), keypoints=posed.keypoints.reshape(F, P, -1, 3).numpy(),
        frame_ids=frames, person_ids=np.array(ids), joint_names=np.array(body.joint_names), body_model=np.array(body.name),
    )
    cams = json.loads((cameras or gt_dir / "cameras.json").read_text())
    if cameras is not None:
        shutil.copyfile(cameras, out / "cameras.json")
    for f in range(F):
        cam = Camera.from_dict({**cams["frames"][f], "width": cams["width"], "height": cams["height"]})
        frags = rasterize([torch.from_numpy(verts[f, p]) for p in range(P)], [body.faces] * P, cam)
        write_png(out / "masks" / f"{f:04d}.png", (frags.instance + 1).clamp_min(0).numpy().astype(np.uint8))
    (out / "report.json").write_text(json.dumps(report))
    return out
