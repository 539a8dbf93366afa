"""A 10-minute video goes through the preview decode within its frame budget.

    python benchmarks/long_video.py [--minutes 10] [--source VIDEO] [--out long.mp4]

Writes a long clip by looping a real video (default ``walking_1p.mp4`` from the shared data)
at 30 fps, then runs the pipeline's decoder with the ``preview`` preset's budget and prints
the frames kept, the decode time and the peak RSS: memory must stay bounded by the budget,
not the length of the video.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import cv2


def write_long(source: Path, out: Path, minutes: float, side: int = 320) -> int:
    cap = cv2.VideoCapture(str(source))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        h, w = frame.shape[:2]
        s = side / max(h, w)
        frames.append(cv2.resize(frame, (round(w * s) // 2 * 2, round(h * s) // 2 * 2)))
    if not frames:
        raise SystemExit(f"{source}: no frames")
    total = int(minutes * 60 * 30)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    for i in range(total):
        k = i % (2 * len(frames) - 2) if len(frames) > 1 else 0  # ping-pong loop, no jump
        writer.write(frames[k if k < len(frames) else 2 * len(frames) - 2 - k])
    writer.release()
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--source", type=Path, default=Path("/work/shared/data/videos/walking_1p.mp4"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/long.mp4"))
    args = ap.parse_args()
    from multiply.presets import get_preset
    from multiply.video.decode import decode

    args.out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    total = write_long(args.source, args.out, args.minutes)
    print(f"wrote {args.out}: {total} frames ({args.minutes:g} min at 30 fps) in {time.perf_counter() - t0:.1f} s")
    preset = get_preset("preview")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    decoded = decode(args.out, preset.max_frames, preset.max_side)
    seconds = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"decode (preview budget {preset.max_frames} frames, {preset.max_side} px): kept {len(decoded.indices)} frames "
          f"{decoded.indices[:3]}…{decoded.indices[-2:]}, {decoded.frames.shape}, {seconds:.1f} s, "
          f"peak RSS {rss:.0f} MB (before decode {rss0:.0f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
