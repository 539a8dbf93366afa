"""The optimisation loop on a tiny synthetic clip: 2 frames of 48x48, one Anny body.

Images and masks are rasterised from the posed body, so the scene can really be fitted. One
30-step run is shared: it must lower the image loss, and a run interrupted at step 20 (cancel)
then resumed from its checkpoint by a fresh trainer must reproduce it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from multiply.body.anny_body import AnnyBody
from multiply.fields.background import BackgroundConfig
from multiply.fields.person import PersonFieldConfig
from multiply.progress import Canceled, CancelToken, MultiplyError
from multiply.rendering.camera import Camera, look_at
from multiply.rendering.raster import instance_masks, interpolate, rasterize, vertex_normals
from multiply.training.bodies import BodyInit
from multiply.training.build import build_scene
from multiply.training.data import RaySampler, SceneData
from multiply.training.model import SamplerConfig, SceneConfig
from multiply.training.trainer import Trainer, TrainerConfig

F_, H, W = 2, 48, 48
SCENE = SceneConfig(
    fields=PersonFieldConfig(resolution=16, channels=8, hidden=32),
    background=BackgroundConfig(resolution=16, channels=8, hidden=32, samples=4),
    sampler=SamplerConfig(coarse=12, fine=8, spread=4),
)
TRAIN = TrainerConfig(
    steps=30, rays=128, eikonal_points=64, checkpoint_every=10, seed=3,
    lr_pose=2e-4, lr_translation=1e-4, lr_shape=5e-4,  # slow bodies: few nearest-vertex grid rebuilds
)


def _cameras() -> Camera:
    R, t = look_at(torch.tensor([0.0, -3.5, 0.0]), torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]))
    K = torch.tensor([[80.0, 0.0, W / 2], [0.0, 80.0, H / 2], [0.0, 0.0, 1.0]])
    return Camera(K.expand(F_, 3, 3).clone(), R.expand(F_, 3, 3).clone(), t.expand(F_, 3).clone(), W, H)


def _make_data(body: AnnyBody) -> SceneData:
    cams = _cameras()
    shape = body.default_shape()
    pose = torch.zeros(F_, 1, 21, 3)
    pose[1, 0, body.joint_names.index("left_shoulder"), 1] = -0.4
    trans = torch.zeros(F_, 1, 3)
    trans[1, 0, 0] = 0.05
    images = torch.zeros(F_, H, W, 3, dtype=torch.uint8)
    masks = torch.zeros(F_, 1, H, W, dtype=torch.bool)
    with torch.no_grad():
        for f in range(F_):
            v, faces = body.forward(shape, pose[f], trans[f]).vertices[0], body.faces
            frags = rasterize([v], [faces], cams[f])
            colour = interpolate(frags, [v], [faces], cams[f], [vertex_normals(v, faces) * 0.4 + 0.5])
            image = torch.where(frags.mask[..., None], colour, torch.tensor([0.2, 0.3, 0.4]))
            images[f] = (image * 255).round().byte()
            masks[f] = instance_masks(frags, 1)
    return SceneData(images, masks, cams, BodyInit(shape, pose, trans), [0, 1])


@pytest.fixture(scope="module")
def data(body) -> SceneData:
    d = _make_data(body)
    assert d.masks.sum() > 300  # the body is really in view
    return d


def _scene(data, body):
    torch.manual_seed(0)  # field initialisation
    return build_scene(data, body, SCENE, torch.device("cpu"), sdf_resolution=24)


@torch.no_grad()
def _image_loss(scene, data) -> float:
    """rgb + mask L1 over every other pixel of every frame, without jitter."""
    scene.eval()
    sampler = RaySampler(data, rays=1)
    ys, xs = torch.meshgrid(torch.arange(0, H, 2), torch.arange(0, W, 2), indexing="ij")
    total = 0.0
    for f in range(data.frames):
        batch = sampler.batch_at(f, xs.flatten(), ys.flatten(), torch.device("cpu"))
        out = scene.render(f, batch.origins, batch.dirs)
        total += float((out.rgb - batch.rgb).abs().mean() + (out.opacity - batch.masks).abs().mean())
    scene.train()
    return total / data.frames


@pytest.fixture(scope="module")
def one_go(data, body):
    scene = _scene(data, body)
    before = _image_loss(scene, data)
    result = Trainer(scene, data, TRAIN, None).fit()
    return scene, result, before, _image_loss(scene, data)


@pytest.fixture(scope="module")
def interrupted(data, body, tmp_path_factory):
    """Steps 0 -> 20 with checkpoints, canceled from the progress callback after step 20."""
    path = tmp_path_factory.mktemp("ckpt") / "checkpoint.pt"
    token = CancelToken()
    trainer = Trainer(_scene(data, body), data, TRAIN, path)

    def on_step(event):
        if event.step == 20:
            token.cancel()

    with pytest.raises(Canceled):
        trainer.fit(on_step, token)
    return trainer, path


def test_loss_decreases(one_go):
    _, result, before, after = one_go
    assert result.steps == 30 and [h["step"] for h in result.history] == [10, 20, 30]
    assert after < 0.6 * before, (before, after)
    assert all(torch.isfinite(torch.tensor(h["loss"])) for h in result.history)


def test_same_seed_same_history(one_go, interrupted):
    trainer, _ = interrupted
    assert trainer.step == 20
    assert trainer.history == one_go[1].history[:2]


def test_cancel_before_start_does_nothing(one_go, data):
    scene = one_go[0]
    state = {k: v.clone() for k, v in scene.state_dict().items()}
    token = CancelToken()
    token.cancel()
    trainer = Trainer(scene, data, TRAIN, None)
    with pytest.raises(Canceled):
        trainer.fit(cancel=token)
    assert trainer.step == 0
    assert all(torch.equal(v, scene.state_dict()[k]) for k, v in state.items())


def test_resume_from_checkpoint_continues_the_same_run(one_go, interrupted, data, body):
    _, path = interrupted
    steps = []
    resumed = Trainer(_scene(data, body), data, TRAIN, path).fit(lambda e: steps.append(e.step))
    assert resumed.resumed_from_step == 20 and resumed.steps == 30
    assert steps == list(range(21, 31))  # only the remaining steps were run
    expected = one_go[1].history
    assert [h["step"] for h in resumed.history] == [h["step"] for h in expected]
    for got, want in zip(resumed.history, expected, strict=True):
        for key, value in want.items():
            assert got[key] == pytest.approx(value, abs=1e-6, rel=0), (got["step"], key)


def test_scene_data_validation(data):
    init = data.init
    with pytest.raises(MultiplyError) as err:
        SceneData(data.images[:1], data.masks, data.cameras, init, [0])
    assert err.value.code == "invalid_input"
    short = BodyInit(init.shape, init.pose[:1], init.translation)
    with pytest.raises(MultiplyError) as err:
        SceneData(data.images, data.masks, data.cameras, short, [0, 1])
    assert err.value.code == "invalid_input"
    two = BodyInit(init.shape.repeat(2, 1), init.pose.repeat(1, 2, 1, 1), init.translation.repeat(1, 2, 1))
    with pytest.raises(MultiplyError) as err:
        SceneData(data.images, data.masks, data.cameras, two, [0, 1])
    assert err.value.code == "invalid_input"
    nobody = BodyInit(init.shape[:0], init.pose[:, :0], init.translation[:, :0])
    with pytest.raises(MultiplyError) as err:
        SceneData(data.images, data.masks[:, :0], data.cameras, nobody, [0, 1])
    assert err.value.code == "no_people_found"


def test_surface_level_follows_beta(data, body):
    """Meshes are extracted (and people kept apart) where the renderer draws the silhouette."""
    import dataclasses

    from multiply.fields.density import silhouette_level

    scene = _scene(data, body)
    beta = float(scene.density.beta.detach())
    assert scene.surface_level() == pytest.approx(silhouette_level(beta, SCENE.silhouette_radius))
    with torch.no_grad():
        scene.density.raw.fill_(0.002 - scene.density.beta_min)  # a sharper density: a thinner shell
    assert 0.0 < scene.surface_level() < silhouette_level(beta, SCENE.silhouette_radius)
    flat = build_scene(data, body, dataclasses.replace(SCENE, silhouette_radius=None), torch.device("cpu"), sdf_resolution=24)
    assert flat.surface_level() == 0.0


def _lit(scene, light=(1.0, 0.0, 0.0)):
    """Set the scene's shading to ambient 0.5 + 0.5 * (n . light) (orders 0 and 1 only)."""
    from multiply.fields.shading import _C0, _C1

    x, y, z = light
    with torch.no_grad():
        c = torch.zeros(9, 3)
        c[0], c[1], c[2], c[3] = 0.5 / _C0, 0.5 * y / _C1, 0.5 * z / _C1, 0.5 * x / _C1
        scene.shading.coeffs.copy_(c)
    return scene


def _render_frame(scene, data, f):
    scene.eval()
    sampler = RaySampler(data, rays=1)
    ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    with torch.no_grad():
        batch = sampler.batch_at(f, xs.flatten(), ys.flatten(), torch.device("cpu"))
        out = scene.render(f, batch.origins, batch.dirs)
    scene.train()
    return out


def test_shading_starts_as_the_plain_colour_field_and_lights_along_the_body_normal(data, body):
    import dataclasses

    from multiply.fields.shading import ShadingConfig

    shaded = _scene(data, body)
    torch.manual_seed(0)
    plain = build_scene(data, body, dataclasses.replace(SCENE, shading=ShadingConfig(kind="none")), torch.device("cpu"), sdf_resolution=24)
    for scene in (shaded, plain):  # a sharp surface: body pixels opaque, no background mixed in
        with torch.no_grad():
            scene.density.raw.fill_(0.005 - scene.density.beta_min)
    a, b = _render_frame(shaded, data, 0), _render_frame(plain, data, 0)
    assert torch.allclose(a.rgb, b.rgb, atol=1e-6)
    # Lit from +x (the image's right: the camera looks along +y), the person's colour is the
    # unshaded colour times 0.5 + 0.5 n.x of the body normal at that pixel.
    lit = _render_frame(_lit(shaded), data, 0)
    v = body.forward(body.default_shape(), data.init.pose[0], data.init.translation[0]).vertices[0]
    cam = data.cameras[0]
    frags = rasterize([v], [body.faces], cam)
    n = interpolate(frags, [v], [body.faces], cam, [vertex_normals(v, body.faces)]).reshape(-1, 3)
    person = frags.mask.reshape(-1) & (b.opacity[:, 0] > 0.99) & (b.rgb.mean(-1) > 0.05)
    ratio = (lit.rgb[person] / b.rgb[person]).mean(-1)
    expected = 0.5 + 0.5 * torch.nn.functional.normalize(n[person], dim=-1)[:, 0]
    assert person.sum() > 100
    assert torch.corrcoef(torch.stack([ratio, expected]))[0, 1] > 0.8  # 0.87: a sample takes its nearest vertex's normal
    assert float((ratio - expected).abs().median()) < 0.05


def test_export_writes_albedo_and_per_frame_shaded_colours(data, body, tmp_path):
    from multiply.evaluation.loaders import load_reconstruction_record
    from multiply.export.marching import ExtractConfig
    from multiply.export.reconstruction import extract_people, write_people, write_poses

    scene = _lit(_scene(data, body))
    (person,) = extract_people(scene, ExtractConfig(coarse=16, fine=32), ["p0"])
    assert person.shaded.shape == (data.frames, len(person.canonical), 3)
    albedo = person.colors.astype(float)
    lighter = person.canonical[:, 0] > np.median(person.canonical[:, 0])  # the body's +x side
    ratio = person.shaded[0].astype(float).mean(-1) / np.maximum(albedo.mean(-1), 1)
    assert ratio[lighter].mean() > ratio[~lighter].mean() + 0.1
    # Frame 1 turns the left arm: its vertices change shading, the legs do not.
    change = np.abs(person.shaded[1].astype(int) - person.shaded[0].astype(int)).max(-1)
    assert (change > 8).sum() > 20 and np.median(change) <= 2
    write_people(tmp_path, [person], [0, 1], posed_glb=False)
    write_poses(tmp_path, scene, ["p0"], [0, 1])
    with np.load(tmp_path / "people" / "p0" / "posed.npz") as z:
        assert z["colors"].shape == person.shaded.shape and np.array_equal(z["albedo"], person.colors)
    mesh = load_reconstruction_record(tmp_path).meshes[0]
    assert np.array_equal(mesh.colors_at(1), person.shaded[1])


def test_pose_code_and_appearance_latent_train_and_export_per_frame(data, body):
    """With both conditionings on, training still fits the clip; each frame's exported mesh is
    the canonical mesh moved onto that frame's pose-conditioned surface, then skinned, and
    carries that frame's colours."""
    import dataclasses

    from multiply.deformation.skinning import forward_skin_points
    from multiply.export.marching import ExtractConfig
    from multiply.export.reconstruction import extract_people, pose_corrected

    fields = dataclasses.replace(SCENE.fields, pose_dim=4, appearance_dim=2)
    torch.manual_seed(0)
    scene = build_scene(data, body, dataclasses.replace(SCENE, fields=fields), torch.device("cpu"), sdf_resolution=24)
    before = _image_loss(scene, data)
    pose_map = scene.fields.pose_map.detach().clone()
    Trainer(scene, data, TRAIN, None).fit()
    assert _image_loss(scene, data) < 0.6 * before
    assert (scene.fields.pose_map - pose_map).abs().max() > 0  # the code's map is trained
    latents = scene.fields.appearance.detach()
    assert (latents[0] - latents[1]).abs().max() > 1e-3  # one latent per frame
    codes = [scene.pose_code(f) for f in range(data.frames)]
    assert codes[0].shape == (1, 4) and (codes[0] - codes[1]).abs().max() > 0  # frame 1 raises an arm

    (person,) = extract_people(scene, ExtractConfig(coarse=16, fine=32), ["p0"])
    level = scene.surface_level()
    canonical = torch.from_numpy(person.canonical).float()
    with torch.no_grad():
        (corrected,) = pose_corrected(scene, [canonical], level)
        (chunked,) = pose_corrected(scene, [canonical], level, chunk=97)  # chunks reassemble in order
        torch.testing.assert_close(chunked, corrected)
        for f in range(data.frames):
            off = scene.fields.sdf(corrected[f][None], codes[f])[0] - level
            plain = scene.fields.sdf(canonical[None], codes[f])[0] - level
            # Two Newton steps on a piecewise-bilinear field settle nearly every vertex; one near
            # a cell edge can stall (an Ice Lake run left one at 2.6 of 18 mm), so the bulk is
            # held to a tenth of the uncorrected offset and the worst vertex to a quarter.
            err, start = off.abs(), plain.abs().max()
            assert torch.quantile(err, 0.99) < 1e-4 + 0.1 * start, (f, torch.quantile(err, 0.99), start)
            assert err.max() < 1e-4 + 0.25 * start, (f, err.max(), start)
        b = scene.bodies
        skin = (canonical, b.canonical().vertices[0], b.body.skinning_weights, b.canonical_to_posed_all()[:, 0])
        posed = forward_skin_points(*skin, k=scene.config.deformer.forward_k, per_batch=corrected)
    np.testing.assert_allclose(person.posed, posed.numpy(), atol=1e-5)
    assert person.shaded is not None and (person.shaded[0] != person.shaded[1]).any()


def test_bf16_decoders_train_the_clip_and_are_scoped_to_the_training_step(data, body):
    """``precision="bf16"`` runs the decoders in bfloat16 during each training step only, and
    still fits the clip; the scene's decoders are float32 again afterwards."""
    import dataclasses

    from multiply.fields.encoding import BatchedMLP

    scene = _scene(data, body)
    before = _image_loss(scene, data)
    seen = []
    trainer = Trainer(scene, data, dataclasses.replace(TRAIN, precision="bf16"), None)
    trainer.hooks.append(lambda step, stage: seen.append(scene.background.decoder.compute_dtype))
    step = trainer.train_step
    trainer.train_step = lambda stage: (seen.append(scene.fields.geometry.compute_dtype), step(stage))[1]
    trainer.fit()
    assert _image_loss(scene, data) < 0.6 * before
    assert set(seen[0::2]) == {None} and set(seen[1::2]) == {torch.bfloat16}  # hooks fp32, steps bf16
    assert all(m.compute_dtype is None for m in scene.modules() if isinstance(m, BatchedMLP))
    with pytest.raises(ValueError, match="unknown precision"), scene.decoder_precision("fp8"):
        pass


def test_precision_choices_of_the_command_line_and_api_are_the_trainers(tmp_path):
    import dataclasses

    from multiply.cli import PRECISION_CHOICES
    from multiply.pipeline import ReconstructOptions, reconstruct
    from multiply.training.model import PRECISIONS
    from service.schemas import JobOptions

    assert set(PRECISION_CHOICES) == set(PRECISIONS)
    assert set(JobOptions.model_fields["precision"].annotation.__args__) == set(PRECISIONS)
    # The worker builds ReconstructOptions(**options): every API option must be one of its fields.
    assert set(JobOptions.model_fields) <= {f.name for f in dataclasses.fields(ReconstructOptions)}
    with pytest.raises(MultiplyError) as err:
        reconstruct(tmp_path / "missing.mp4", tmp_path / "out", ReconstructOptions(precision="fp8"))
    assert err.value.code == "invalid_options" and "bf16" in err.value.message
    assert not (tmp_path / "out").exists()


def test_a_frozen_shape_is_posed_once_and_follows_its_updates(body):
    """``BodyParams.canonical`` reuses the canonical bodies while the shape takes no gradient,
    recomputes them when the shape's values change, and keeps the autograd path when the shape
    is being optimised."""
    from multiply.body.base import canonical_body
    from multiply.training.bodies import BodyParams

    init = BodyInit(body.default_shape().expand(2, -1).clone(), torch.zeros(3, 2, 21, 3), torch.zeros(3, 2, 3))
    bodies = BodyParams(body, init)
    bodies.set_trainable(poses=True, shape=False)
    assert bodies.pose.requires_grad and bodies.translation.requires_grad and not bodies.shape.requires_grad
    first = bodies.canonical()
    assert bodies.canonical() is first and first.vertices.grad_fn is None
    with torch.no_grad():
        bodies.shape[1, 0] += 0.2  # what an optimiser step does: in place
    moved = bodies.canonical()
    assert moved is not first
    assert torch.allclose(moved.vertices, canonical_body(body, bodies.shape.detach()).vertices)
    assert torch.equal(moved.vertices[0], first.vertices[0]) and not torch.allclose(moved.vertices[1], first.vertices[1])
    bodies.set_trainable(poses=True, shape=True)
    grad = bodies.canonical()
    assert grad is not moved and grad.vertices.requires_grad
    grad.vertices.sum().backward()
    assert bodies.shape.grad is not None and bodies.shape.grad.abs().sum() > 0


def _two_people(body, apart: float) -> SceneData:
    """The clip with a second copy of its person ``apart`` metres along x (no mask of its own)."""
    base = _make_data(body)
    init = base.init
    shape = init.shape.expand(2, -1).clone()
    trans = torch.cat([init.translation, init.translation + torch.tensor([apart, 0.0, 0.0])], 1)
    masks = torch.cat([base.masks, torch.zeros_like(base.masks)], 1)
    return SceneData(base.images, masks, base.cameras, BodyInit(shape, init.pose.expand(-1, 2, -1, -1).clone(), trans), [0, 1])


@pytest.mark.parametrize("frames", [1, 2])
def test_a_contact_step_refines_its_frames_bodies_only(body, frames):
    """A contact stage's step refines ``Stage.frames`` distinct frames: two overlapping people,
    one step; exactly that many frames' poses and translations move, and no field does."""
    from multiply.training.schedule import Schedule, Stage

    data = _two_people(body, 0.12)  # 12 cm apart: overlapping
    scene = _scene(data, body)
    schedule = Schedule([Stage("contact", 1, fields=False, poses=True, mode="contact", frames=frames)])
    trainer = Trainer(scene, data, dataclasses.replace(TRAIN, schedule=schedule, lr_translation=1e-2), None)
    pose, translation = scene.bodies.pose.detach().clone(), scene.bodies.translation.detach().clone()
    fields = [p.detach().clone() for p in scene.fields.parameters()]
    terms = trainer.fit().history[-1]
    assert terms["interpenetration"] > 0  # the people really overlap
    moved = ((scene.bodies.translation.detach() - translation).abs().amax((1, 2)) > 0) | (
        (scene.bodies.pose.detach() - pose).abs().amax((1, 2, 3)) > 0)
    assert int(moved.sum()) == frames
    assert all(torch.equal(a, b.detach()) for a, b in zip(fields, scene.fields.parameters(), strict=True))


def test_field_overlap_is_zero_apart_and_training_on_it_separates_the_surfaces(body):
    """``overlap_term``: two people 1.5 m apart give exactly 0; 12 cm apart their learned
    surfaces (the body-shaped start) overlap, and steps on that term alone, fields only, shrink it."""
    from multiply.training.contact import overlap_term

    far = _scene(_two_people(body, 1.5), body)
    with torch.no_grad():
        assert float(overlap_term(far, far.frame_state(0), torch.Generator().manual_seed(0))) == 0.0
    scene = _scene(_two_people(body, 0.12), body)
    scene.bodies.set_trainable(poses=False, shape=False)  # the bodies stay: one frame state serves every step
    state = scene.frame_state(0)

    def measure() -> float:
        with torch.no_grad():
            return float(overlap_term(scene, state, torch.Generator().manual_seed(1), points=2048))

    before = measure()
    assert before > 1e-3  # mean depth of the shallower surface, metres: the bodies really overlap
    opt = torch.optim.Adam(scene.fields.parameters(), lr=5e-3)
    gen = torch.Generator().manual_seed(2)
    for _ in range(20):
        opt.zero_grad()
        overlap_term(scene, state, gen).backward()
        opt.step()
    assert measure() < 0.5 * before


def test_the_overlap_weight_adds_the_term_to_a_rendering_step(body):
    """With ``LossWeights.overlap`` set, a rendering step on two people reports the term (and
    without it, does not compute it)."""
    from multiply.training.schedule import LossWeights

    data = _two_people(body, 0.12)
    runs = {}
    for w in (0.0, 1.0):
        cfg = dataclasses.replace(TRAIN, steps=1, weights=LossWeights(overlap=w))
        runs[w] = Trainer(_scene(data, body), data, cfg, None).fit().history[-1]
    assert "overlap" not in runs[0.0] and runs[1.0]["overlap"] > 0


def test_an_unreliable_frame_moves_its_pose_by_the_same_gradient_and_no_field(data, body):
    """Confidence-guided alternation: a step on an unreliable frame builds no graph to the field
    parameters (no field gradient, no field moves) and skips the field-only regularisers, yet
    hands the pose exactly the gradient a full step on the same rays computes."""
    from multiply.training.schedule import Schedule, Stage

    schedule = Schedule([Stage("alternate", 1, fields=True, poses=True, alternate=True)])
    cfg = dataclasses.replace(TRAIN, schedule=schedule)
    grads, fields_moved, terms = {}, {}, {}
    for reliable in (True, False):
        scene = _scene(data, body)
        trainer = Trainer(scene, data, cfg, None)
        trainer.reliable = torch.full((data.frames,), reliable)
        before = [p.detach().clone() for p in scene.fields.parameters()]
        flags = [p.requires_grad for p in trainer._field_params]
        terms[reliable] = trainer.train_step(schedule.stages[0])
        grads[reliable] = scene.bodies.pose.grad.clone()
        fields_moved[reliable] = any(not torch.equal(a, b) for a, b in zip(before, scene.fields.parameters(), strict=True))
        if not reliable:
            assert all(p.grad is None for p in trainer._field_params)
            assert [p.requires_grad for p in trainer._field_params] == flags  # restored after the step
    assert fields_moved[True] and not fields_moved[False]
    assert "eikonal" in terms[True] and "eikonal" not in terms[False]
    assert grads[True].abs().amax() > 0
    torch.testing.assert_close(grads[False], grads[True], rtol=1e-4, atol=1e-8)
