"""Training data of one video and the ray sampler.

Images are kept as uint8 and converted per batch; masks as bool. Rays are drawn for one frame
per step: a fraction inside the (dilated) boxes around the people, the rest anywhere, so both
the people and the background are learned.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera
from multiply.training.bodies import BodyInit


@dataclass
class SceneData:
    """Frames, per-person masks, cameras and initial bodies of one clip."""

    images: Tensor  # [F, H, W, 3] uint8
    masks: Tensor  # [F, P, H, W] bool
    cameras: Camera  # batched over F
    init: BodyInit
    frame_ids: list[int]  # indices of these frames in the source video
    mask_prior: Tensor | None = None  # [F, P, H, W] float person-mask prior (e.g. BlazePose), optional
    keypoints: Tensor | None = None  # [F, P, 17, 3] detected COCO-17 (x, y, confidence) in pixels, optional

    def __post_init__(self) -> None:
        F = self.images.shape[0]
        checks = {
            "masks": self.masks.shape[0],
            "camera": self.cameras.K.shape[0],
            "initial poses": self.init.pose.shape[0],
            "initial translations": self.init.translation.shape[0],
        }
        for name, n in checks.items():
            if n != F:
                raise MultiplyError("invalid_input", f"{F} frames but {n} {name}: frame counts disagree")
        if self.init.pose.shape[1] == 0 or self.masks.shape[1] == 0:
            raise MultiplyError("no_people_found", "the initialisation contains no people")
        if self.masks.shape[1] != self.init.pose.shape[1]:
            raise MultiplyError(
                "invalid_input",
                f"{self.masks.shape[1]} mask layers but {self.init.pose.shape[1]} initial bodies",
            )

    @property
    def frames(self) -> int:
        return self.images.shape[0]

    @property
    def persons(self) -> int:
        return self.masks.shape[1]

    @property
    def height(self) -> int:
        return self.images.shape[1]

    @property
    def width(self) -> int:
        return self.images.shape[2]


@dataclass
class RayBatch:
    """Rays of one frame with their targets."""

    frame: int
    pixels: Tensor  # [R, 2] (x, y) pixel coordinates
    origins: Tensor  # [R, 3]
    dirs: Tensor  # [R, 3]
    rgb: Tensor  # [R, 3] in [0, 1]
    masks: Tensor  # [R, P] float


class RaySampler:
    """Draws ray batches; ``inside`` of them from the people's boxes.

    With ``jitter`` each training ray goes through a uniformly random point of its pixel, not
    its centre, and takes the pixel's colour and mask labels. A mask pixel says whether its
    centre is covered, so rays at centres only bound the silhouette to within a pixel, and the
    rendered opacity of a ray that merely grazes a surface (about 1 mm away at the trained
    beta) is already near 1: the fields settled on the innermost surface consistent with the
    labels, about half a pixel inside (measured on the 2-person hug with the true poses: the
    meshes' rasterised masks covered 91 % of the ground truth's while the volume-rendered
    opacity covered 97 %, and pushing the meshes out by 5 mm raised V-IoU 0.80 -> 0.84). Jittered
    rays see each label over its whole pixel, which puts the boundary on the pixel edges: on
    average the true silhouette.
    """

    def __init__(self, data: SceneData, rays: int, inside: float = 0.9, margin: int = 8, jitter: bool = True) -> None:
        self.data = data
        self.rays = rays
        self.inside = inside
        self.margin = margin
        self.jitter = jitter
        self.update_boxes()

    def update_boxes(self) -> None:
        """Recompute the people boxes (after the masks changed)."""
        d = self.data
        union = d.masks.any(1)  # [F, H, W]
        self.boxes = [_box(union[f], self.margin, d.height, d.width) for f in range(d.frames)]

    def sample(self, frame: int, generator: torch.Generator, device: torch.device) -> RayBatch:
        d = self.data
        n_in = int(self.rays * self.inside)
        x0, y0, x1, y1 = self.boxes[frame]
        xs = torch.cat([
            torch.randint(x0, x1, (n_in,), generator=generator),
            torch.randint(0, d.width, (self.rays - n_in,), generator=generator),
        ])
        ys = torch.cat([
            torch.randint(y0, y1, (n_in,), generator=generator),
            torch.randint(0, d.height, (self.rays - n_in,), generator=generator),
        ])
        offsets = torch.rand(self.rays, 2, generator=generator) if self.jitter else None
        return self.batch_at(frame, xs, ys, device, offsets)

    def batch_at(self, frame: int, xs: Tensor, ys: Tensor, device: torch.device, offsets: Tensor | None = None) -> RayBatch:
        """Rays through the given integer pixels, at ``offsets`` [R, 2] in [0, 1) inside each
        pixel (default: the centres), with the pixels' colours and mask labels."""
        d = self.data
        pixels = torch.stack([xs, ys], -1).float() + (0.5 if offsets is None else offsets)
        cam = d.cameras[frame]
        origins, dirs = cam.pixel_rays(pixels)
        rgb = d.images[frame, ys, xs].float() / 255.0
        masks = d.masks[frame][:, ys, xs].T.float()
        return RayBatch(frame, pixels.to(device), origins.to(device), dirs.to(device), rgb.to(device), masks.to(device))


def _box(mask: Tensor, margin: int, height: int, width: int) -> tuple[int, int, int, int]:
    """Bounding box (x0, y0, x1, y1), exclusive end, of a mask plus a margin; whole image if empty."""
    ys, xs = mask.nonzero(as_tuple=True)
    if len(xs) == 0:
        return 0, 0, width, height
    return (
        max(0, int(xs.min()) - margin),
        max(0, int(ys.min()) - margin),
        min(width, int(xs.max()) + margin + 1),
        min(height, int(ys.max()) + margin + 1),
    )
