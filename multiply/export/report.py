"""``report.html``: what a person looks at to judge a run.

Input frames with the instance masks over time, volume renders, a turntable of every person's
mesh (rasterised with the project's rasteriser, vertex colours, simple shading), loss curves and
the per-refresh segmentation confidence. Images are written next to the page under ``report/``;
the page references them by relative path, so the directory can be copied or served as is.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402

from multiply.export.writer import write_png  # noqa: E402
from multiply.rendering.camera import Camera, look_at  # noqa: E402
from multiply.rendering.raster import interpolate, rasterize, vertex_normals  # noqa: E402

PALETTE = np.array([[230, 80, 60], [60, 130, 230], [80, 190, 90], [230, 190, 50], [170, 90, 200]], np.uint8)


def overlay(image: np.ndarray, ids: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Instance ids (0 background) blended over an RGB frame."""
    out = image.astype(np.float32).copy()
    for p in range(1, int(ids.max()) + 1):
        m = ids == p
        out[m] = (1 - alpha) * out[m] + alpha * PALETTE[(p - 1) % len(PALETTE)]
    return out.clip(0, 255).astype(np.uint8)


def turntable(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, views: int = 8, size: int = 192) -> np.ndarray:
    """A strip of ``views`` renders around the vertical (Z) axis of a canonical mesh."""
    v = torch.from_numpy(vertices).float()
    f = torch.from_numpy(faces).long()
    c = torch.from_numpy(colors[:, :3]).float() / 255.0
    centre = (v.min(0).values + v.max(0).values) / 2
    radius = float((v.max(0).values - v.min(0).values).max()) * 1.6 + 0.5
    n = vertex_normals(v, f)
    tiles = []
    for k in range(views):
        a = 2 * math.pi * k / views
        eye = centre + torch.tensor([radius * math.sin(a), -radius * math.cos(a), 0.0])
        R, t = look_at(eye, centre, torch.tensor([0.0, 0.0, 1.0]))
        cam = Camera.from_focal(size * 1.6, size, size, R, t)
        frags = rasterize([v], [f], cam)
        attrs = interpolate(frags, [v], [f], cam, [torch.cat([c, n], -1)])
        light = (attrs[..., 3:] @ (R.T @ torch.tensor([0.0, 0.0, -1.0]))).abs().clamp(0.3, 1.0)
        rgb = attrs[..., :3] * (0.35 + 0.65 * light[..., None])
        img = torch.where(frags.mask[..., None], rgb, torch.full_like(rgb, 0.95))
        tiles.append((img.clamp(0, 1).numpy() * 255).astype(np.uint8))
    return np.concatenate(tiles, axis=1)


def plotted_losses(history: list[dict]) -> list[str]:
    """The curves the report plots: the total, then every loss term (a field of
    :class:`~multiply.training.schedule.LossWeights`) that the history logs with a positive
    value somewhere, in that class's order. Read from the weights, not listed here, so a new
    term shows up without touching the report; terms that are always 0 (off in this run) and
    the history's bookkeeping keys (step, stage) are left out."""
    from dataclasses import fields

    from multiply.training.schedule import LossWeights

    keys = ["loss"] + [f.name for f in fields(LossWeights)]
    return [k for k in keys if any(h.get(k, 0.0) > 0.0 for h in history)]


def _plot_losses(history: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
    for key in plotted_losses(history):
        pts = [(h["step"], h[key]) for h in history if key in h]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.legend(fontsize=7)
    ax.set_title("losses")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_confidence(refreshes: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
    for r in refreshes:
        ax.plot(r["confidence"], alpha=0.8, label=f"step {r['step']} ({r['source']}, {r['reliable']} reliable)")
        ax.axhline(r["threshold"], color=ax.lines[-1].get_color(), ls=":", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("IoU(M_mesh, M_sam)")
    ax.set_title("per-frame confidence at each re-prompting (dotted: median threshold)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(out: Path, images: np.ndarray, frame_ids: list[int], people: list) -> Path:
    """Write ``out/report.html`` (+ ``out/report/*.png``) from the run's outputs in ``out``."""
    rep = json.loads((out / "report.json").read_text())
    d = out / "report"
    d.mkdir(exist_ok=True)
    picks = sorted(set(np.linspace(0, len(frame_ids) - 1, min(6, len(frame_ids))).round().astype(int).tolist()))
    strip = []
    for i in picks:
        ids = np.array(Image.open(out / "masks" / f"{frame_ids[i]:04d}.png"))
        strip.append(np.concatenate([images[i], overlay(images[i], ids)], axis=0))
    write_png(d / "frames_masks.png", np.concatenate(strip, axis=1))
    for p in people:
        if len(p.faces):
            write_png(d / f"turntable_{p.id}.png", turntable(p.canonical, p.faces, p.colors))
    _plot_losses(rep.get("loss_history", []), d / "losses.png")
    if rep.get("confidence"):
        _plot_confidence(rep["confidence"], d / "confidence.png")
    renders = sorted((out / "renders").glob("*.png"))
    body = [
        "<h1>MultiPly reconstruction</h1>",
        f"<p>{len(people)} people, {len(frame_ids)} frames, preset <b>{html.escape(rep['config']['name'])}</b>, "
        f"device {html.escape(rep['device'])}, {sum(rep['timings_s'].values()):.0f} s, peak RSS {rep['peak_rss_mb']:.0f} MB.</p>",
        "<h2>Input frames and instance masks</h2><img src='report/frames_masks.png'>",
        "<h2>Renders</h2>" + "".join(f"<img src='renders/{r.name}' title='{r.stem}'>" for r in renders),
        "<h2>People</h2>" + "".join(
            f"<h3>person {html.escape(p.id)} — {len(p.canonical)} vertices</h3><img src='report/turntable_{p.id}.png'>"
            f" <a href='people/{p.id}/canonical.glb'>canonical.glb</a>" for p in people if len(p.faces)
        ),
        "<h2>Optimisation</h2><img src='report/losses.png'>",
    ]
    if rep.get("confidence"):
        body.append("<img src='report/confidence.png'>")
    stages = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f}</td></tr>" for k, v in {**rep["timings_s"], **rep["stage_seconds"]}.items())
    body.append(f"<h2>Time (s)</h2><table>{stages}</table>")
    page = (
        "<!doctype html><meta charset='utf-8'><title>MultiPly report</title>"
        "<style>body{font-family:sans-serif;max-width:1400px;margin:2em auto}img{max-width:100%;margin:4px}"
        "td{padding:2px 12px}</style>" + "\n".join(body)
    )
    path = out / "report.html"
    path.write_text(page)
    return path
