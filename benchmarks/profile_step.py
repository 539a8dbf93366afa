"""Per-iteration time breakdown of one training step of the preview preset.

    python benchmarks/profile_step.py SCENE_DIR [--steps 30] [--threads 1] [--train-shape] [--rays N] [--ops N]

SCENE_DIR is a ``multiply synth`` output. Builds the preview scene from the ground truth
(default init noise), then times the phases of ``Trainer.train_step`` for the joint stage:
per-frame state (posing, nearest-vertex lookups), the coarse no-gradient surface search, the
gradient pass (inverse skinning + fields), compositing + background, losses (incl. eikonal),
backward, and the optimiser steps. Prints milliseconds per step and the share of each phase.
As in a run after its body fit, the shape is frozen (``Preset.keep_fitted_shape``) unless
``--train-shape`` is given. Every frame's nearest-vertex grids are built before the timed steps:
a real run builds them on a frame's first visit and rebuilds them only when the body has moved
(90 builds in a 600-step preview run on the 2-person hug, about 7 s in all), so a short profile
that built them on the way would charge "frame state" with a third of the step.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import defaultdict
from pathlib import Path

import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", type=Path)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-shape", action="store_true", help="optimise the body shape too")
    ap.add_argument("--rays", type=int, default=None, help="rays per step (default: the preview preset's)")
    ap.add_argument("--ops", type=int, default=0, metavar="N",
                    help="also print the N operators with the most self CPU time (torch.profiler)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from multiply.body import load_body_model
    from multiply.init_from import load_init
    from multiply.presets import get_preset
    from multiply.rendering.volume import (
        composite,
        own_alpha,
        ray_box_intersect,
        stratified,
        surface_samples,
    )
    from multiply.training.build import build_scene
    from multiply.training.data import SceneData
    from multiply.training.trainer import Trainer
    from multiply.video.decode import decode

    preset = get_preset("preview")
    if args.rays:
        preset.trainer = dataclasses.replace(preset.trainer, rays=args.rays)
    decoded = decode(args.scene / "video.mp4", preset.max_frames, preset.max_side)
    images = torch.from_numpy(decoded.frames)
    H, W = images.shape[1:3]
    gt = load_init(args.scene / "gt", decoded.indices, (W, H), 1.0, 0)
    data = SceneData(images, gt.masks, gt.cameras, gt.init, decoded.indices)
    body = load_body_model("anny")
    scene = build_scene(data, body, preset.scene, torch.device("cpu"), preset.sdf_resolution)
    trainer = Trainer(scene, data, preset.trainer, None)
    weights = trainer.config.weights
    cfg = scene.config.sampler
    times: dict[str, float] = defaultdict(float)

    def lap(name: str, t0: float) -> float:
        t = time.perf_counter()
        times[name] += t - t0
        return t

    scene.train()
    with torch.no_grad():
        for f in range(data.frames):
            scene.frame_state(f)  # the steady state of a run: every frame's nearest grids built
    profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) if args.ops else None
    for i in range(args.steps + 3):
        if i == 3:  # warm-up steps excluded
            times.clear()
            start = time.perf_counter()
            if profiler is not None:
                profiler.start()
        t = time.perf_counter()
        frame = int(torch.randint(data.frames, (1,), generator=trainer.generator))
        scene.bodies.set_trainable(poses=True, shape=args.train_shape)
        batch = trainer.sampler.sample(frame, trainer.generator, trainer.device)
        state = scene.frame_state(frame)
        t = lap("frame state (posing, nearest lookups)", t)
        o, d = batch.origins, batch.dirs
        t_near, t_far, hit = ray_box_intersect(o, d, state.box_centre, state.box_axes, state.box_half)
        with torch.no_grad():
            t_c = stratified(t_near, t_far, cfg.coarse, True, trainer.generator)
            sdf_c, _, ok_c = scene._query(state, o, d, t_c, hit, colour=False)
            sdf_c = torch.where(ok_c, sdf_c, torch.ones_like(sdf_c))
            ts = surface_samples(t_c, sdf_c, t_near, t_far, cfg.band, cfg.fine, cfg.spread, True, trainer.generator)
        t = lap("coarse surface search (no grad)", t)
        sdf, rgb, ok = scene._query(state, o, d, ts, hit, colour=True)
        t = lap("gradient pass: inverse skinning + fields", t)
        sigma = scene.density(sdf) * ok
        alpha = own_alpha(ts, sigma)
        ts = torch.where(hit[..., None], ts, torch.full_like(ts, float("inf")))
        frame_idx = torch.full((o.shape[0],), frame, dtype=torch.long)
        bg = scene.background(o - scene.scene_centre, d, frame_idx)
        out = composite(ts, alpha, rgb, bg)
        t = lap("density, background, compositing", t)
        terms = trainer._losses(batch, out, state, weights)
        loss = sum(getattr(weights, k) * v for k, v in terms.items() if getattr(weights, k) != 0.0)
        t = lap("losses (incl. eikonal)", t)
        trainer.opt_fields.zero_grad(set_to_none=True)
        trainer.opt_body.zero_grad(set_to_none=True)
        trainer.opt_frames.zero_grad()
        loss.backward()
        t = lap("backward", t)
        trainer.opt_fields.step()
        if args.train_shape:
            trainer.opt_body.step()
        trainer.opt_frames.step(torch.tensor([frame]))
        lap("optimiser steps", t)
    total = time.perf_counter() - start
    if profiler is not None:
        profiler.stop()
    print(f"{args.steps} joint steps, {preset.trainer.rays} rays, {data.persons} people, {args.threads} thread(s): "
          f"{1000 * total / args.steps:.0f} ms per step")
    for name, sec in sorted(times.items(), key=lambda kv: -kv[1]):
        print(f"  {name:45s} {1000 * sec / args.steps:7.1f} ms  {100 * sec / total:5.1f} %")
    if profiler is not None:
        print("(the profiler's own overhead inflates the step time above)")
        print(profiler.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.ops))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
