"""How good are the `prompted` segmenter's masks, and which settings help? Scored against gt.

Prompts each frame of a synthetic scene the way progressive prompting does
(:func:`multiply.training.prompting.prompts_for_frame`): the mesh masks of a finished run
(its ``mesh_masks/*.png``, or ``masks/*.png`` for a run that did not segment) as mask prompts, keypoints as positive / negative points, the other
people's masks as ``exclude``. Keypoints are the run's own bodies' (``poses.npz``) projected
into its cameras, as in training, or with ``--gt-keypoints`` the ground truth's 2D keypoints.
No BlazePose prior and no depth ordering (the run's meshes are already occlusion-resolved).
Prints the mean per-person IoU against the ground-truth instance masks of the prompt itself
and of the segmenter with the default and each ``--variant`` of :class:`PromptedConfig`.

    python benchmarks/segmenter_sweep.py --scene /work/bench/2p_hug_static_32f_256px \\
        --recon RUN_DIR [--variant erode=0] [--variant erode=0,core=0.03] [--every 2] [--plate] [--contact-lines]

``--plate`` repeats every setting with the static camera's background-plate cue
(:mod:`multiply.segmentation.plate`), the plate estimated from the run's mesh masks, once as the
pipeline uses it and once without its shadow test and spread allowance ("raw plate").
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from multiply.evaluation.loaders import load_cameras
from multiply.segmentation import ContactLineConfig, make_segmenter, segment_people
from multiply.segmentation.plate import BackgroundPlate, PlateConfig
from multiply.segmentation.prompted import PromptedConfig
from multiply.training.prompting import iou, prompts_for_frame


def parse_variant(text: str) -> dict:
    """``"erode=0,core=0.03"`` -> overrides of :class:`PromptedConfig`."""
    out = {}
    for item in filter(None, text.split(",")):
        key, value = (s.strip() for s in item.split("="))
        out[key] = type(getattr(PromptedConfig(), key))(float(value))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--recon", type=Path, required=True, help="a finished run whose masks/ are the mesh prompts")
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--gt-keypoints", action="store_true", help="point prompts from the gt 2D keypoints")
    ap.add_argument("--every", type=int, default=2, help="use every n-th optimised frame")
    ap.add_argument("--video", action="store_true",
                    help="segment the decoded video.mp4 frames (what a run sees) instead of gt/images/*.png")
    ap.add_argument("--contact-lines", action="store_true",
                    help="re-decide the lines between touching people by colour, as the pipeline does "
                         "(PromptingConfig.contact_lines); without it the figures are GrabCut's alone")
    ap.add_argument("--plate", action="store_true",
                    help="also run every setting with the background-plate cue (plate from the run's mesh masks)")
    args = ap.parse_args()

    poses = np.load(args.recon / "poses.npz")
    frame_ids = [int(f) for f in poses["frame_ids"]]
    cams = load_cameras(args.recon / "cameras.json")
    gt_kp = np.load(args.scene / "gt" / "keypoints.npz")["coco2d"]
    P = poses["shape"].shape[0]
    rows: dict[str, dict | None] = {"mesh prompt itself": None, "default": {}}
    rows.update({v: parse_variant(v) for v in args.variant})
    if args.video:  # the frames the pipeline sees: the scene's MP4, decoded
        from multiply.video.decode import decode

        decoded = decode(args.scene / "video.mp4", max_frames=10**6, max_side=10**6)
        images = np.stack([np.asarray(decoded.frames[f]) for f in frame_ids])
    else:  # the renderer's lossless frames
        images = np.stack([np.array(Image.open(args.scene / "gt" / "images" / f"{f:04d}.png").convert("RGB")) for f in frame_ids])
    gts = np.stack([np.array(Image.open(args.scene / "gt" / "masks" / f"{f:04d}.png")) for f in frame_ids])
    # A run that segments writes the segmenter's final masks to masks/ and its meshes to mesh_masks/.
    mesh_dir = args.recon / "mesh_masks" if (args.recon / "mesh_masks").is_dir() else args.recon / "masks"
    ids = np.stack([np.array(Image.open(mesh_dir / f"{f:04d}.png")) for f in frame_ids])
    if ids.shape[1:] != images.shape[1:3] or gts.shape[1:] != images.shape[1:3]:
        raise SystemExit(f"the run's masks are {ids.shape[2]}x{ids.shape[1]} px, the scene's frames "
                         f"{images.shape[2]}x{images.shape[1]} and its masks {gts.shape[2]}x{gts.shape[1]}: "
                         "the sweep needs a run at the scene's own size")
    plates = {}
    if args.plate:
        # The plate as the pipeline uses it, and without its shadow test and spread allowance.
        plates = {" + plate": BackgroundPlate.estimate(images, ids > 0),
                  " + raw plate": BackgroundPlate.estimate(images, ids > 0, PlateConfig(shadow=False, spread_k=0.0))}
        base = [(name, v) for name, v in rows.items() if v is not None]
        rows.update({f"{name}{suffix}": v for suffix in plates for name, v in base})
    for name, overrides in rows.items():
        segmenter = None if overrides is None else make_segmenter("prompted", **overrides)
        plate = next((pl for suffix, pl in plates.items() if name.endswith(suffix)), None)
        scores, t0 = [], time.perf_counter()
        for i in range(0, len(frame_ids), args.every):
            f, image, gt = frame_ids[i], images[i], gts[i]
            mesh = np.stack([ids[i] == p + 1 for p in range(P)])
            if segmenter is None:
                masks = mesh
            else:
                if args.gt_keypoints:
                    kp = gt_kp[f]
                else:
                    uv, _ = cams[i].project(torch.as_tensor(poses["keypoints"][i], dtype=torch.float32))
                    kp = uv.numpy()
                cue = None if plate is None else plate.cue(image, mesh.any(0))
                masks, _ = segment_people(segmenter, image, prompts_for_frame(mesh, kp, None, 2, cue), key=f,
                                          contact_lines=ContactLineConfig() if args.contact_lines else None)
            scores += [iou(masks[p], gt == p + 1) for p in range(P)]
        print(f"{name:<30} IoU vs gt {np.mean(scores):.3f}   ({time.perf_counter() - t0:.0f} s, {len(scores)} person-frames)")


if __name__ == "__main__":
    main()
