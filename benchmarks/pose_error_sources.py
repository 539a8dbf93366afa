"""Where the pose error of the body fit comes from: noise in the start, or the fit's own optimum?

The engine's V-IoU follows its MPJPE closely, and the body fit to the masks
(``multiply.training.silhouette``) sets most of it. This runs that fit on a synthetic scene
from the perturbed initial bodies (``--init-noise 1``, what the benchmark uses) and from the
exact ground truth (noise 0), with the default weights and with variants, and prints MPJPE
(21 Anny joints, mm) after each. If the fit started on the truth drifts as far as the one
started from noise, the error is the optimum of the fit's terms (priors against data), not the
start. With ``--recon`` it also splits a reconstruction's joint error into visible and
occluded wrists/elbows (COCO visibility of the ground truth).

    python benchmarks/pose_error_sources.py --scene /work/bench/2p_hug_static_32f_256px \\
        [--variant w_temporal=30] [--variants-only] [--recon OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from multiply.body import load_body_model
from multiply.init_from import load_init
from multiply.training.bodies import BodyParams
from multiply.training.silhouette import SilhouetteFitConfig, fit_to_masks

COCO_ARM = {"left_elbow": 7, "right_elbow": 8, "left_wrist": 9, "right_wrist": 10}


def joints(body, init) -> np.ndarray:
    """[F, P, J, 3] posed joints of a :class:`BodyInit` ([F, P, ...] batched)."""
    F, P = init.pose.shape[:2]
    with torch.no_grad():
        return BodyParams(body, init).posed_all().joints.reshape(F, P, -1, 3).numpy()


def parse_variant(text: str, config=None) -> dict:
    """``"w_temporal=30,w_keypoints=0"`` -> overrides of ``config``'s fields (default
    :class:`SilhouetteFitConfig`), each cast to the field's type."""
    config = SilhouetteFitConfig() if config is None else config
    out = {}
    for item in filter(None, text.split(",")):
        key, value = item.split("=")
        out[key.strip()] = type(getattr(config, key.strip()))(float(value))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--variant", action="append", default=[], help="fit overrides, e.g. w_temporal=30,w_keypoints=0")
    ap.add_argument("--recon", type=Path, help="a reconstruction of the scene to split by visibility")
    ap.add_argument("--size", type=int, default=256, help="image side the fit runs at (the preview's)")
    ap.add_argument("--variants-only", action="store_true", help="skip the default and priors-only rows (~100 s each)")
    args = ap.parse_args()
    gt = args.scene / "gt"
    body = load_body_model("anny")
    keypoints = np.load(gt / "keypoints.npz")
    truth = keypoints["joints3d"]  # [F, P, J, 3], what `multiply evaluate` scores against
    F = truth.shape[0]
    starts = {noise: load_init(gt, list(range(F)), (args.size, args.size), noise, 0) for noise in (1.0, 0.0)}
    variants = {} if args.variants_only else {"default": {}, "priors only (no data terms)": {"w_inside": 0.0, "w_cover": 0.0, "w_keypoints": 0.0}}
    variants.update({v: parse_variant(v) for v in args.variant})
    print(f"{'variant':40s} {'from noise 1':>13s} {'from truth':>11s}   (MPJPE mm after the fit; {F} frames)")
    for name, over in variants.items():
        cfg = dataclasses.replace(SilhouetteFitConfig(), **over)
        errors, t0 = [], time.perf_counter()
        for start in starts.values():
            fit = fit_to_masks(body, start.init, start.masks, start.cameras, cfg, None, start.keypoints).init
            errors.append(np.linalg.norm(joints(body, fit) - truth, axis=-1).mean() * 1000)
        print(f"{name[:40]:40s} {errors[0]:13.1f} {errors[1]:11.1f}   ({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.recon:
        poses = np.load(args.recon / "poses.npz")
        frames = poses["frame_ids"]
        err = np.linalg.norm(poses["joints"] - truth[frames], axis=-1) * 1000  # [F, P, J]
        visible = keypoints["coco_visible"][frames].astype(bool)  # [F, P, 17]
        names = list(body.joint_names)
        print(f"\n{args.recon}: MPJPE {err.mean():.1f} mm; arm joints by ground-truth visibility:")
        for joint, k in COCO_ARM.items():
            e, v = err[..., names.index(joint)], visible[..., k]
            seen = f"{e[v].mean():6.1f}" if v.any() else "     -"
            hidden = f"{e[~v].mean():6.1f}" if (~v).any() else "     -"
            print(f"  {joint:12s} visible {seen} mm ({int(v.sum())})   occluded {hidden} mm ({int((~v).sum())})")


if __name__ == "__main__":
    main()
