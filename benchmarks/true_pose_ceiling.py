"""What the engine reaches when the poses are right: the true bodies, never moved.

Geometry, image and mask figures of a ``preview`` run depend on both the learned fields and the
poses they are skinned with. This runs the engine on a synthetic scene with the ground-truth
bodies (``--init-noise 0 --no-body-fit --fixed-bodies``) and the ground-truth masks, so what
is left is the fields' own error, and scores it with ``multiply evaluate`` beside any other
runs of the same scene (``--compare``): the gap between the two is what better poses can buy.

    python benchmarks/true_pose_ceiling.py --scene /work/bench/2p_hug_static_32f_256px \\
        --out /tmp/true_pose [--compare /work/bench/2p_hug_static_32f_256px/run_engine__GT_masks]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from multiply.evaluation.protocol import evaluate
from multiply.pipeline import ReconstructOptions, reconstruct

METRICS = ("v_iou", "chamfer_cm", "p2s_cm", "nc", "psnr", "seg_iou", "mpjpe_mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` directory")
    ap.add_argument("--out", type=Path, required=True, help="where the true-pose run goes (resumed if there)")
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--compare", type=Path, action="append", default=[], help="other reconstructions of the scene")
    args = ap.parse_args()
    opts = ReconstructOptions(preset=args.preset, init_from=str(args.scene / "gt"), init_noise=0.0,
                              body_fit=False, refine_bodies=False)
    t0 = time.perf_counter()
    reconstruct(args.scene / "video.mp4", args.out, opts)
    print(f"true-pose run: {time.perf_counter() - t0:.0f} s -> {args.out}")
    print(f"{'run':48s} " + " ".join(f"{m:>10s}" for m in METRICS))
    for run in [args.out, *args.compare]:
        m = evaluate(run, args.scene / "gt")
        cells = " ".join(f"{m[k]:10.3f}" if m.get(k) is not None else f"{'-':>10s}" for k in METRICS)
        print(f"{str(run)[-48:]:48s} {cells}", flush=True)


if __name__ == "__main__":
    main()
