"""The report's loss plot: which curves it draws."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
from PIL import Image

from multiply.export.report import _plot_losses, plotted_losses
from multiply.training.schedule import LossWeights


def _history() -> list[dict]:
    # As the trainer logs it: bookkeeping keys, then unweighted terms; 'depth_order' only in
    # the contact stages, 'tv' logged but always 0 in this run.
    rows = []
    for step in range(10, 110, 10):
        row = {"step": step, "stage": 0 if step < 50 else 1, "rgb": 0.1, "mask": 0.05, "eikonal": 0.02,
               "overlap": 1e-3 if step > 20 else 0.0, "tv": 0.0, "loss": 0.2}
        if step in (60, 70):
            row = {"step": step, "stage": 2, "depth_order": 0.01, "interpenetration": 0.003, "loss": 0.01}
        rows.append(row)
    return rows


def test_plotted_losses_are_the_logged_terms_in_weight_order():
    keys = plotted_losses(_history())
    assert keys[0] == "loss"
    # every logged positive term, including the field overlap term the old fixed list missed
    assert set(keys) == {"loss", "rgb", "mask", "eikonal", "overlap", "depth_order", "interpenetration"}
    order = [f.name for f in fields(LossWeights)]
    assert keys[1:] == sorted(keys[1:], key=order.index)
    assert "tv" not in keys and "step" not in keys and "stage" not in keys


def test_every_loss_weight_is_plotted_when_logged():
    # A term added to LossWeights later is plotted without touching the report.
    row = {"step": 1, "stage": 0, "loss": 1.0, **{f.name: 0.5 for f in fields(LossWeights)}}
    assert plotted_losses([row]) == ["loss"] + [f.name for f in fields(LossWeights)]
    assert plotted_losses([]) == []


def test_loss_plot_is_written(tmp_path):
    path = tmp_path / "losses.png"
    _plot_losses(_history(), path)
    img = np.asarray(Image.open(path))
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 300
    assert img[..., :3].std() > 5  # not a blank canvas
