"""The raw-video body fit (`multiply track`'s) on a synthetic scene, with weight variants.

Runs perception once on the scene's video, then :func:`fit_bodies_detailed` with the default
:class:`FitConfig` and with each variant, and prints per person (matched to the truth by
Hungarian on MPJPE): MPJPE and root-relative MPJPE (21 Anny joints, camera frame, mm), the
mean distance between the two first people's torso centres in the second half of the clip
against the truth's (how close the fit puts people who touch), and the mean reprojection error.

    python benchmarks/perception_fit_variants.py --scene /work/bench/2p_hug_static_32f_256px \\
        --focal 332.8 --variant w_bones_3d=0 --variant w_bones_3d=1

A script printing figures, not a test (docs/perception.md has its tables).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from pose_error_sources import (  # the sibling script (run from the repository root)
    joints,
    parse_variant,
)
from scipy.optimize import linear_sum_assignment

from multiply.body import load_body_model
from multiply.perception import camera_for, perceive
from multiply.perception.fitting import FitConfig, fit_bodies_detailed
from multiply.training.bodies import BodyInit
from multiply.video.decode import decode

TORSO = [0, 3, 6, 9]  # pelvis, spine1-3 in Anny's joint order


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--focal", type=float, required=True, help="focal length in pixels of the video")
    ap.add_argument("--variant", action="append", default=[], help="fit overrides, e.g. w_bones_3d=1")
    args = ap.parse_args()
    body = load_body_model("anny")
    gt = np.load(args.scene / "gt" / "body_params.npz")
    cam = json.loads((args.scene / "gt" / "cameras.json").read_text())["frames"][0]
    R, t = np.array(cam["R"]), np.array(cam["t"])
    truth = joints(body, BodyInit(*(torch.tensor(gt[k]).float() for k in ("shape", "pose", "translation")))) @ R.T + t
    frames = decode(args.scene / "video.mp4").frames
    P = truth.shape[1]
    per = perceive(frames, P)
    camera = camera_for(frames.shape[1], frames.shape[2], args.focal)
    half = truth.shape[0] // 2
    centre = lambda J: J[:, :, TORSO].mean(2)  # noqa: E731
    for text in ["", *args.variant]:
        fit = fit_bodies_detailed(per, camera, body, dataclasses.replace(FitConfig(), **parse_variant(text, FitConfig())))
        pred = joints(body, fit.init)
        cost = np.array([[np.linalg.norm(pred[:, a] - truth[:, b], axis=-1).mean() for b in range(P)] for a in range(P)])
        ra, cb = linear_sum_assignment(cost)
        rel = [np.linalg.norm((pred[:, a] - pred[:, a, :1]) - (truth[:, b] - truth[:, b, :1]), axis=-1).mean() for a, b in zip(ra, cb, strict=True)]
        line = f"{text or 'default':30s} MPJPE {[round(cost[a, b] * 1000) for a, b in zip(ra, cb, strict=True)]} root-relative {[round(r * 1000) for r in rel]}"
        if P >= 2:
            d = np.linalg.norm(centre(pred)[half:, ra[0]] - centre(pred)[half:, ra[1]], axis=-1).mean()
            dt = np.linalg.norm(centre(truth)[half:, cb[0]] - centre(truth)[half:, cb[1]], axis=-1).mean()
            line += f" torso distance {d * 1000:.0f} (truth {dt * 1000:.0f})"
        print(f"{line} reprojection {np.nanmean(fit.reprojection_px):.2f} px", flush=True)


if __name__ == "__main__":
    main()
