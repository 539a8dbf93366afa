"""What camera-space V-IoU a *perfect* reconstruction keeps under monocular scale ambiguity.

One camera cannot tell a person from a copy of them scaled by ``s`` about the camera centre:
every pixel, silhouette and keypoint is the same, only the stature and the distance change.
The raw-video body fit must take a person's scale from a stature prior, and on exact
ground-truth keypoints it still places people 1-4 % off in depth (docs/perception.md). This
takes the ground-truth clothed meshes themselves, scales each person about the camera centre
by ``1 + e`` (their image unchanged), and scores them against the unscaled truth with the
evaluation's V-IoU (1 cm voxels, the same function `multiply evaluate` uses). With ``--aligned``
it also reports the centroid-aligned V-IoU (``multiply evaluate``'s ``aligned`` block), which
removes the placement and leaves the size change.

    python benchmarks/scale_ambiguity_ceiling.py --scene /work/bench/2p_hug_static_32f_256px \\
        [--errors 0.01,0.02,0.04] [--every 4]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

from multiply.evaluation.geometry import align_centroid, v_iou
from multiply.evaluation.loaders import load_cameras


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--errors", default="0.005,0.01,0.02,0.03,0.04", help="relative depth errors e (scale 1 + e)")
    ap.add_argument("--every", type=int, default=4, help="score every n-th frame")
    ap.add_argument("--aligned", action="store_true", help="also the centroid-aligned V-IoU")
    args = ap.parse_args()
    gt = args.scene / "gt"
    centres = np.stack([cam.center.double().numpy() for cam in load_cameras(gt / "cameras.json")])  # [F, 3] world
    people = sorted((gt / "meshes").glob("person_*.npz"))
    errors = [float(e) for e in args.errors.split(",")]
    print(f"{args.scene.name}: {len(people)} people, frames every {args.every}; "
          f"V-IoU of the exact clothed meshes scaled by 1 + e about the camera centre")
    for e in errors:
        scores, aligned, depth_mm = [], [], []
        for path in people:
            with np.load(path) as z:
                faces, posed = z["faces"], z["posed"]
            for f in range(0, len(posed), args.every):
                truth = trimesh.Trimesh(posed[f], faces, process=False)
                for sign in (1.0, -1.0):
                    scaled = centres[f] + (1 + sign * e) * (posed[f] - centres[f])
                    moved = trimesh.Trimesh(scaled, faces, process=False)
                    scores.append(v_iou(moved, truth))
                    if args.aligned:
                        aligned.append(v_iou(align_centroid(moved, truth), truth))
                depth_mm.append(e * np.linalg.norm(posed[f].mean(0) - centres[f]) * 1000)
        line = f"  e = {e:5.3f} (depth shift {np.mean(depth_mm):5.1f} mm): V-IoU {np.mean(scores):.3f} (min {np.min(scores):.3f})"
        if aligned:
            line += f", aligned {np.mean(aligned):.3f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
