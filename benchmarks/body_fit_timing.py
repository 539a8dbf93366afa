"""Time and accuracy of the engine's body fit (``multiply.training.silhouette.fit_to_masks``).

For each scene (a ``multiply synth`` directory) and run seed, the ground truth's bodies are
perturbed as ``--init-from`` does (default noise) and fitted with the preview's two settings:
the mask + keypoint fit (ground-truth masks) and the keypoint-only fit (segmented masks,
``Preset.fit_segmented``). Prints seconds, MPJPE of the fitted bodies against the truth (mm)
and the final loss. To compare two commits, run it from each checkout with ``PYTHONPATH`` set
to that checkout (session 30: 22.2 -> 12.0 s on the 2-person hug, same bodies).

    python benchmarks/body_fit_timing.py /work/bench/2p_hug_static_32f_256px [--threads 2] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from multiply.body import load_body_model
from multiply.evaluation.pose import mpjpe_mm
from multiply.init_from import load_init
from multiply.training.bodies import BodyParams
from multiply.training.silhouette import SilhouetteFitConfig, fit_to_masks

SETTINGS = {"masks + keypoints": SilhouetteFitConfig(), "keypoints only": SilhouetteFitConfig(w_inside=0.0, w_cover=0.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", type=Path, nargs="+")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for scene in args.scenes:
        gt = scene / "gt"
        body = load_body_model(json.loads((gt / "scene.json").read_text())["body_model"])
        truth = np.load(gt / "keypoints.npz")["joints3d"]  # [F, P, J, 3], what `multiply evaluate` scores against
        F, P = truth.shape[:2]
        cams = json.loads((gt / "cameras.json").read_text())
        for seed in args.seeds:
            start = load_init(gt, list(range(F)), (cams["width"], cams["height"]), 1.0, seed)
            for name, cfg in SETTINGS.items():
                t0 = time.perf_counter()
                fit = fit_to_masks(body, start.init, start.masks, start.cameras, cfg, keypoints=start.keypoints)
                seconds = time.perf_counter() - t0
                with torch.no_grad():
                    fitted = BodyParams(body, fit.init).posed_all().joints.reshape(F, P, -1, 3).numpy()
                error = mpjpe_mm(fitted, truth)
                print(f"{scene.name} seed {seed} {name:<18} {seconds:6.1f} s  MPJPE {error:6.2f} mm  final loss {fit.losses[-1]:.5f}")


if __name__ == "__main__":
    main()
