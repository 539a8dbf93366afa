"""Where a run's volumetric IoU is lost: in the image plane, or along the camera's rays?

For each ground-truth person and evaluated frame the run's posed mesh and the true clothed
mesh are voxelised on the evaluation's grid (1 cm, :func:`multiply.evaluation.geometry.occupancy`,
the same grid as V-IoU). Every voxel occupied by one but not the other is an error voxel; it is
classed by where its centre projects in the input camera:

* ``outside``: outside every ground-truth silhouette (an error the input image shows);
* ``own``: inside the person's own visible silhouette (an error in depth along the ray, or in
  thickness);
* ``behind other``: inside another person's silhouette (the part hidden behind them).

and split into false negatives (true volume missed) and false positives (volume added). It
also rasterises both scenes into the input camera and compares the *visible front surface*
depth where both show the person: per frame, the median offset (the whole person shifted
along the rays) and the median absolute deviation about it (parts at the wrong depth). With
``--image`` it writes the depth difference of three frames: red where the run's surface lies
behind the truth, blue in front, green where only one of them covers the pixel.

    python benchmarks/where_viou_misses.py --scene /work/bench/2p_hug_static_32f_256px \\
        --recon /work/bench/2p_hug_static_32f_256px/run_engine__GT_masks [--image /tmp/depth.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch
import trimesh

from multiply.evaluation.geometry import occupancy, voxel_centres
from multiply.evaluation.loaders import (
    SceneRecord,
    load_cameras,
    load_ground_truth_record,
    load_reconstruction_record,
)
from multiply.evaluation.protocol import select_frames
from multiply.rendering.raster import Fragments, rasterize

PITCH = 0.01  # m, the V-IoU grid


def _mesh(record: SceneRecord, person: int, frame: int) -> trimesh.Trimesh:
    m = record.meshes[person]
    return trimesh.Trimesh(m.at(frame), m.faces, process=False)


def _raster(record: SceneRecord, frame: int, camera) -> Fragments:
    verts = [torch.from_numpy(np.ascontiguousarray(m.at(frame))).float() for m in record.meshes]
    faces = [torch.from_numpy(m.faces) for m in record.meshes]
    return rasterize(verts, faces, camera)


def voxel_split(gt: SceneRecord, run: SceneRecord, cameras, person: int, frame: int) -> dict[str, int]:
    """Error-voxel counts of one person and frame by class (see the module docstring)."""
    g, r = _mesh(gt, person, frame), _mesh(run, person, frame)
    centres = voxel_centres(r, g, PITCH)
    pred, true = occupancy(r, centres), occupancy(g, centres)
    cam = cameras[frame]
    uv, _ = cam.project(torch.from_numpy(centres).float())
    uv = uv.numpy()
    ids = gt.mask(frame)
    H, W = ids.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    label = np.zeros(len(centres), np.int64)
    u = np.clip(uv[:, 0].astype(int), 0, W - 1)
    v = np.clip(uv[:, 1].astype(int), 0, H - 1)
    label[inside] = ids[v[inside], u[inside]]
    fn, fp = true & ~pred, pred & ~true
    out = {"intersection": int((pred & true).sum()), "union": int((pred | true).sum())}
    for name, err in (("fn", fn), ("fp", fp)):
        out[f"{name}_outside"] = int((err & (label == 0)).sum())
        out[f"{name}_own"] = int((err & (label == person + 1)).sum())
        out[f"{name}_behind_other"] = int((err & (label > 0) & (label != person + 1)).sum())
    return out


def front_depth(gt: SceneRecord, run: SceneRecord, cameras, frame: int) -> list[np.ndarray]:
    """Per person: run minus true front-surface depth (m) at pixels where both show that person."""
    fg, fr = _raster(gt, frame, cameras[frame]), _raster(run, frame, cameras[frame])
    diff = (fr.depth - fg.depth).numpy()
    return [diff[((fg.instance == p) & (fr.instance == p)).numpy()] for p in range(gt.num_people)]


def depth_image(gt: SceneRecord, run: SceneRecord, cameras, frames: list[int], path: Path, scale: float = 0.08) -> None:
    """Red: the run's surface behind the truth; blue: in front (full colour at ``scale`` m); green: coverage differs."""
    tiles = []
    for f in frames:
        fg, fr = _raster(gt, f, cameras[f]), _raster(run, f, cameras[f])
        cover_g, cover_r = (fg.instance >= 0).numpy(), (fr.instance >= 0).numpy()
        both = cover_g & cover_r
        d = np.zeros(both.shape)
        d[both] = np.clip((fr.depth - fg.depth).numpy()[both] / scale, -1, 1)
        tile = np.zeros((*d.shape, 3), np.uint8)  # BGR
        tile[..., 2] = np.where(both & (d > 0), d * 255, 0).astype(np.uint8)
        tile[..., 0] = np.where(both & (d < 0), -d * 255, 0).astype(np.uint8)
        tile[..., 1] = np.where(cover_g ^ cover_r, 180, 0).astype(np.uint8)
        tiles.append(tile)
    cv2.imwrite(str(path), np.concatenate(tiles, 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a multiply synth directory (gt/, video.mp4)")
    ap.add_argument("--recon", type=Path, required=True, help="a multiply reconstruct output directory")
    ap.add_argument("--image", type=Path, default=None, help="write the depth-difference image here")
    args = ap.parse_args()
    gt_dir = args.scene / "gt"
    gt, run = load_ground_truth_record(gt_dir), load_reconstruction_record(args.recon)
    cameras = load_cameras(gt_dir / "cameras.json")
    frames = select_frames(run, gt, 8)  # the frames `multiply evaluate` scores
    print(f"frames {frames}")
    for p in range(gt.num_people):
        tot: dict[str, int] = {}
        for f in frames:
            for k, v in voxel_split(gt, run, cameras, p, f).items():
                tot[k] = tot.get(k, 0) + v
        err = tot["union"] - tot["intersection"]
        parts = ", ".join(
            f"{kind} {tot[f'fn_{kind}'] / err:.0%} missed + {tot[f'fp_{kind}'] / err:.0%} added"
            for kind in ("outside", "own", "behind_other")
        )
        print(f"person {p}: pooled V-IoU {tot['intersection'] / tot['union']:.3f}; error voxels: {parts}")
    offsets = [front_depth(gt, run, cameras, f) for f in frames]
    for p in range(gt.num_people):
        med = [float(np.median(o[p])) * 1000 if len(o[p]) else float("nan") for o in offsets]
        mad = [float(np.median(np.abs(o[p] - np.median(o[p])))) * 1000 if len(o[p]) else float("nan") for o in offsets]
        mean_abs = float(np.mean(np.concatenate([np.abs(o[p]) for o in offsets]))) * 1000
        print(
            f"person {p}: front-surface depth, run minus truth, per frame: median {json.dumps([round(m) for m in med])} mm, "
            f"MAD {json.dumps([round(m) for m in mad])} mm; mean |offset| {mean_abs:.1f} mm"
        )
    if args.image is not None:
        pick = [frames[0], frames[len(frames) // 2], frames[-1]]
        depth_image(gt, run, cameras, pick, args.image)
        print(f"wrote {args.image} (frames {pick})")


if __name__ == "__main__":
    main()
