"""The training ray sampler: rays through random points of their pixels, with the pixels' labels."""

from __future__ import annotations

import torch

from multiply.rendering.camera import Camera
from multiply.training.bodies import BodyInit
from multiply.training.data import RaySampler, SceneData

H, W, F, P = 24, 32, 2, 2


def _data() -> SceneData:
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (F, H, W, 3), generator=g, dtype=torch.uint8)
    masks = torch.zeros(F, P, H, W, dtype=torch.bool)
    masks[:, 0, 4:12, 5:14] = True
    masks[:, 1, 10:20, 16:28] = True
    K = torch.tensor([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]])
    cams = Camera(K.expand(F, 3, 3).clone(), torch.eye(3).expand(F, 3, 3).clone(), torch.zeros(F, 3), W, H)
    init = BodyInit(torch.zeros(P, 4), torch.zeros(F, P, 3, 3), torch.zeros(F, P, 3))
    return SceneData(images, masks, cams, init, list(range(F)))


def test_jittered_rays_stay_in_their_pixel_and_carry_its_labels():
    data = _data()
    sampler = RaySampler(data, rays=4096)
    batch = sampler.sample(1, torch.Generator().manual_seed(3), torch.device("cpu"))
    cell = batch.pixels.floor().long()
    frac = batch.pixels - cell
    assert (frac >= 0).all() and (frac < 1).all()
    # Spread over the whole pixel, not at its centre.
    assert frac.min() < 0.02 and frac.max() > 0.98 and abs(float(frac.mean()) - 0.5) < 0.02
    xs, ys = cell[:, 0], cell[:, 1]
    assert torch.equal(batch.rgb, data.images[1, ys, xs].float() / 255.0)
    assert torch.equal(batch.masks, data.masks[1][:, ys, xs].T.float())
    # Each ray passes through its (jittered) pixel position.
    uv, _ = data.cameras[1].project(batch.origins + 2.0 * batch.dirs)
    assert torch.allclose(uv, batch.pixels, atol=1e-3)


def test_without_jitter_and_for_rendering_rays_go_through_pixel_centres():
    data = _data()
    plain = RaySampler(data, rays=256, jitter=False).sample(0, torch.Generator().manual_seed(1), torch.device("cpu"))
    assert torch.equal(plain.pixels - plain.pixels.floor(), torch.full_like(plain.pixels, 0.5))
    xs, ys = torch.tensor([0, 5, 31]), torch.tensor([0, 7, 23])
    centred = RaySampler(data, rays=3).batch_at(0, xs, ys, torch.device("cpu"))
    assert torch.equal(centred.pixels, torch.stack([xs, ys], -1).float() + 0.5)
