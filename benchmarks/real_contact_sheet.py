"""Contact sheet of reconstructions of real videos, for a reader to judge.

    python benchmarks/real_contact_sheet.py OUT.png RUN_DIR [RUN_DIR ...]

Each RUN_DIR is a ``multiply reconstruct VIDEO --out RUN_DIR`` output. Per run, one band: the
report's input frames with the instance masks over them (``report/frames_masks.png``), then a
volume render of a training frame (``renders/``) and the turntable of every person's mesh
(``report/turntable_*.png``), with the run's name and its person count written on it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

WIDTH = 1536


def _fit(img: np.ndarray, width: int) -> np.ndarray:
    return cv2.resize(img, (width, max(1, round(img.shape[0] * width / img.shape[1]))), interpolation=cv2.INTER_AREA)


def _row(images: list[np.ndarray], height: int) -> np.ndarray:
    scaled = [cv2.resize(i, (max(1, round(i.shape[1] * height / i.shape[0])), height), interpolation=cv2.INTER_AREA) for i in images]
    return np.concatenate(scaled, 1)


def band(run: Path) -> np.ndarray:
    """One run's band, WIDTH pixels wide."""
    parts = []
    masks = cv2.imread(str(run / "report" / "frames_masks.png"))
    if masks is not None:
        parts.append(_fit(masks, WIDTH))
    second = []
    renders = sorted((run / "renders").glob("*.png"))
    if renders:
        second.append(cv2.imread(str(renders[len(renders) // 2])))
    second += [cv2.imread(str(p)) for p in sorted((run / "report").glob("turntable_*.png"))]
    second = [s for s in second if s is not None]
    if second:
        row = _row(second, 256)
        parts.append(_fit(row, WIDTH) if row.shape[1] > WIDTH else np.pad(row, ((0, 0), (0, WIDTH - row.shape[1]), (0, 0))))
    out = np.concatenate(parts, 0) if parts else np.zeros((64, WIDTH, 3), np.uint8)
    people = len(json.loads((run / "report.json").read_text()).get("people", [])) if (run / "report.json").is_file() else 0
    label = f"{run.name}: {people} person mesh(es)"
    cv2.putText(out, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(out, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    sheet = np.concatenate([band(Path(r)) for r in argv[1:]], 0)
    cv2.imwrite(argv[0], sheet)
    print(f"wrote {argv[0]} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
