"""The optimisation loop: stages from a schedule, two optimisers, checkpoints, progress, cancel.

Field parameters (person fields, density, background) and body parameters (pose, translation,
shape) have separate Adam optimisers, so a stage can update either or both. A checkpoint with
model, optimiser and random-generator state is written atomically every ``checkpoint_every``
steps; ``fit`` resumes from it when present, so a killed or redelivered run continues where it
stopped. Runs are deterministic for a seed (one frame per step, drawn from a seeded generator).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from multiply import losses
from multiply.progress import CancelToken, ProgressEvent
from multiply.training.data import RayBatch, RaySampler, SceneData
from multiply.training.model import FrameState, LayeredScene
from multiply.training.optim import FrameAdam
from multiply.training.schedule import LossWeights, Schedule, Stage, default_schedule


@dataclass
class TrainerConfig:
    """Optimisation settings."""

    steps: int = 1500
    rays: int = 1024
    lr_planes: float = 1e-2
    lr_networks: float = 2e-3
    lr_shading: float = 1e-2  # the scene light's SH coefficients (multiply.fields.shading)
    lr_pose: float = 1.5e-3
    lr_translation: float = 7.5e-4
    lr_shape: float = 5e-3
    eikonal_points: int = 256  # per person, near the canonical body surface
    checkpoint_every: int = 100
    seed: int = 0
    weights: LossWeights = field(default_factory=LossWeights)
    schedule: Schedule | None = None  # None: default_schedule(steps)
    # Field decoders' precision while training: "fp32", or "bf16" (hidden layers in bfloat16
    # for GPU tensor cores; LayeredScene.decoder_precision). CPUs without bfloat16 units run
    # it slower than fp32.
    precision: str = "fp32"


@dataclass
class TrainResult:
    """What the loop measured."""

    history: list[dict[str, float]]  # per logged step: step, stage, loss terms
    stage_seconds: dict[str, float]
    resumed_from_step: int
    steps: int


StepHook = Callable[[int, Stage], None]


@contextmanager
def _without_gradients(params: list[Tensor]) -> Iterator[None]:
    """Autograd records no gradient for ``params`` inside (gradients still flow through them to
    other leaves); their ``requires_grad`` flags are restored on exit."""
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)


class Trainer:
    """Fits a :class:`LayeredScene` to :class:`SceneData`."""

    def __init__(self, scene: LayeredScene, data: SceneData, config: TrainerConfig, checkpoint: Path | None) -> None:
        self.scene = scene
        self.data = data
        self.config = config
        self.schedule = config.schedule or default_schedule(config.steps)
        self.checkpoint = checkpoint
        self.device = scene.scene_centre.device
        self.sampler = RaySampler(data, config.rays)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.opt_fields, self.opt_body, self.opt_frames = self._optimisers()
        self.history: list[dict[str, float]] = []
        self.stage_seconds: dict[str, float] = {}
        self.step = 0
        self.hooks: list[StepHook] = []  # called before each step (e.g. re-prompting)
        self.reliable: Tensor | None = None  # [F] bool: confident frames (None: all)
        self.refreshes: list = []  # re-prompting records (multiply.training.prompting.Refresh)

    def _optimisers(self) -> tuple[torch.optim.Optimizer, torch.optim.Optimizer, FrameAdam]:
        """Fields (planes, networks); the shared body shape; per-frame pose and translation.

        Pose and translation use :class:`FrameAdam`, which moves only the frame a step
        rendered (plain Adam made every other frame drift on its temporal-prior gradient).
        """
        c = self.config
        s = self.scene
        planes = [p for n, p in s.named_parameters() if n.endswith("planes")]
        light = [s.shading.coeffs]
        own = {id(p) for p in planes + light} | {id(p) for p in s.bodies.parameters()}
        nets = [p for p in s.parameters() if id(p) not in own]
        groups = [{"params": planes, "lr": c.lr_planes}, {"params": nets, "lr": c.lr_networks}]
        if s.shading.enabled:  # with shading off the coefficients stay frozen at S = 1
            groups.append({"params": light, "lr": c.lr_shading})
        opt_fields = torch.optim.Adam(groups)
        opt_body = torch.optim.Adam([{"params": [s.bodies.shape], "lr": c.lr_shape, "name": "shape"}])
        opt_frames = FrameAdam({"pose": (s.bodies.pose, c.lr_pose), "translation": (s.bodies.translation, c.lr_translation)})
        return opt_fields, opt_body, opt_frames

    def fit(self, progress: Callable[[ProgressEvent], None] | None = None, cancel: CancelToken | None = None) -> TrainResult:
        resumed = self._load_checkpoint()
        total = self.schedule.total_steps
        start_time = time.perf_counter()
        start_step = self.step
        self.scene.train()
        while self.step < total:
            if cancel is not None:
                cancel.raise_if_cancelled()
            stage_idx, _ = self.schedule.locate(self.step)
            stage = self.schedule.stages[stage_idx]
            for hook in self.hooks:
                hook(self.step, stage)
            t0 = time.perf_counter()
            with self.scene.decoder_precision(self.config.precision):  # hooks and exports stay fp32
                terms = self.train_step(stage)
            self.stage_seconds[stage.name] = self.stage_seconds.get(stage.name, 0.0) + time.perf_counter() - t0
            self.step += 1
            if self.step % 10 == 0 or self.step == total:
                self.history.append({"step": self.step, "stage": stage_idx, **terms})
            if progress is not None:
                done = self.step - start_step
                rate = (time.perf_counter() - start_time) / max(done, 1)
                progress(ProgressEvent(f"optimise:{stage.name}", self.step, total, self.step / total, rate * (total - self.step), terms))
            if self.checkpoint is not None and (self.step % self.config.checkpoint_every == 0 or self.step == total):
                self.save_checkpoint()
        return TrainResult(self.history, self.stage_seconds, resumed, self.step)

    def train_step(self, stage: Stage) -> dict[str, float]:
        """One optimisation step on one frame (a contact stage: ``stage.frames``); returns the loss terms."""
        weights = self.config.weights.with_overrides(stage.weights)
        frame = int(torch.randint(self.data.frames, (1,), generator=self.generator))
        frames = [frame]
        self.scene.bodies.set_trainable(stage.poses, stage.shape)
        unreliable = stage.alternate and self.reliable is not None and not bool(self.reliable[frame])
        step_fields = stage.fields and stage.mode == "render" and not unreliable
        self.opt_fields.zero_grad(set_to_none=True)
        self.opt_body.zero_grad(set_to_none=True)
        self.opt_frames.zero_grad()
        # A step that will not move the fields (a contact step, an unreliable frame of the
        # alternation) builds no graph to their parameters: gradients still reach the bodies
        # through the sample positions, and the field-only regularisers are skipped, which makes
        # such a step about a third cheaper without changing what it updates.
        with _without_gradients([] if step_fields else self._field_params):
            if stage.mode == "contact":
                from multiply.training.contact import contact_terms

                if stage.frames > 1:  # distinct frames, the drawn one first
                    rest = torch.randperm(self.data.frames, generator=self.generator).tolist()
                    frames += [f for f in rest if f != frame][: stage.frames - 1]
                terms = contact_terms(self.scene, self.data, frames, self.generator)
            else:
                batch = self.sampler.sample(frame, self.generator, self.device)
                state = self.scene.frame_state(frame)
                out = self.scene.render(frame, batch.origins, batch.dirs, state, self.generator)
                terms = self._losses(batch, out, state, weights, fields=step_fields)
            loss = sum(getattr(weights, k) * v for k, v in terms.items() if getattr(weights, k) != 0.0)
            loss.backward()
        if step_fields:
            self.opt_fields.step()
        if stage.shape:
            self.opt_body.step()
        if stage.poses:
            self.opt_frames.step(torch.tensor(frames, device=self.scene.bodies.pose.device))
        result = {k: float(v.detach()) for k, v in terms.items()}
        result["loss"] = float(loss.detach())
        return result

    @property
    def _field_params(self) -> list[Tensor]:
        return [p for group in self.opt_fields.param_groups for p in group["params"]]

    def _losses(self, batch: RayBatch, out, state: FrameState, w: LossWeights, fields: bool = True) -> dict[str, Tensor]:
        """The render step's loss terms. ``fields=False`` (the step will not update the fields)
        leaves out the terms that reach nothing else: eikonal, in-shape and TV (the pose code
        enters the SDF detached, so they never reach a pose)."""
        scene = self.scene
        bodies = scene.bodies
        terms: dict[str, Tensor] = {
            "rgb": losses.rgb_l1(out.rgb, batch.rgb),
            "mask": losses.mask_l1(out.opacity, batch.masks),
            "opacity": losses.opacity_bce(out.opacity),
        }
        if fields:
            terms.update(self._field_terms(state, w))
        if w.overlap and len(state.canonical.vertices) > 1:
            from multiply.training.contact import overlap_term

            terms["overlap"] = overlap_term(scene, state, self.generator)
        if bodies.pose.requires_grad and self.data.keypoints is not None and w.keypoints:
            cam = self.data.cameras[batch.frame].to(self.device)
            uv, _ = cam.project(state.body.keypoints)
            target = self.data.keypoints[batch.frame].to(self.device)
            rho = 0.05 * max(self.data.width, self.data.height)
            terms["keypoints"] = losses.keypoints_2d(uv, target, rho)
        if bodies.pose.requires_grad:
            terms["temporal"] = losses.temporal_smoothness(bodies.pose, bodies.translation)
            terms["pose_prior"] = losses.pose_prior(bodies.pose, bodies.init_pose)
            terms["translation_prior"] = losses.translation_prior(bodies.translation, bodies.init_translation)
            terms["shape_prior"] = losses.shape_prior(bodies.shape, bodies.init_shape)
        return terms

    def _field_terms(self, state: FrameState, w: LossWeights) -> dict[str, Tensor]:
        """Regularisers of the fields alone: eikonal near the body surface, in-shape, TV."""
        scene = self.scene
        terms: dict[str, Tensor] = {}
        canon = state.canonical.vertices.detach()
        P, V, _ = canon.shape
        idx = torch.randint(V, (self.config.eikonal_points,), generator=self.generator).to(canon.device)
        pts = canon[:, idx] + torch.randn(P, len(idx), 3, generator=self.generator).to(canon) * 0.03
        terms["eikonal"] = losses.eikonal(scene.fields.sdf_gradient(pts, code=state.pose_code))
        if w.in_shape:
            grid = scene.fields.body_sdf
            u = torch.rand(P, len(idx), 3, generator=self.generator).to(canon)
            inside = grid.lower[:, None] + u * (grid.upper - grid.lower)[:, None]
            body_sdf = scene.fields.body_sdf(inside)
            sdf = scene.fields.sdf(inside, state.pose_code)
            terms["in_shape"] = losses.in_shape(torch.where(body_sdf < -0.02, sdf, torch.zeros_like(sdf)))
        if w.tv:
            terms["tv"] = scene.fields.encoding.tv_loss()
        return terms

    def save_checkpoint(self) -> None:
        assert self.checkpoint is not None
        state = {
            "step": self.step,
            "model": self.scene.state_dict(),
            "opt_fields": self.opt_fields.state_dict(),
            "opt_body": self.opt_body.state_dict(),
            "opt_frames": self.opt_frames.state_dict(),
            "generator": self.generator.get_state(),
            "history": self.history,
            "stage_seconds": self.stage_seconds,
            "reliable": self.reliable,
            "refreshes": self.refreshes,
            "masks": self.data.masks,
            "nearest": self.scene.nearest.state_dict(),
        }
        tmp = self.checkpoint.with_suffix(".tmp")
        self.checkpoint.parent.mkdir(parents=True, exist_ok=True)
        torch.save(state, tmp)
        os.replace(tmp, self.checkpoint)

    def _load_checkpoint(self) -> int:
        if self.checkpoint is None or not self.checkpoint.exists():
            return 0
        state = torch.load(self.checkpoint, map_location=self.device, weights_only=False)
        self.scene.load_state_dict(state["model"])
        # The grids' build vertices: the resumed run answers and rebuilds as the uninterrupted one
        # (a checkpoint without them starts with empty grids: the same quality, not bitwise).
        if state.get("nearest") is not None:
            self.scene.nearest.load_state_dict(state["nearest"])
        else:
            self.scene.nearest.clear()
        self.opt_fields.load_state_dict(state["opt_fields"])
        self.opt_body.load_state_dict(state["opt_body"])
        self.opt_frames.load_state_dict(state["opt_frames"])
        self.generator.set_state(state["generator"])
        self.history = state["history"]
        self.stage_seconds = state["stage_seconds"]
        self.reliable = state.get("reliable")
        self.refreshes = state.get("refreshes", [])
        if state.get("masks") is not None:
            self.data.masks.copy_(state["masks"])
            self.sampler.update_boxes()
        self.step = state["step"]
        return self.step
