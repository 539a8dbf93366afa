"""Lazy Adam for per-frame embeddings: a step moves only the frames it was given.

Each training step renders one frame, so only that frame's pose gets an image gradient; the
temporal and prior terms give every other frame a tiny gradient. Plain Adam normalises those
tiny gradients to full-size steps and keeps moving every frame by momentum, so poses drift
between the steps that actually see them. Here each frame row has its own moments and step
count (as ``torch.optim.SparseAdam`` does for embeddings), and rows not named are untouched.
"""

from __future__ import annotations

import torch
from torch import Tensor


class FrameAdam:
    """Adam over tensors whose first axis is the frame; ``step(frames)`` updates those rows."""

    def __init__(self, params: dict[str, tuple[Tensor, float]], betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = {name: p for name, (p, _) in params.items()}
        self.lr = {name: lr for name, (_, lr) in params.items()}
        self.betas, self.eps = betas, eps
        self.state = {
            name: {"m": torch.zeros_like(p), "v": torch.zeros_like(p), "t": torch.zeros(p.shape[0], device=p.device)}
            for name, p in self.params.items()
        }

    def zero_grad(self) -> None:
        for p in self.params.values():
            p.grad = None

    @torch.no_grad()
    def step(self, frames: Tensor) -> None:
        """Adam update of rows ``frames`` (1-D long) of every parameter that has a gradient."""
        b1, b2 = self.betas
        for name, p in self.params.items():
            if p.grad is None:
                continue
            s = self.state[name]
            g = p.grad[frames]
            s["t"][frames] += 1
            t = s["t"][frames].reshape(-1, *([1] * (p.dim() - 1)))
            m = s["m"][frames].mul_(b1).add_(g, alpha=1 - b1)
            v = s["v"][frames].mul_(b2).addcmul_(g, g, value=1 - b2)
            s["m"][frames], s["v"][frames] = m, v
            step = self.lr[name] * (m / (1 - b1**t)) / ((v / (1 - b2**t)).sqrt() + self.eps)
            p[frames] -= step

    def state_dict(self) -> dict:
        return {name: {k: v.clone() for k, v in s.items()} for name, s in self.state.items()}

    def load_state_dict(self, state: dict) -> None:
        for name, s in state.items():
            for k, v in s.items():
                self.state[name][k].copy_(v)
