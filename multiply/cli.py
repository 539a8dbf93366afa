"""The ``multiply`` command: synth, reconstruct, evaluate, track, assets, serve, worker.

Errors a user can fix (:class:`multiply.progress.MultiplyError`) print one line on stderr and
exit with code 2; everything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from multiply.progress import MultiplyError, ProgressEvent

# BlazePose landmark models (``multiply.perception.assets.LANDMARK_MODELS``, which imports torch
# through its package: too slow for parsing a command line; a test keeps the two equal).
LANDMARK_CHOICES = ("full", "heavy")
PRECISION_CHOICES = ("fp32", "bf16")  # multiply.training.model.PRECISIONS (kept equal by a test)
LANDMARK_HELP = ("BlazePose landmark model for perception: full (default) or heavy (reads people in "
                 "contact better, 2-3x slower; docs/perception.md)")


def _synth(args: argparse.Namespace) -> int:
    from multiply.synthetic import synth

    synth(
        Path(args.out), people=args.people, frames=args.frames, size=args.size, seed=args.seed,
        motion=args.motion, camera=args.camera, fps=args.fps, focal=args.focal,
    )
    print(f"wrote {args.out}/video.mp4, {args.out}/gt, {args.out}/novel")
    return 0


class _Bar:
    """A one-line terminal progress bar fed by progress events."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.last = ""

    def __call__(self, event: ProgressEvent) -> None:
        width = 30
        filled = int(event.progress * width)
        eta = f" eta {event.eta_s / 60:4.1f} min" if event.eta_s is not None else ""
        loss = f" loss {event.metrics['loss']:.4f}" if "loss" in event.metrics else ""
        line = f"\r[{'#' * filled}{'.' * (width - filled)}] {event.progress * 100:5.1f}% {event.stage} {event.step}/{event.total}{loss}{eta}"
        if line != self.last:
            self.stream.write(line.ljust(100))
            self.stream.flush()
            self.last = line

    def close(self) -> None:
        self.stream.write("\n")


def _reconstruct(args: argparse.Namespace) -> int:
    from multiply.pipeline import ReconstructOptions, reconstruct

    opts = ReconstructOptions(
        preset=args.preset, people=args.people, focal=args.focal, segmenter=args.segmenter,
        landmark_model=args.landmark_model, precision=args.precision,
        device=args.device, seed=args.seed, posed_meshes=args.posed_meshes,
        init_from=args.init_from, init_noise=args.init_noise, init_masks=args.init_masks, steps=args.steps,
        prompting=not args.no_prompting, alternation=not args.no_alternation, contact=not args.no_contact,
        body_fit=not args.no_body_fit, refine_bodies=not args.fixed_bodies,
        checkpoint_every=args.checkpoint_every,
    )
    bar = _Bar() if not args.quiet else None
    try:
        result = reconstruct(Path(args.video), Path(args.out), opts, progress=bar)
    finally:
        if bar:
            bar.close()
    print(json.dumps({"out": str(result.out_dir), "people": result.people}))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from multiply.evaluation.protocol import evaluate

    result = evaluate(Path(args.recon), Path(args.gt), max_frames=args.frames)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            if key not in ("per_person", "notes"):
                print(f"{key:>16}: {value}")
    return 0


def _track(args: argparse.Namespace) -> int:
    from multiply.perception import track

    out = track(Path(args.video), Path(args.out), people=args.people, focal=args.focal, landmark_model=args.landmark_model)
    print(f"wrote {out}")
    return 0


def _assets(args: argparse.Namespace) -> int:
    from multiply import assets

    if args.action == "fetch":
        for line in assets.fetch_all():
            print(line)
    else:
        for line in assets.status():
            print(line)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from multiply.bench import render_table, run_suite

    results = Path(args.results)
    if not args.table_only:
        run_suite(args.suite, Path(args.work), results, threads=args.threads)
    rows = json.loads(results.read_text())
    Path(args.table).write_text(render_table(rows))
    print(f"wrote {args.table} from {results} ({len(rows)} rows)")
    return 0


def _serve(args: argparse.Namespace) -> int:
    from service.cli import serve

    return serve(args.host, args.port) or 0


def _worker(args: argparse.Namespace) -> int:
    from service.cli import worker

    return worker() or 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="multiply", description="Reconstruct several people in 3D from one video.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="generate a synthetic multi-person scene with ground truth")
    s.add_argument("out")
    s.add_argument("--people", type=int, default=2)
    s.add_argument("--frames", type=int, default=16)
    s.add_argument("--size", type=int, default=256)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--motion", default=None)
    s.add_argument("--camera", choices=["static", "orbit"], default="static")
    s.add_argument("--fps", type=float, default=10.0)
    s.add_argument("--focal", type=float, default=None)
    s.set_defaults(func=_synth)

    r = sub.add_parser("reconstruct", help="reconstruct every person in a video")
    r.add_argument("video")
    r.add_argument("--out", required=True)
    r.add_argument("--preset", choices=["preview", "standard", "quality"], default="preview")
    r.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    r.add_argument("--precision", choices=PRECISION_CHOICES, default="fp32",
                   help="field decoders' precision while training (bf16: GPU tensor cores; slower on most CPUs)")
    r.add_argument("--people", type=int, default=None)
    r.add_argument("--focal", type=float, default=None)
    r.add_argument("--segmenter", choices=["prompted", "sam-onnx"], default="prompted")
    r.add_argument("--landmark-model", choices=LANDMARK_CHOICES, default="full", help=LANDMARK_HELP)
    r.add_argument("--init-from", default=None, help="take initial bodies from a synthetic ground truth")
    r.add_argument("--init-noise", type=float, default=1.0)
    r.add_argument("--init-masks", choices=["gt", "bodies"], default="gt",
                   help="with --init-from: ground-truth masks, or segment from the initial bodies")
    r.add_argument("--no-prompting", action="store_true", help="disable progressive re-prompting")
    r.add_argument("--no-alternation", action="store_true", help="disable confidence-guided alternation")
    r.add_argument("--no-contact", action="store_true", help="disable the inter-person terms (depth-order/interpenetration stages, learned-surface overlap)")
    r.add_argument("--no-body-fit", action="store_true", help="skip fitting the initial bodies to the masks")
    r.add_argument("--fixed-bodies", action="store_true",
                   help="never move the initial bodies (with --no-body-fit: poses you trust, e.g. motion capture)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--steps", type=int, default=None, help="override the preset's optimisation steps")
    r.add_argument("--posed-meshes", action="store_true", help="also write people/<id>/posed/<frame>.glb")
    r.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=_reconstruct)

    e = sub.add_parser("evaluate", help="score a reconstruction against a synthetic ground truth")
    e.add_argument("recon")
    e.add_argument("gt")
    e.add_argument("--json", action="store_true")
    e.add_argument("--frames", type=int, default=8, help="frames evaluated (evenly spaced)")
    e.set_defaults(func=_evaluate)

    t = sub.add_parser("track", help="perception only: people, stable tracks, initial body fits")
    t.add_argument("video")
    t.add_argument("--out", required=True)
    t.add_argument("--people", type=int, default=None)
    t.add_argument("--focal", type=float, default=None)
    t.add_argument("--landmark-model", choices=LANDMARK_CHOICES, default="full", help=LANDMARK_HELP)
    t.set_defaults(func=_track)

    a = sub.add_parser("assets", help="fetch or check the pinned model assets")
    a.add_argument("action", choices=["fetch", "status"])
    a.set_defaults(func=_assets)

    b = sub.add_parser("bench", help="run a synthetic benchmark suite and write the results table")
    from multiply.bench import SUITES  # light: the suites are data, torch loads only when one runs

    b.add_argument("--suite", choices=list(SUITES), default="engine")
    b.add_argument("--work", default="benchmarks/out")
    b.add_argument("--results", default="benchmarks/results.json")
    b.add_argument("--table", default="docs/benchmarks.md")
    b.add_argument("--table-only", action="store_true", help="only re-render the table from the results")
    b.add_argument("--threads", type=int, default=2,
                   help="torch CPU threads for every case (default 2): results depend on it, so rows record it")
    b.set_defaults(func=_bench)

    v = sub.add_parser("serve", help="start the HTTP API and one local worker")
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8000)
    v.set_defaults(func=_serve)

    w = sub.add_parser("worker", help="start a reconstruction worker")
    w.set_defaults(func=_worker)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MultiplyError as exc:
        print(f"multiply: error: {exc.message} [{exc.code}]", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
