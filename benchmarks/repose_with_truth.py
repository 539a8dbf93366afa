"""Are a run's fields wrong, or only its poses? Re-pose its meshes with the true poses and score.

``true_pose_ceiling.py`` trains the fields on the true poses; this takes a finished run instead,
keeps its canonical meshes (what the fields learned under the run's own, imperfect poses) and
poses them per frame with the ground truth's bodies: the true shape's skeleton, true pose and
translation, by the same forward skinning the exporter uses (canonical mesh vertices take the
skinning weights of their nearest canonical body vertices, k = 7, on the run's fitted shape).
Rows, each scored by ``multiply evaluate``:

* ``own poses``: the run re-posed with its own ``poses.npz`` (must equal the run as written:
  a check of the re-posing itself);
* ``true poses``: the same canonical meshes under the true poses.

If the second row is close to ``true_pose_ceiling.py``'s figure, the fields learned nearly as
well under the run's poses as under the truth and the run's loss is in its per-frame poses.
Instance masks are rasterised again from the re-posed meshes, so the segmentation IoU is theirs.

    python benchmarks/repose_with_truth.py --scene /work/bench/2p_hug_static_32f_256px \\
        --recon /work/bench/2p_hug_static_32f_256px/run_engine__GT_masks [--out /tmp/repose]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
import trimesh

from multiply.body import load_body_model
from multiply.body.base import canonical_body, canonical_to_posed
from multiply.deformation.skinning import forward_skin_points
from multiply.evaluation.loaders import load_cameras
from multiply.evaluation.protocol import evaluate
from multiply.export.writer import Z_UP_TO_Y_UP, write_png
from multiply.rendering.raster import rasterize

COLUMNS = ("v_iou", "chamfer_cm", "p2s_cm", "nc", "psnr", "ssim", "lpips", "seg_iou")  # not MPJPE: poses.npz stays the run's
# The novel view on the whole frame (``full_frame``): with the true poses, the protocol of the
# paper's novel-view table ("we use the ground truth human poses and camera parameters to
# render the novel view"), whose figures (SSIM 0.915) are whole-frame ones.
FULL_FRAME = ("psnr", "ssim", "lpips")


def repose(recon: Path, gt_dir: Path, out: Path, truth: bool, forward_k: int = 7) -> None:
    """Copy ``recon`` to ``out`` with every person's posed vertices and masks recomputed."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(recon, out)
    body = load_body_model("anny")
    poses = np.load(recon / "poses.npz")
    gt = np.load(gt_dir / "body_params.npz")
    frame_ids = [int(f) for f in poses["frame_ids"]]
    ids = [str(i) for i in poses["person_ids"]]
    posed_all = []
    for p, pid in enumerate(ids):
        archive = dict(np.load(recon / "people" / pid / "posed.npz"))
        glb = trimesh.load(recon / "people" / pid / "canonical.glb", force="mesh", process=False)
        verts = torch.as_tensor(np.asarray(glb.vertices) @ Z_UP_TO_Y_UP, dtype=torch.float32)  # back to Z-up
        if len(verts) != archive["vertices"].shape[1]:
            raise SystemExit(f"{recon}: person {pid}'s canonical.glb and posed.npz disagree on vertex count")
        F = len(frame_ids)
        with torch.no_grad():
            canon = canonical_body(body, torch.as_tensor(poses["shape"][p : p + 1], dtype=torch.float32))
            if truth:  # gt person p is matched by id: --init-from runs keep the ground truth's ids
                shape = torch.as_tensor(gt["shape"][p : p + 1], dtype=torch.float32)
                pose = torch.as_tensor(gt["pose"][frame_ids, p], dtype=torch.float32)
                trans = torch.as_tensor(gt["translation"][frame_ids, p], dtype=torch.float32)
            else:
                shape = torch.as_tensor(poses["shape"][p : p + 1], dtype=torch.float32)
                pose = torch.as_tensor(poses["pose"][:, p], dtype=torch.float32)
                trans = torch.as_tensor(poses["translation"][:, p], dtype=torch.float32)
            posed = body(shape.expand(F, -1).contiguous(), pose, trans)
            transforms = canonical_to_posed(canon, posed)
            moved = forward_skin_points(verts, canon.vertices[0], body.skinning_weights, transforms, k=forward_k)
        archive["vertices"] = moved.numpy().astype(archive["vertices"].dtype)
        np.savez(out / "people" / pid / "posed.npz", **archive)
        posed_all.append((moved, torch.as_tensor(archive["faces"]).long()))
    cams = load_cameras(recon / "cameras.json")  # one per optimised frame, in frame_ids order
    for i, f in enumerate(frame_ids):
        frags = rasterize([v[i] for v, _ in posed_all], [fc for _, fc in posed_all], cams[i])
        inst = frags.instance.numpy()
        write_png(out / "masks" / f"{f:04d}.png", np.where(inst >= 0, inst + 1, 0).astype(np.uint8))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--recon", type=Path, required=True, help="a finished `multiply reconstruct --init-from` run")
    ap.add_argument("--out", type=Path, default=None, help="keep the re-posed runs here (default: a temporary dir)")
    args = ap.parse_args()
    work = args.out or Path(tempfile.mkdtemp(prefix="repose_"))
    gt_dir = args.scene / "gt"
    heads = [*COLUMNS, *(f"frame_{c}" for c in FULL_FRAME)]
    print(f"{'row':<12}" + "".join(f"{c:>12}" for c in heads) + "   per-person v_iou")
    rows = {"as written": args.recon}
    for name, truth in (("own poses", False), ("true poses", True)):
        rows[name] = work / name.replace(" ", "_")
        repose(args.recon, gt_dir, rows[name], truth)
    for name, path in rows.items():
        m = evaluate(path, gt_dir)
        values = [m.get(c) for c in COLUMNS] + [m["full_frame"].get(c) for c in FULL_FRAME]
        cells = "".join(f"{v:>12.3f}" if v is not None else f"{'-':>12}" for v in values)
        per = " ".join(f"{p['v_iou']:.3f}" for p in m["per_person"] if p.get("v_iou") is not None)
        print(f"{name:<12}{cells}   {per}")
    if args.out is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
