"""The raw-video body fit (`multiply track`'s) on a synthetic scene, with weight variants.

Runs perception once on the scene's video, then :func:`fit_bodies_detailed` with the default
:class:`FitConfig` and with each variant, and prints per person (matched to the truth by
Hungarian on MPJPE): MPJPE and root-relative MPJPE (21 Anny joints, camera frame, mm), the
mean distance between the two first people's torso centres in the second half of the clip
against the truth's (how close the fit puts people who touch), the mean reprojection error,
the fitted floor normal's angle to the truth's up, and per person the pelvis depth error and
the stature against the truth's (rest-pose mesh height). A variant may set a tuple field to one
value for all its entries, e.g. ``shape_mean=0.5`` (the old all-0.5 shape prior).

    python benchmarks/perception_fit_variants.py --scene /work/bench/2p_hug_static_32f_256px \\
        --focal 332.8 --variant w_bones_3d=0 --variant w_bones_3d=1
    python benchmarks/perception_fit_variants.py --scene /work/bench/2p_wave_static_32f_512px \
        --focal 665.6 --variant pitch_from_landmarks=0,shape_mean=0.5 --variant shape_mean=0.5

A script printing figures, not a test (docs/perception.md has its tables).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
from pose_error_sources import (  # the sibling script (run from the repository root)
    joints,
    parse_variant,
)
from scipy.optimize import linear_sum_assignment

from multiply.body import load_body_model
from multiply.evaluation.baseline import write_bodies
from multiply.perception import camera_for, perceive
from multiply.perception.blazepose import BlazePoseConfig
from multiply.perception.fitting import FitConfig, fit_bodies_detailed
from multiply.perception.keypoints import COCO_FROM_BLAZEPOSE
from multiply.perception.perceive import PerceptionConfig
from multiply.training.bodies import BodyInit
from multiply.video.decode import decode

TORSO = [0, 3, 6, 9]  # pelvis, spine1-3 in Anny's joint order


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--focal", type=float, required=True, help="focal length in pixels of the video")
    ap.add_argument("--variant", action="append", default=[], help="fit overrides, e.g. w_bones_3d=1")
    ap.add_argument("--truth-keypoints", action="store_true",
                    help="fit the ground truth's exact COCO keypoints and 3D landmarks instead of perception's "
                         "(what the fit reaches when the detections are perfect: monocular scale only)")
    ap.add_argument("--landmark-model", choices=("full", "heavy"), default="full", help="BlazePose landmark model")
    ap.add_argument("--write", type=Path, default=None,
                    help="also write each variant's fitted bodies under this directory as a reconstruction "
                         "(camera frame) for `multiply evaluate`, e.g. its depth_aligned V-IoU")
    args = ap.parse_args()
    body = load_body_model("anny")
    gt = np.load(args.scene / "gt" / "body_params.npz")
    cam = json.loads((args.scene / "gt" / "cameras.json").read_text())["frames"][0]
    R, t = np.array(cam["R"]), np.array(cam["t"])
    truth = joints(body, BodyInit(*(torch.tensor(gt[k]).float() for k in ("shape", "pose", "translation")))) @ R.T + t
    frames = decode(args.scene / "video.mp4").frames
    P = truth.shape[1]
    per = truth_perception(args.scene, R, t) if args.truth_keypoints else perceive(
        frames, P, config=PerceptionConfig(blazepose=BlazePoseConfig(landmark_model=args.landmark_model)))
    camera = camera_for(frames.shape[1], frames.shape[2], args.focal)
    half = truth.shape[0] // 2
    centre = lambda J: J[:, :, TORSO].mean(2)  # noqa: E731
    up = R @ np.array([0.0, 0.0, 1.0])  # the world's up in the camera frame
    truth_stature = stature(body, torch.tensor(gt["shape"]).float())
    for text in ["", *args.variant]:
        fit = fit_bodies_detailed(per, camera, body, dataclasses.replace(FitConfig(), **overrides(text)))
        pred = joints(body, fit.init)
        cost = np.array([[np.linalg.norm(pred[:, a] - truth[:, b], axis=-1).mean() for b in range(P)] for a in range(P)])
        ra, cb = linear_sum_assignment(cost)
        rel = [np.linalg.norm((pred[:, a] - pred[:, a, :1]) - (truth[:, b] - truth[:, b, :1]), axis=-1).mean() for a, b in zip(ra, cb, strict=True)]
        line = f"{text or 'default':30s} MPJPE {[round(cost[a, b] * 1000) for a, b in zip(ra, cb, strict=True)]} root-relative {[round(r * 1000) for r in rel]}"
        if P >= 2:
            d = np.linalg.norm(centre(pred)[half:, ra[0]] - centre(pred)[half:, ra[1]], axis=-1).mean()
            dt = np.linalg.norm(centre(truth)[half:, cb[0]] - centre(truth)[half:, cb[1]], axis=-1).mean()
            line += f" torso distance {d * 1000:.0f} (truth {dt * 1000:.0f})"
        floor = np.degrees(np.arccos(np.clip(fit.ground[:3] @ up, -1.0, 1.0)))
        pair = list(zip(ra, cb, strict=True))
        depth = [round(float((pred[:, a, 0, 2] - truth[:, b, 0, 2]).mean()) * 1000) for a, b in pair]
        tall = [round(float(stature(body, fit.init.shape)[a] / truth_stature[b]), 3) for a, b in pair]
        print(f"{line} reprojection {np.nanmean(fit.reprojection_px):.2f} px floor {floor:.1f} deg"
              f" pelvis depth error {depth} mm stature / truth {tall}", flush=True)
        if args.write is not None:
            out = args.write / (text.replace("=", "").replace(",", "_") or "default")
            out.mkdir(parents=True, exist_ok=True)
            F = truth.shape[0]
            cams = {"width": camera.width, "height": camera.height, "frame_ids": list(range(F)), "frames": [camera.to_dict()] * F}
            (out / "fit_cameras.json").write_text(json.dumps(cams))
            write_bodies(args.scene / "gt", out, fit.init, {"options": {"init_from": None}}, cameras=out / "fit_cameras.json")
            print(f"  wrote {out} (score it with: multiply evaluate {out} {args.scene / 'gt'} --json)", flush=True)


def truth_perception(scene: Path, R: np.ndarray, t: np.ndarray) -> SimpleNamespace:
    """The ground truth's COCO keypoints as a perception: pixels with confidence 1, and
    hip-centred 3D landmarks in the camera frame (BlazePose's world-landmark layout)."""
    kp = np.load(scene / "gt" / "keypoints.npz")
    uv, k3 = kp["coco2d"], kp["coco3d"] @ R.T + t
    world = np.zeros((*k3.shape[:2], 33, 3), np.float32)
    world[..., COCO_FROM_BLAZEPOSE, :] = k3 - k3[..., [11, 12], :].mean(-2, keepdims=True)
    return SimpleNamespace(keypoints=np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], -1).astype(np.float32),
                           world_landmarks=world)


def stature(body, shape: torch.Tensor) -> np.ndarray:
    """[P] rest-pose mesh height (metres) of phenotypes [P, S]."""
    with torch.no_grad():
        verts, _ = body.rest(shape)
    return (verts[..., 2].max(-1).values - verts[..., 2].min(-1).values).numpy()


def overrides(text: str) -> dict:
    """:func:`parse_variant` on FitConfig, with one value broadcast to a tuple field."""
    cfg, plain, out = FitConfig(), [], {}
    for item in filter(None, text.split(",")):
        key, value = (x.strip() for x in item.split("="))
        if isinstance(getattr(cfg, key), tuple):
            out[key] = (float(value),) * len(getattr(cfg, key))
        else:
            plain.append(item)
    return {**parse_variant(",".join(plain), cfg), **out}


if __name__ == "__main__":
    main()
