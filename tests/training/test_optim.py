"""FrameAdam against torch's Adam as the oracle: a row updated alone follows Adam exactly,
rows not named never move, and a saved state resumes identically."""

from __future__ import annotations

import torch

from multiply.training.optim import FrameAdam


def _grads(steps: int, shape, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=g) for _ in range(steps)]


def test_rows_follow_torch_adam_and_others_stay():
    x = torch.zeros(4, 3, 2, requires_grad=True)
    opt = FrameAdam({"x": (x, 0.05)})
    ref_rows = [torch.zeros(3, 2, requires_grad=True) for _ in range(4)]
    ref_opts = [torch.optim.Adam([r], lr=0.05) for r in ref_rows]
    schedule = [1, 1, 3, 1, 3, 3, 1]  # frames 0 and 2 are never touched
    for g, frame in zip(_grads(len(schedule), (4, 3, 2)), schedule, strict=True):
        x.grad = g.clone()
        opt.step(torch.tensor([frame]))
        ref_rows[frame].grad = g[frame].clone()
        ref_opts[frame].step()
    with torch.no_grad():
        for f in (1, 3):
            torch.testing.assert_close(x[f], ref_rows[f], rtol=1e-4, atol=1e-5)  # float32 rounding order differs
        assert torch.equal(x[0], torch.zeros(3, 2)) and torch.equal(x[2], torch.zeros(3, 2))
    assert opt.state["x"]["t"].tolist() == [0, 4, 0, 3]


def test_state_dict_round_trip_resumes_identically():
    grads = _grads(6, (5, 2), seed=1)
    a = torch.zeros(5, 2, requires_grad=True)
    oa = FrameAdam({"a": (a, 0.1)})
    for g in grads[:3]:
        a.grad = g
        oa.step(torch.tensor([2]))
    b = a.detach().clone().requires_grad_(True)
    ob = FrameAdam({"a": (b, 0.1)})
    ob.load_state_dict(oa.state_dict())
    for g in grads[3:]:
        for x, o in ((a, oa), (b, ob)):
            x.grad = g
            o.step(torch.tensor([2, 4]))
    assert torch.equal(a, b)


def test_parameter_without_gradient_is_skipped():
    x = torch.ones(3, 2, requires_grad=True)
    opt = FrameAdam({"x": (x, 0.1)})
    opt.zero_grad()
    opt.step(torch.tensor([0]))
    assert torch.equal(x.detach(), torch.ones(3, 2)) and opt.state["x"]["t"].sum() == 0
