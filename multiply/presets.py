"""Named presets: how much data and compute a run uses. ``preview`` is sized for a CPU."""

from __future__ import annotations

from dataclasses import dataclass, field

from multiply.export.marching import ExtractConfig
from multiply.fields.background import BackgroundConfig
from multiply.fields.person import PersonFieldConfig
from multiply.training.model import SamplerConfig, SceneConfig
from multiply.training.prompting import PromptingConfig
from multiply.training.silhouette import SilhouetteFitConfig
from multiply.training.trainer import TrainerConfig


@dataclass
class Preset:
    """A complete run configuration."""

    name: str
    max_frames: int  # frame budget: longer videos are subsampled uniformly
    max_side: int  # longer image side after decoding
    scene: SceneConfig = field(default_factory=SceneConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    extract: ExtractConfig = field(default_factory=ExtractConfig)
    sdf_resolution: int = 64
    render_frames: int = 4  # frames volume-rendered into renders/ for the report
    prompting: PromptingConfig = field(default_factory=PromptingConfig)
    contact_steps: int = 60  # steps of each inter-person refinement stage
    contact_frames: int = 1  # frames each of those steps refines
    fit: SilhouetteFitConfig = field(default_factory=SilhouetteFitConfig)  # body fit to the masks first
    # Body fit when the masks come from the segmenter: keypoints and priors only. Segmented
    # masks from the initial bodies are too poor to fit to (on the hug ablation the mask terms
    # took V-IoU to 0.48, keypoints only to 0.68); the fitted bodies then re-prompt the segmenter.
    fit_segmented: SilhouetteFitConfig = field(default_factory=lambda: SilhouetteFitConfig(w_inside=0.0, w_cover=0.0))
    # After a body fit, the rendering stages leave the shape alone. Updating it through
    # rendering drifted it (1-person walk: height phenotype 0.49 -> 0.52, truth 0.42; joints
    # 45 mm higher; MPJPE 61 mm, 30 mm with the fitted shape kept; 2-person hug MPJPE 18.9 mm,
    # V-IoU 0.712, level with updating it).
    keep_fitted_shape: bool = True
    # Raw video: run the keypoint-only fit above again on perception's bodies. Off: perception's
    # own fit (multiply.perception.fitting) already fitted the same keypoints with priors this
    # fit lacks (BlazePose's 3D bone directions, upright trunks, a shared ground plane), and
    # refitting only moved the bodies off them. Measured (session 20, preview, 1 thread,
    # perception fit -> after the refit, V-IoU / MPJPE mm): 2p wave 0.430 / 87.0 -> 0.414 / 91.0,
    # 2p hug 0.353 / 127.3 -> 0.342 / 128.9, 3p hug 0.429 / 107.8 -> 0.391 / 120.7 (one person
    # 76 -> 114 mm).
    refit_perception: bool = False


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (``preview``, ``standard`` or ``quality``)."""
    if name == "preview":
        return Preset(
            "preview", max_frames=32, max_side=256,
            scene=SceneConfig(fields=PersonFieldConfig(resolution=96), background=BackgroundConfig(resolution=128),
                              sampler=SamplerConfig(coarse=20, fine=16, spread=8)),
            # 1200 steps of 512 rays: the same rays as 600 of 1024, twice the pose and field
            # updates. Session 27, 2-person hug, GT masks, 1 thread, seeds 0 / 1: V-IoU 0.717 /
            # 0.695 -> 0.724 / 0.713, MPJPE 19.8 / 21.4 -> 19.1 / 20.8 mm, NC and PSNR level,
            # about 1.1x the time. The tri-plane at 128 added +0.002-0.005 V-IoU but cost NC 0.01-0.03
            # and 1.2x the time (docs/design.md, *Meshes*).
            trainer=TrainerConfig(steps=1200, rays=512),
            extract=ExtractConfig(coarse=32, fine=128),
        )
    if name == "standard":
        return Preset(
            "standard", max_frames=64, max_side=512,
            scene=SceneConfig(fields=PersonFieldConfig(resolution=128), background=BackgroundConfig(resolution=256)),
            trainer=TrainerConfig(steps=4000, rays=2048),
            extract=ExtractConfig(coarse=32, fine=192),
            sdf_resolution=96,
            prompting=PromptingConfig(refreshes=10),
        )
    if name == "quality":
        return Preset(
            "quality", max_frames=96, max_side=768,
            scene=SceneConfig(fields=PersonFieldConfig(resolution=256, channels=24, hidden=96),
                              background=BackgroundConfig(resolution=384),
                              sampler=SamplerConfig(coarse=32, fine=32, spread=12)),
            trainer=TrainerConfig(steps=12000, rays=4096),
            extract=ExtractConfig(coarse=48, fine=256),
            sdf_resolution=128,
            # The official code re-prompts every 50 of its ~1000 epochs: about 20 rounds.
            prompting=PromptingConfig(refreshes=20),
        )
    from multiply.progress import MultiplyError

    raise MultiplyError("invalid_options", f"unknown preset {name!r}; use preview, standard or quality")
