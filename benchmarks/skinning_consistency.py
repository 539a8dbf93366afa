"""Does inverse skinning by the nearest posed body vertex map each clothed point to one
canonical point over a clip?

On a ``multiply synth`` ground truth (true bodies, true clothed meshes with fixed topology),
every ``--stride``-th clothed vertex of every frame is mapped back to the body's rest space by
the inverse blended transform of its nearest posed body vertex (``K = 1``, what the trainer's
inverse skinning does), and, for comparison, by Gaussian blends of the ``K`` nearest vertices'
inverse transforms. A vertex's spread is its mean distance from its mean canonical point over
the frames: 0 when the mapping is consistent, large where the nearest vertex flips between
body parts (a skirt between the legs, a hand near the hip) from frame to frame. Printed per
person and material (median and 90th percentile, cm).

    python benchmarks/skinning_consistency.py --scene /work/bench/2p_hug_static_32f_256px
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from multiply.body import load_body_model
from multiply.deformation.skinning import apply_affine, blend_transforms, invert_affine

BLENDS = (("K=1", 1, None), ("K=16, 3 cm", 16, 0.03), ("K=64, 5 cm", 64, 0.05))  # (label, K, Gaussian sigma m)


def canonical_points(posed: torch.Tensor, body_posed: np.ndarray, inverse: torch.Tensor, k: int, sigma: float | None) -> torch.Tensor:
    """Posed points [N, 3] of one frame -> rest space, by the inverse transforms [V, 3, 4] of
    their nearest posed body vertices [V, 3] (k = 1) or a Gaussian blend of the k nearest."""
    dist, idx = cKDTree(body_posed).query(posed.numpy(), k=k)
    if k == 1:
        return apply_affine(inverse[torch.from_numpy(idx)], posed)
    d, i = torch.from_numpy(dist).float(), torch.from_numpy(idx)
    w = torch.exp(-(d**2 - d[:, :1] ** 2) / (2 * sigma**2))
    T = (inverse[i] * (w / w.sum(1, keepdim=True))[..., None, None]).sum(1)
    return apply_affine(T, posed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--stride", type=int, default=3, help="every n-th clothed vertex")
    args = ap.parse_args()
    gt = args.scene / "gt"
    scene = json.loads((gt / "scene.json").read_text())
    body = load_body_model(scene["body_model"])
    params = np.load(gt / "body_params.npz")
    for p in range(params["pose"].shape[1]):
        mesh = np.load(gt / "meshes" / f"person_{p}.npz")
        F = mesh["posed"].shape[0]
        out = body(torch.tensor(params["shape"][p:p + 1]).float().expand(F, -1),
                   torch.tensor(params["pose"][:, p]).float(), torch.tensor(params["translation"][:, p]).float())
        inverse = invert_affine(blend_transforms(body.skinning_weights, out.transforms))  # [F, V, 3, 4]
        points = torch.tensor(mesh["posed"][:, :: args.stride]).float()
        spread = {}
        for label, k, sigma in BLENDS:
            can = torch.stack([canonical_points(points[f], out.vertices[f].numpy(), inverse[f], k, sigma) for f in range(F)])
            spread[label] = (can - can.mean(0)).norm(dim=-1).mean(0).numpy() * 100
        material = mesh["material"][:: args.stride]
        for m in np.unique(material):
            sel = material == m
            cells = "  ".join(f"{label}: {np.median(s[sel]):.2f} / {np.percentile(s[sel], 90):.2f}" for label, s in spread.items())
            print(f"person {p} {scene['materials'][m]:<6} n={sel.sum():5d}  median / p90 cm  {cells}")


if __name__ == "__main__":
    main()
