"""``reconstruct(video, out_dir, options, progress, cancel)``: the whole method, end to end.

decode -> initial bodies and masks (``--init-from`` a synthetic ground truth, or the perception
front-end) -> layered optimisation -> export. Progress is reported through a callback, cancel
is polled every step, and a checkpoint under ``out_dir`` makes a second call with the same
``out_dir`` resume where the first stopped.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from multiply.memory import PeakMemory
from multiply.progress import CancelToken, MultiplyError, ProgressCallback, ProgressEvent
from multiply.rendering.camera import Camera
from multiply.video.decode import decode

if TYPE_CHECKING:
    from multiply.perception.perceive import PerceptionConfig

PERCEPTION_SIDE = 512  # px: BlazePose misses small people at the preview's 256 px
STAGE_SPAN = {"decode": (0.0, 0.02), "init": (0.02, 0.08), "optimise": (0.08, 0.92), "export": (0.92, 1.0)}


@dataclass
class ReconstructOptions:
    """What a user chooses for one run (the CLI flags and the API's ``options``)."""

    preset: str = "preview"
    people: int | None = None
    focal: float | None = None
    segmenter: str = "prompted"
    # BlazePose landmark model for perception (raw video): "full", or "heavy" (better on people
    # in contact, 2-3x slower; docs/perception.md, *Landmark model*).
    landmark_model: str = "full"
    device: str = "auto"
    # Field decoders' precision while training: "fp32", or "bf16" (GPU tensor cores;
    # TrainerConfig.precision). Not yet timed on a GPU, so not the CUDA default.
    precision: str = "fp32"
    seed: int = 0
    posed_meshes: bool = False
    init_from: str | None = None
    init_noise: float = 1.0
    init_masks: str = "gt"  # with init_from: "gt" masks, or "bodies" (segment from the initial bodies)
    steps: int | None = None  # override the preset's step count
    checkpoint_every: int | None = None  # checkpoint interval (steps); else $MULTIPLY_CHECKPOINT_EVERY or the preset
    prompting: bool = True  # progressive re-prompting of the segmenter (paper 3.3)
    alternation: bool = True  # confidence-guided alternating updates (paper 3.4)
    contact: bool = True  # depth-order and interpenetration refinement stages (paper 3.5), the learned surfaces' overlap term, and the body fit's interpenetration term if enabled
    keypoints: bool = False  # keypoint term in the rendering stages too (the body fit always uses detections)
    body_fit: bool = True  # fit the initial bodies to the masks before training (multiply.training.silhouette)
    refine_bodies: bool = True  # False: no stage moves the bodies (poses you trust, e.g. motion capture)


@dataclass
class Reconstruction:
    """Summary of a finished run."""

    out_dir: Path
    people: list[dict]
    report: dict = field(default_factory=dict)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise MultiplyError("device_unavailable", "--device cuda was asked for but torch sees no CUDA device")
    if name not in ("cpu", "cuda"):
        raise MultiplyError("invalid_options", f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device(name)


class _Reporter:
    """Maps stage-local progress to overall progress and forwards it."""

    def __init__(self, callback: ProgressCallback | None) -> None:
        self.callback = callback

    def __call__(self, stage: str, frac: float, metrics: dict | None = None, step: int = 0, total: int = 1, eta: float | None = None) -> None:
        if self.callback is None:
            return
        lo, hi = STAGE_SPAN[stage.split(":")[0]]
        self.callback(ProgressEvent(stage, step, total, lo + (hi - lo) * frac, eta, metrics or {}))


def reconstruct(
    video: Path, out_dir: Path, options: ReconstructOptions | None = None,
    progress: ProgressCallback | None = None, cancel: CancelToken | None = None,
) -> Reconstruction:
    """Reconstruct every person in ``video`` into ``out_dir``."""
    from multiply.perception.perceive import perception_config
    from multiply.presets import get_preset

    opts = options or ReconstructOptions()
    preset = get_preset(opts.preset)
    perception = perception_config(opts.landmark_model)  # a bad name fails here, before decoding
    if opts.steps is not None:
        preset.trainer = dataclasses.replace(preset.trainer, steps=opts.steps, schedule=None)
    from multiply.training.model import PRECISIONS

    if opts.precision not in PRECISIONS:
        raise MultiplyError("invalid_options", f"unknown precision {opts.precision!r}; use one of {', '.join(PRECISIONS)}")
    preset.trainer = dataclasses.replace(preset.trainer, seed=opts.seed, precision=opts.precision)
    every = opts.checkpoint_every or int(os.environ.get("MULTIPLY_CHECKPOINT_EVERY", "0") or 0)
    if every:
        preset.trainer = dataclasses.replace(preset.trainer, checkpoint_every=max(1, every))
    device = resolve_device(opts.device)
    memory = PeakMemory.start(device)
    torch.manual_seed(opts.seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = _Reporter(progress)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    report("decode", 0.0)
    # Raw video: decode larger for perception (small people), then downscale in _initialise.
    side = preset.max_side if opts.init_from else max(preset.max_side, PERCEPTION_SIDE)
    decoded = decode(Path(video), preset.max_frames, side)
    timings["decode"] = time.perf_counter() - t0
    if cancel:
        cancel.raise_if_cancelled()

    t0 = time.perf_counter()
    report("init", 0.0)
    data, person_ids = _initialise(decoded, opts, preset.max_side, perception)
    timings["init"] = time.perf_counter() - t0
    return _optimise_and_export(data, person_ids, preset, opts, device, out_dir, report, cancel, timings, memory)


def _initialise(decoded, opts: ReconstructOptions, max_side: int, perception_cfg: PerceptionConfig):
    """Initial bodies, masks and cameras: from a ground truth, or from perception (run with
    ``perception_cfg``, built and checked before decoding)."""
    from multiply.training.data import SceneData

    images = torch.from_numpy(decoded.frames)
    H, W = images.shape[1:3]
    if opts.init_from is not None:
        from multiply.init_from import load_init

        gt = load_init(Path(opts.init_from), decoded.indices, (W, H), opts.init_noise, opts.seed)
        return SceneData(images, gt.masks, gt.cameras, gt.init, decoded.indices, keypoints=gt.keypoints), gt.person_ids
    from multiply.body import load_body_model
    from multiply.perception import camera_for, fit_bodies, perceive

    # Perception runs at the decoded (larger) size; the optimisation at the preset's size.
    perception = perceive(decoded.frames, opts.people, config=perception_cfg)
    focal = opts.focal * decoded.scale if opts.focal else None
    camera = camera_for(H, W, focal)
    init = fit_bodies(perception, camera, load_body_model("anny"))
    s = min(1.0, max_side / max(H, W))
    w, h = int(round(W * s)), int(round(H * s))
    frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in decoded.frames])
    F, P = perception.masks.shape[:2]
    prior = np.stack([[cv2.resize(perception.masks[f, p], (w, h), interpolation=cv2.INTER_AREA) for p in range(P)] for f in range(F)])
    K = camera.K.clone()
    K[0] *= w / W
    K[1] *= h / H
    cameras = Camera(K.expand(F, 3, 3).clone(), camera.R.expand(F, 3, 3).clone(), camera.t.expand(F, 3).clone(), w, h)
    prior_t = torch.from_numpy(prior).float()
    # Placeholder masks until the segmenter is prompted with the fitted bodies (_setup_prompting).
    kp = torch.from_numpy(perception.keypoints).float().clone()
    kp[..., 0] *= w / W
    kp[..., 1] *= h / H
    data = SceneData(
        torch.from_numpy(frames), prior_t > 0.5, cameras, init, decoded.indices, mask_prior=prior_t,
        keypoints=kp,
    )
    return data, [str(i) for i in perception.ids]


def _optimise_and_export(
    data, person_ids, preset, opts, device, out_dir, report, cancel, timings, memory: PeakMemory
) -> Reconstruction:
    from multiply.body import load_body_model
    from multiply.export import reconstruction as export
    from multiply.training.bodies import save_bodies
    from multiply.training.build import build_scene
    from multiply.training.trainer import Trainer

    body = load_body_model("anny").to(device)
    checkpoint = out_dir / "checkpoint.pt"
    fresh = not checkpoint.exists()
    initial = None
    t0 = time.perf_counter()
    prior_note = _mask_prior(body, data, opts)
    if prior_note is not None:
        timings["mask_prior"] = time.perf_counter() - t0
    if fresh:
        # The bodies the run starts from (perception's fit, or the perturbed --init-from truth),
        # for scoring what the optimisation adds (`multiply bench` scores them for raw videos).
        save_bodies(out_dir / "initial_bodies.npz", data.init)
        t0 = time.perf_counter()
        initial = _initial_masks(body, data, preset, opts)
        timings["initial_masks"] = time.perf_counter() - t0

    def on_fit_step(step: int, total: int) -> None:
        report("init", step / total, step=step, total=total)
        if cancel:
            cancel.raise_if_cancelled()

    fit_summary = _fit_bodies(body, data, preset, opts, out_dir, fresh, timings, on_fit_step)
    if initial is not None and fit_summary is not None:
        # Re-prompt with the fitted bodies: their masks and keypoints are far better prompts
        # than the initial bodies' (the start of progressive prompting, paper 3.3).
        t0 = time.perf_counter()
        initial = _initial_masks(body, data, preset, opts)
        timings["initial_masks"] += time.perf_counter() - t0

    t0 = time.perf_counter()
    scene = build_scene(data, body, preset.scene, device, preset.sdf_resolution)
    timings["build"] = time.perf_counter() - t0
    trainer_cfg = preset.trainer
    if not opts.keypoints:
        trainer_cfg = dataclasses.replace(trainer_cfg, weights=dataclasses.replace(trainer_cfg.weights, keypoints=0.0))
    schedule = training_schedule(preset, opts, data.persons, fitted=fit_summary is not None or opts.init_from is None)
    trainer_cfg = dataclasses.replace(trainer_cfg, schedule=schedule)
    trainer = Trainer(scene, data, trainer_cfg, checkpoint)
    if initial is not None:
        trainer.refreshes.append(initial)
    _register_prompting(trainer, scene, data, preset, opts)

    def on_step(event: ProgressEvent) -> None:
        report(f"optimise:{event.stage.split(':')[-1]}", event.progress, event.metrics, event.step, event.total, event.eta_s)

    t0 = time.perf_counter()
    result = trainer.fit(on_step, cancel)
    timings["optimise"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    report("export", 0.0)
    people = export.extract_people(scene, preset.extract, person_ids)
    export.write_people(out_dir, people, data.frame_ids, opts.posed_meshes)
    export.write_scene(out_dir, people, data)
    export.write_poses(out_dir, scene, person_ids, data.frame_ids)
    export.write_cameras(out_dir, data)
    mesh_ids = export.write_masks(out_dir, people, data, "mesh_masks")
    final = _final_segmentation(scene, people, data, preset, opts, result.steps)
    if final is None:  # the run's masks are its meshes': written again, not rasterised again
        export.write_ids(out_dir, mesh_ids, data.frame_ids, "masks")
    else:
        trainer.refreshes.append(final)
        export.write_instance_masks(out_dir, data.masks, data.frame_ids)
    rendered = export.write_renders(out_dir, scene, data, preset.render_frames)
    timings["export"] = time.perf_counter() - t0
    report("export", 1.0)
    summary = [{"id": p.id, "vertices": int(len(p.canonical)), "faces": int(len(p.faces))} for p in people]
    rep = {
        "config": _jsonable(dataclasses.asdict(preset)),
        "options": dataclasses.asdict(opts),
        "device": str(device),
        "frames": data.frame_ids,
        "people": summary,
        "timings_s": timings,
        "stage_seconds": result.stage_seconds,
        "resumed_from_step": result.resumed_from_step,
        "steps": result.steps,
        "loss_history": result.history,
        "rendered_frames": rendered,
        **memory.read(),  # peak_rss_mb, peak_cuda_mb, peak_memory_scope: this run's, not the process's
        "beta": float(scene.density.beta.detach()),
        "confidence": [dataclasses.asdict(r) for r in trainer.refreshes],
        "body_fit": fit_summary,
        "mask_prior": prior_note,
    }
    (out_dir / "report.json").write_text(json.dumps(rep, indent=1))
    from multiply.export.report import write_report

    write_report(out_dir, data.images.numpy(), data.frame_ids, people)
    return Reconstruction(out_dir, summary, rep)


def fits_bodies(opts: ReconstructOptions, preset) -> bool:
    """Whether the body fit (``multiply.training.silhouette``) runs before training: with
    ``--init-from`` bodies (unless ``--no-body-fit``), not on perception's bodies, which
    perception's own fit already fitted to the keypoints (``Preset.refit_perception``).
    Either way the bodies count as fitted for ``training_schedule``: perception's fit also
    set the shape from every frame at once."""
    return opts.body_fit and (opts.init_from is not None or preset.refit_perception)


def training_schedule(preset, opts: ReconstructOptions, persons: int, fitted: bool):
    """The stages of one run: the full method's schedule unless both schemes are off.

    With ``fitted`` (the body fit ran, or was restored on a resume) and
    ``preset.keep_fitted_shape``, no stage updates the body shape: the fit, which sees every
    frame at once, sets it, and the rendering stages only drift it (see ``Preset``). Without
    ``opts.refine_bodies`` no stage moves the bodies at all, and the inter-person stages, which
    only move bodies, are left out.
    """
    from multiply.training.schedule import default_schedule, multiply_schedule

    steps = preset.trainer.steps
    if opts.alternation or opts.contact:
        contact = min(preset.contact_steps, max(1, steps // 20)) if opts.contact and persons > 1 else 0
        schedule = multiply_schedule(steps, contact, preset.contact_frames)
    else:
        schedule = copy.deepcopy(preset.trainer.schedule) or default_schedule(steps)
    for stage in schedule.stages:
        stage.alternate = stage.alternate and opts.alternation
        if not opts.contact:  # the inter-person terms go together, the learned surfaces' overlap too
            stage.weights = {**stage.weights, "overlap": 0.0}
        stage.shape = stage.shape and not (fitted and preset.keep_fitted_shape) and opts.refine_bodies
        stage.poses = stage.poses and opts.refine_bodies
    if not opts.refine_bodies:
        schedule.stages = [s for s in schedule.stages if s.mode != "contact"]
    return schedule


def _uses_segmenter(opts: ReconstructOptions) -> bool:
    # Re-prompting refines imperfect masks; ground-truth masks would only get worse.
    return not (opts.init_from is not None and opts.init_masks == "gt")


def _mask_prior(body, data, opts: ReconstructOptions) -> str | None:
    """Give the segmenter BlazePose person masks when the bodies were given, not perceived.

    Perception supplies this prior on the raw-video path; with ``--init-from`` and segmented
    masks the landmark model runs on the ROI of each initial body instead (about a second for
    32 frames x 2 people). Returns what was done, for the report; None when no segmenter runs.
    """
    if not _uses_segmenter(opts):
        return None
    if data.mask_prior is not None:
        return "perception"
    from multiply.perception.blazepose import BlazePose
    from multiply.perception.mask_prior import mask_prior_from_bodies
    from multiply.rendering.raster import instance_masks, rasterize
    from multiply.training.bodies import BodyParams

    try:
        model = BlazePose()
    except MultiplyError as exc:  # the prior is optional: say so in the report and go on
        return f"none ({exc.message})"
    bodies = BodyParams(body, data.init).to(data.images.device)
    with torch.no_grad():
        posed = bodies.posed_all()
    kp = posed.keypoints.reshape(data.frames, data.persons, -1, 3).cpu()
    verts = posed.vertices.reshape(data.frames, data.persons, -1, 3).cpu()
    uv = torch.stack([data.cameras[f].project(kp[f])[0] for f in range(data.frames)]).numpy()
    faces = [bodies.body.faces.cpu()] * data.persons
    sil = np.stack([instance_masks(rasterize(list(verts[f]), faces, data.cameras[f]), data.persons).numpy() for f in range(data.frames)])
    prior = mask_prior_from_bodies(data.images.cpu().numpy(), uv, sil, model)
    data.mask_prior = torch.from_numpy(prior)
    return "blazepose landmarks on the initial bodies' ROIs"


def _initial_masks(body, data, preset, opts: ReconstructOptions):
    """Segment every frame prompted by the initial bodies (``data.masks`` in place); None with GT masks."""
    if not _uses_segmenter(opts):
        return None
    from multiply.segmentation import make_segmenter
    from multiply.training.bodies import BodyParams
    from multiply.training.prompting import segment_from_bodies

    bodies = BodyParams(body, data.init).to(data.images.device)
    return segment_from_bodies(bodies, None, data, make_segmenter(opts.segmenter), "body", preset.prompting, 0)


def _fit_bodies(
    body, data, preset, opts: ReconstructOptions, out_dir: Path, fresh: bool, timings: dict, on_step=None
) -> dict | None:
    """Fit the initial bodies to the masks (``data.init`` replaced); kept in body_fit.npz for a resume."""
    from multiply.training.bodies import load_bodies, save_bodies
    from multiply.training.silhouette import fit_to_masks

    path = out_dir / "body_fit.npz"
    if not fresh:
        if path.is_file():  # the checkpoint was built on these bodies
            data.init = load_bodies(path)
            return json.loads(str(np.load(path)["summary"]))
        return None
    path.unlink(missing_ok=True)
    segmented = _uses_segmenter(opts)
    config = preset.fit_segmented if segmented else preset.fit
    if not opts.contact:  # the inter-person terms go together (the ablation's row (c) adds them all)
        config = dataclasses.replace(config, w_interpenetration=0.0)
    if not fits_bodies(opts, preset) or config.iterations <= 0 or (segmented and data.keypoints is None):
        return None
    t0 = time.perf_counter()
    res = fit_to_masks(body, data.init, data.masks.to(data.init.pose.device), data.cameras, config, on_step, data.keypoints)
    timings["body_fit"] = time.perf_counter() - t0
    summary = {
        "masks": "segmented (keypoint terms only)" if segmented else "given", "iterations": len(res.losses), "loss_first": res.losses[0], "loss_last": res.losses[-1],
        "inside_px": res.inside_px, "cover_px": res.cover_px,
    }
    data.init = res.init
    save_bodies(path, res.init, summary=json.dumps(summary))
    return summary


def _final_segmentation(scene, people, data, preset, opts: ReconstructOptions, step: int):
    """The run's instance masks: the segmenter prompted once more, by the exported meshes.

    These are the paper's masks "from SAM after convergence" (sec. 4, instance segmentation):
    the last refresh during training was prompted by coarser meshes from earlier steps. The
    masks replace ``data.masks``; returns the :class:`Refresh`, or None when the run does not
    re-prompt (ground-truth masks, or prompting off), whose masks are then the mesh masks.
    """
    if not _uses_segmenter(opts) or not opts.prompting:
        return None
    from multiply.segmentation import make_segmenter
    from multiply.training.prompting import segment_exported

    meshes = [(p.posed, p.faces) for p in people]
    return segment_exported(scene.bodies, meshes, data, make_segmenter(opts.segmenter), preset.prompting, step)


def _register_prompting(trainer, scene, data, preset, opts: ReconstructOptions) -> None:
    """The re-prompting hook: at :func:`refresh_steps`, new masks and reliable frames."""
    if not _uses_segmenter(opts) or not opts.prompting or not preset.prompting.refreshes:
        return
    from multiply.segmentation import make_segmenter
    from multiply.training.prompting import refresh_masks, refresh_steps

    segmenter = make_segmenter(opts.segmenter)
    cfg = preset.prompting
    total = trainer.schedule.total_steps
    steps = set(refresh_steps(trainer.schedule, cfg.refreshes))

    def hook(step: int, stage) -> None:
        if step not in steps:
            return
        source = "learned" if step >= cfg.learned_after * total else "body"
        record = refresh_masks(scene, data, segmenter, source, cfg, step)
        trainer.refreshes.append(record)
        trainer.reliable = torch.tensor(record.confidence) >= record.threshold
        trainer.sampler.update_boxes()

    trainer.hooks.append(hook)


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | int | str | bool) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
