"""Side-by-side speed and quality of this checkout against an earlier commit, in one run.

    python benchmarks/speedup.py --baseline 4427425 --scene WORK/2p_hug_static_32f_256px \
        --out WORK/speedup [--parallel] [--threads 1] [-- extra reconstruct flags]

The baseline commit is checked out with ``git worktree`` and run from its own source (same
virtualenv, ``PYTHONPATH`` pointing at the worktree); this checkout runs from ``multiply``
here. Both reconstruct the same synthetic scene with the same flags (default: the engine
benchmark's ``--preset preview --init-from GT --no-prompting --no-alternation --no-contact``)
and are scored by this checkout's evaluator. ``--parallel`` runs the two at once with
``--threads`` torch threads each, so they share the machine's conditions (load, thermal); the
figures are printed and written to ``OUT/speedup.json``: wall time per run (from its own start to
its own exit) and the sum of the stage times each run records in its report.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINE_FLAGS = ["--preset", "preview", "--no-prompting", "--no-alternation", "--no-contact", "--quiet"]


def _worktree(commit: str, where: Path) -> Path:
    if not (where / "multiply").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit], check=True)
    return where


def _command(source: Path, scene: Path, out: Path, extra: list[str]) -> list[str]:
    code = "import sys; from multiply.cli import main; sys.exit(main())"
    return [sys.executable, "-c", code, "reconstruct", str(scene / "video.mp4"), "--out", str(out),
            "--init-from", str(scene / "gt"), *ENGINE_FLAGS, *extra]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", required=True, help="commit to compare against")
    ap.add_argument("--scene", type=Path, required=True, help="a `multiply synth` output directory")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--parallel", action="store_true", help="run both at once (one thread each by default)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--score-only", action="store_true", help="score existing OUT/baseline and OUT/current (no wall times)")
    ap.add_argument("extra", nargs="*", help="extra reconstruct flags for both runs (after --)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    runs = {
        "baseline": (_worktree(args.baseline, args.out / "baseline-src"), args.out / "baseline"),
        "current": (ROOT, args.out / "current"),
    }
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads)}
    procs, started, walls = {}, {}, {}
    for name, (src, out) in runs.items():
        if args.score_only:
            break
        if out.exists():
            subprocess.run(["rm", "-rf", str(out)], check=True)
        cmd = _command(src, args.scene, out, args.extra)
        started[name] = time.perf_counter()
        procs[name] = subprocess.Popen(cmd, env={**env, "PYTHONPATH": str(src)}, cwd=src)
        if not args.parallel:
            procs[name].wait()
            walls[name] = time.perf_counter() - started[name]
    while any(name not in walls for name in procs):  # each run's own finishing time
        for name, proc in procs.items():
            if name not in walls and proc.poll() is not None:
                walls[name] = time.perf_counter() - started[name]
                if proc.returncode != 0:
                    print(f"{name} run failed with exit code {proc.returncode}", file=sys.stderr)
                    return 1
        time.sleep(0.5)
    sys.path.insert(0, str(ROOT))
    from multiply.evaluation.protocol import evaluate

    result = {"baseline_commit": args.baseline, "scene": str(args.scene), "parallel": args.parallel,
              "threads_each": args.threads, "flags": ENGINE_FLAGS + args.extra, "runs": {}}
    for name, (_, out) in runs.items():
        metrics = evaluate(out, args.scene / "gt")
        report = json.loads((out / "report.json").read_text())
        result["runs"][name] = {
            "wall_s": walls.get(name), "pipeline_s": sum(report["timings_s"].values()), "optimise_s": report["timings_s"].get("optimise"), "steps": report["steps"],
            "timings_s": report["timings_s"], "peak_rss_mb": report["peak_rss_mb"],
            "metrics": {k: metrics.get(k) for k in ("v_iou", "chamfer_cm", "p2s_cm", "nc", "psnr", "mpjpe_mm", "seg_iou")},
        }
    b, c = result["runs"]["baseline"], result["runs"]["current"]
    result["speedup_wall"] = b["wall_s"] / c["wall_s"] if walls else None
    result["speedup_pipeline"] = b["pipeline_s"] / c["pipeline_s"]  # sum of the stages each run timed itself
    (args.out / "speedup.json").write_text(json.dumps(result, indent=1))
    print(f"{'':10} {'wall s':>8} {'stages s':>8} {'steps':>6} " + " ".join(f"{k:>10}" for k in b["metrics"]))
    for name, r in result["runs"].items():
        wall = f"{r['wall_s']:8.1f}" if r["wall_s"] is not None else f"{'—':>8}"
        print(f"{name:10} {wall} {r['pipeline_s']:8.1f} {r['steps']:6d} " + " ".join(f"{v:10.3f}" for v in r["metrics"].values()))
    if result["speedup_wall"] is not None:
        print(f"speed-up (wall): {result['speedup_wall']:.2f}x")
    print(f"speed-up (sum of timed stages): {result['speedup_pipeline']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
