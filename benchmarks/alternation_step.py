"""Milliseconds per alternation step on a reliable frame (fields and poses) against an
unreliable one (poses only), in interleaved blocks so that both see the same machine speed.

    python benchmarks/alternation_step.py SCENE_DIR [--blocks 8] [--steps 10] [--threads 2]

SCENE_DIR is a ``multiply synth`` output. Builds the preview scene from the ground truth
(default init noise) and runs ``Trainer.train_step`` on a confidence-guided stage with every
frame marked reliable, then every frame unreliable, ``--blocks`` times. An unreliable step
builds no graph to the field parameters and skips the field-only regularisers
(docs/design.md, *Schedule*), so it should cost clearly less than a reliable one.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", type=Path)
    ap.add_argument("--blocks", type=int, default=8)
    ap.add_argument("--steps", type=int, default=10, help="steps per block")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from multiply.body import load_body_model
    from multiply.init_from import load_init
    from multiply.presets import get_preset
    from multiply.training.build import build_scene
    from multiply.training.data import SceneData
    from multiply.training.schedule import Stage
    from multiply.training.trainer import Trainer
    from multiply.video.decode import decode

    preset = get_preset("preview")
    decoded = decode(args.scene / "video.mp4", preset.max_frames, preset.max_side)
    images = torch.from_numpy(decoded.frames)
    H, W = images.shape[1:3]
    gt = load_init(args.scene / "gt", decoded.indices, (W, H), 1.0, 0)
    data = SceneData(images, gt.masks, gt.cameras, gt.init, decoded.indices)
    scene = build_scene(data, load_body_model("anny"), preset.scene, torch.device("cpu"), preset.sdf_resolution)
    trainer = Trainer(scene, data, preset.trainer, None)
    stage = Stage("alternate", 1, fields=True, poses=True, alternate=True)
    scene.train()
    with torch.no_grad():
        for f in range(data.frames):
            scene.frame_state(f)  # every frame's nearest grids built, as in a run's steady state
    for _ in range(5):  # warm-up steps, not timed
        trainer.train_step(stage)
    blocks: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.blocks):
        for reliable in (True, False):
            trainer.reliable = torch.full((data.frames,), reliable)
            t0 = time.perf_counter()
            for _ in range(args.steps):
                trainer.train_step(stage)
            blocks[reliable].append(1000 * (time.perf_counter() - t0) / args.steps)
    print(f"{data.persons} people, {preset.trainer.rays} rays, {args.threads} thread(s), "
          f"{args.blocks} blocks of {args.steps} steps each:")
    for reliable, ms in blocks.items():
        print(f"  {'reliable' if reliable else 'unreliable':10s} median {statistics.median(ms):6.1f} ms per step "
              f"(blocks {', '.join(f'{m:.0f}' for m in ms)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
