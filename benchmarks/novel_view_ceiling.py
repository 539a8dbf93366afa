"""How high can novel-view PSNR go from one video? Ground-truth geometry, colours from the input.

The engine issue asks for novel-view PSNR >= 20 dB. This scores, with the same protocol as
``multiply evaluate``, reconstructions that no method can beat on geometry:

* ``gt clothed, colours from video``: the ground-truth clothed meshes, each vertex coloured by
  the mean of the input pixels where it is visible (z-buffer over all people, weighted by
  barycentric share and by how squarely the surface faces the camera); vertices never seen
  keep a neutral grey. This is the best a method can do that does not invent what the input
  camera never saw.
* ``gt clothed, unseen filled``: the same, with each never-seen vertex given the colour of the
  nearest seen vertices along the mesh (a diffusion over mesh edges) -- the kind of smooth
  extrapolation a colour field does on its own. It tells whether the floor is reachable by
  extrapolating, rather than by inventing detail.
* ``gt naked bodies``: the ground-truth Anny bodies, grey (the geometry floor of a body model).
* optionally ``--recon DIR``: a reconstruction, scored as is, with its silhouette / colour split.

For each, the pooled squared error is split into pixels where both silhouettes agree and
pixels where only one has a person, so one sees whether geometry or colour limits the score.

    python benchmarks/novel_view_ceiling.py --scene /work/bench/2p_hug_static_32f_256px [--recon OUT]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from multiply.evaluation import protocol, protocol_views
from multiply.evaluation.baseline import write_initial_bodies
from multiply.evaluation.loaders import load_cameras, load_record, read_image, read_mask
from multiply.rendering.raster import rasterize, vertex_normals
from multiply.video.decode import decode

GREY = 128


def observed_colours(vertices: list[torch.Tensor], faces: list[torch.Tensor], frames: np.ndarray, cams, frame_ids) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per person ([V, 3] uint8 mean observed colour, GREY where never seen; [V] bool seen).

    ``vertices[p]`` [T, V, 3] world, ``frames`` [T, H, W, 3] uint8 the decoded input.
    """
    acc = [torch.zeros(v.shape[1], 3, dtype=torch.float64) for v in vertices]
    wsum = [torch.zeros(v.shape[1], dtype=torch.float64) for v in vertices]
    offsets = np.cumsum([0] + [len(f) for f in faces])
    images = torch.from_numpy(frames).double() / 255.0
    for t, f in enumerate(frame_ids):
        cam = cams[f]
        frags = rasterize([v[t] for v in vertices], faces, cam)
        hit = frags.face_id.reshape(-1) >= 0
        fid, inst = frags.face_id.reshape(-1)[hit], frags.instance.reshape(-1)[hit]
        bary, colour = frags.bary.reshape(-1, 3)[hit].double(), images[t].reshape(-1, 3)[hit]
        for p, (v, fc) in enumerate(zip(vertices, faces, strict=True)):
            sel = inst == p
            tri = fc[fid[sel] - offsets[p]]
            view = torch.nn.functional.normalize(cam.center.reshape(1, 3) - v[t], dim=-1)
            facing = (vertex_normals(v[t], fc) * view).sum(-1).clamp_min(0).double()
            w = bary[sel] * facing[tri]
            acc[p].index_add_(0, tri.reshape(-1), (w[..., None] * colour[sel][:, None]).reshape(-1, 3))
            wsum[p].index_add_(0, tri.reshape(-1), w.reshape(-1))
    out = []
    for a, w in zip(acc, wsum, strict=True):
        c = torch.where(w[:, None] > 1e-6, a / w.clamp_min(1e-12)[:, None], torch.full_like(a, GREY / 255.0))
        out.append(((c.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8), (w > 1e-6).numpy()))
    return out


def fill_unseen(colours: np.ndarray, seen: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Give never-seen vertices the mean colour of their seen mesh neighbours, ring by ring."""
    c = colours.astype(np.float64)
    known = seen.copy()
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    while not known.all():
        e = edges[known[edges[:, 0]] & ~known[edges[:, 1]]]  # seen -> unseen neighbour
        if len(e) == 0:  # the rest is not connected to anything seen
            break
        acc = np.zeros_like(c)
        cnt = np.zeros(len(c))
        np.add.at(acc, e[:, 1], c[e[:, 0]])
        np.add.at(cnt, e[:, 1], 1)
        new = cnt > 0
        c[new] = acc[new] / cnt[new, None]
        known |= new
    return (c + 0.5).clip(0, 255).astype(np.uint8)


def write_gt_clothed(scene: Path, out: Path, fill: bool = False) -> Path:
    """Ground-truth clothed meshes in the reconstruction layout, coloured from the input video."""
    gt = scene / "gt"
    write_initial_bodies(gt, out, noise=0.0)  # poses.npz, masks, report in the right layout
    ids = sorted(p.name for p in (out / "people").iterdir())
    meshes = [np.load(gt / "meshes" / f"person_{pid}.npz") for pid in ids]
    decoded = decode(scene / "video.mp4", 10**6, 10**6)
    cams = load_cameras(gt / "cameras.json")
    verts = [torch.from_numpy(m["posed"][decoded.indices]).float() for m in meshes]
    faces = [torch.from_numpy(m["faces"].astype(np.int64)) for m in meshes]
    colours = observed_colours(verts, faces, decoded.frames, cams, decoded.indices)
    for pid, m, (c, seen) in zip(ids, meshes, colours, strict=True):
        if fill:
            c = fill_unseen(c, seen, m["faces"].astype(np.int64))
        np.savez_compressed(out / "people" / pid / "posed.npz", faces=m["faces"], vertices=m["posed"], colors=c,
                            frame_ids=np.arange(len(m["posed"])))
    return out


def error_split(recon: Path, gt_dir: Path) -> dict:
    """Pooled novel-view PSNR and the share of squared error from silhouettes vs colours."""
    pred, gt = load_record(recon, "reconstruction"), load_record(gt_dir, "ground truth")
    cams = load_cameras(gt.novel_dir / "cameras.json")
    se = {"both": 0.0, "silhouette": 0.0}
    n = 0
    for f in protocol.select_frames(pred, gt, 8):
        g_img = read_image(gt.novel_dir / "images" / f"{f:04d}.png")
        g_fg = read_mask(gt.novel_dir / "masks" / f"{f:04d}.png") > 0
        p_img, p_fg, _ = protocol_views._render(pred, f, cams[f])
        box = protocol_views._crop_box(g_fg | p_fg)
        err = ((np.where(p_fg[..., None], p_img, 0) - np.where(g_fg[..., None], g_img, 0))[box] ** 2).mean(-1)
        both = (p_fg & g_fg)[box]
        se["both"] += err[both].sum()
        se["silhouette"] += err[~both].sum()
        n += err.size
    total = se["both"] + se["silhouette"]
    return {"pooled_psnr": 10 * np.log10(n / total), "colour_share": se["both"] / total,
            "psnr_if_colours_perfect": 10 * np.log10(n / max(se["silhouette"], 1e-12)),
            "psnr_if_silhouettes_perfect": 10 * np.log10(n / max(se["both"], 1e-12))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--recon", type=Path, action="append", default=[], help="reconstruction(s) to score beside")
    args = ap.parse_args()
    gt = args.scene / "gt"
    with tempfile.TemporaryDirectory() as tmp:
        rows = {"gt clothed, colours from video": write_gt_clothed(args.scene, Path(tmp) / "clothed"),
                "gt clothed, unseen filled": write_gt_clothed(args.scene, Path(tmp) / "filled", fill=True),
                "gt naked bodies, grey": write_initial_bodies(gt, Path(tmp) / "naked", noise=0.0)}
        rows.update({str(r): r for r in args.recon})
        print(f"{'row':45s} {'psnr':>6s} {'pooled':>7s} {'colour share':>13s} {'if colours perfect':>19s} {'if silhouettes perfect':>23s}")
        for name, path in rows.items():
            m = protocol.evaluate(path, gt)
            s = error_split(path, gt)
            print(f"{name[:45]:45s} {m['psnr']:6.2f} {s['pooled_psnr']:7.2f} {s['colour_share']:13.2f} "
                  f"{s['psnr_if_colours_perfect']:19.2f} {s['psnr_if_silhouettes_perfect']:23.2f}", flush=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
