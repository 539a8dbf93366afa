"""How the cost of a ``preview`` run grows with frames, people and resolution.

    python benchmarks/cost_scaling.py --work /work/bench [--steps 60] [--fit-iterations 40]

Runs the real pipeline (``reconstruct`` with ``--init-from`` the ground truth, GT masks, engine
only) on synthetic scenes, shortened to ``--steps`` optimisation steps and ``--fit-iterations``
body-fit iterations, and reads the stage timings from ``report.json``. The cost of a full
preview run is then ``fit_iterations_preview x (body fit s / iteration) + steps_preview x
(optimise s / step) + build + export``: the per-step and per-iteration costs are flat over a
run, so the short run measures them. Three sweeps around the benchmark scene (2 people, hug,
32 frames, 256 px): frames 8/16/32, people 1/2/3 (32 frames, 256 px), resolution 128/256/384 px
(2 people, decoded from a 512 px render). Scenes are generated with ``multiply synth`` when
absent. Writes ``benchmarks/cost_scaling.json`` and ``docs/cost_scaling.png``.

Figures are wall-clock seconds on whatever machine runs it, with its load; compare rows of one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASE = {"people": 2, "motion": "hug", "frames": 32, "side": 256}
SWEEPS = {
    "frames": [{**BASE, "frames": n} for n in (8, 16, 32)],
    "people": [{**BASE, "people": 1, "motion": "walk"}, BASE, {**BASE, "people": 3}],
    "resolution": [{**BASE, "side": s, "render": 512} for s in (128, 256, 384)],
}


def scene_dir(work: Path, people: int, motion: str, render: int) -> Path:
    from multiply.synthetic import synth

    d = work / f"{people}p_{motion}_static_32f_{render}px"
    if not (d / "gt" / "body_params.npz").is_file():
        synth(d, people=people, frames=32, size=render, seed=0, motion=motion)
    return d


def measure(work: Path, case: dict, steps: int, fit_iterations: int) -> dict:
    import multiply.presets as presets
    from multiply.pipeline import ReconstructOptions, reconstruct

    scene = scene_dir(work, case["people"], case["motion"], case.get("render", 256))
    full = presets.get_preset("preview")
    original = presets.get_preset

    def shortened(name: str):
        p = original(name)
        p.max_frames, p.max_side = case["frames"], case["side"]
        p.fit = dataclasses.replace(p.fit, iterations=fit_iterations)
        return p

    presets.get_preset = shortened
    try:
        with tempfile.TemporaryDirectory() as tmp:
            opts = ReconstructOptions(preset="preview", init_from=str(scene / "gt"), steps=steps,
                                      prompting=False, alternation=False, contact=False)
            t0 = time.perf_counter()
            rep = reconstruct(scene / "video.mp4", Path(tmp), opts).report
            wall = time.perf_counter() - t0
    finally:
        presets.get_preset = original
    t = rep["timings_s"]
    per_step, per_iter = t["optimise"] / steps, t.get("body_fit", 0.0) / fit_iterations
    projected = full.fit.iterations * per_iter + full.trainer.steps * per_step + t["build"] + t["export"]
    return {**case, "wall_s": wall, "optimise_s_per_step": per_step, "fit_s_per_iteration": per_iter,
            "build_s": t["build"], "export_s": t["export"],
            "projected_preview_s": projected}


def plot(rows: dict, path: Path) -> None:
    """Top: projected minutes of a full preview run. Bottom: ms per training step and per fit iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex="col")
    for col, (sweep, key, label) in enumerate([("frames", "frames", "frames"), ("people", "people", "people"),
                                               ("resolution", "side", "image side (px)")]):
        xs = [r[key] for r in rows[sweep]]
        top, bottom = axes[0, col], axes[1, col]
        top.plot(xs, [r["projected_preview_s"] / 60 for r in rows[sweep]], "o-")
        bottom.plot(xs, [r["optimise_s_per_step"] * 1000 for r in rows[sweep]], "s-", label="training step")
        bottom.plot(xs, [r["fit_s_per_iteration"] * 1000 for r in rows[sweep]], "^--", label="body-fit iteration")
        for ax in (top, bottom):
            ax.set_ylim(bottom=0)
            ax.grid(alpha=0.3)
        bottom.set_xlabel(label)
        bottom.set_xticks(xs)
    axes[0, 0].set_ylabel("projected preview run (min)")
    axes[1, 0].set_ylabel("ms")
    axes[1, 0].legend(fontsize=8)
    fig.suptitle("preview cost; 2 people, hug, 32 frames, 256 px unless varied (2-core CPU)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("bench_work"))
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--fit-iterations", type=int, default=40)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "cost_scaling.json")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "cost_scaling.png")
    ap.add_argument("--plot-only", action="store_true", help="redraw the plot from --out without running")
    args = ap.parse_args()
    if args.plot_only:
        plot(json.loads(args.out.read_text())["rows"], args.plot)
        return
    rows: dict[str, list] = {}
    cache: dict[str, dict] = {}
    print(f"{'sweep':10s} {'people':>6s} {'frames':>6s} {'side':>5s} {'ms/step':>8s} {'fit ms/it':>9s} {'build s':>7s} "
          f"{'export s':>8s} {'preview min':>11s}")
    for sweep, cases in SWEEPS.items():
        rows[sweep] = []
        for case in cases:
            key = json.dumps(case, sort_keys=True)
            if key not in cache:
                cache[key] = measure(args.work, case, args.steps, args.fit_iterations)
            r = cache[key]
            rows[sweep].append(r)
            print(f"{sweep:10s} {r['people']:6d} {r['frames']:6d} {r['side']:5d} {r['optimise_s_per_step'] * 1000:8.0f} "
                  f"{r['fit_s_per_iteration'] * 1000:9.0f} {r['build_s']:7.1f} {r['export_s']:8.1f} "
                  f"{r['projected_preview_s'] / 60:11.1f}", flush=True)
    args.out.write_text(json.dumps({"steps": args.steps, "fit_iterations": args.fit_iterations, "rows": rows}, indent=1))
    plot(rows, args.plot)
    print(f"wrote {args.out} and {args.plot}")


if __name__ == "__main__":
    main()
