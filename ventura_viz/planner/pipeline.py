"""`PathPlanPipeline`: image + instruction -> path likelihood map and binary plan.

The diffusers way: networks with configs (UNet, VAE), a scheduler, and one `__call__` with the
denoising loop written out. Masks are VAE-encoded like images (mask in [0, 1] -> [-1, 1],
repeated to 3 channels) and decoded back (3 channels averaged, clipped, mapped to [0, 1]).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ventura_viz.errors import VenturaError
from ventura_viz.planner.config import CONFIG_NAME, read_planner_config
from ventura_viz.planner.text import InstructionEncoder



@dataclass
class PlanOutput:
    """likelihood: (H, W) float32 in [0, 1] at the input image size; mask: (H, W) bool (0.5);
    timings_ms: text, vae_encode, unet (all steps), decode."""

    likelihood: np.ndarray
    mask: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    waypoints: np.ndarray | None = None
    settings: dict = field(default_factory=dict)
    """What this plan was made with: guidance, num_steps, ensemble, resolution."""


def image_to_tensor(image: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """RGB uint8 H x W x 3 -> (1, 3, h, w) in [-1, 1] at `size` = (h, w)."""
    img = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    t = torch.from_numpy(img).permute(2, 0, 1).float() / 127.5 - 1.0
    return t[None]


def readable_like_other_files(folder: Path) -> None:
    """safetensors writes its files owner-only (0600), whatever the umask; give them the
    mode every other file gets, so a model trained here loads for other users too."""
    mask = os.umask(0)
    os.umask(mask)
    for f in folder.rglob("*.safetensors"):
        os.chmod(f, 0o666 & ~mask)


class PathPlanPipeline:
    def __init__(self, unet, vae, text_encoder: InstructionEncoder, scheduler, *,
                 resolution: tuple[int, int] = (96, 128), preset: str = "tiny",
                 threshold: float = 0.5, default_guidance: float = 1.0, device: str = "cpu"):
        self.unet, self.vae, self.text_encoder = unet, vae, text_encoder
        self.scheduler = scheduler
        self.resolution = tuple(int(v) for v in resolution)
        self.preset, self.threshold = preset, threshold
        # the guidance this model was validated with: what `guidance=None` means, wherever
        # the planner is run (the app, eval, grounding training, benchmarks)
        self.default_guidance = float(default_guidance)
        self.device = device
        self._ddim_cache: dict = {}  # num_steps -> DDIM sampler with its timesteps set
        self.vae.requires_grad_(False).eval()
        self.unet.eval()

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def tiny(cls, resolution=(96, 128), device: str = "cpu", colour_input: bool = False
             ) -> "PathPlanPipeline":
        from ventura_viz.planner.model import make_scheduler, tiny_unet, tiny_vae

        text = InstructionEncoder({"type": "minilm", "max_length": 16,
                                   "pooled_scale": 384 ** 0.5}, device=device)
        lat = (resolution[0] // 4, resolution[1] // 4)
        return cls(tiny_unet(text.dim, lat, colour_input=colour_input).to(device),
                   tiny_vae().to(device), text,
                   make_scheduler("v_prediction"), resolution=resolution, preset="tiny",
                   device=device)

    @classmethod
    def sd2(cls, pretrained: str | Path, resolution=(144, 192), device: str = "cpu"
            ) -> "PathPlanPipeline":
        from ventura_viz.planner.model import load_sd2

        unet, vae, spec, scheduler = load_sd2(pretrained)
        return cls(unet.to(device), vae.to(device), InstructionEncoder(spec, device=device),
                   scheduler, resolution=resolution, preset="sd2", device=device)

    def save_pretrained(self, folder: str | Path) -> Path:
        """diffusers layout: unet/, vae/, scheduler/, planner_config.json, README.md."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for m in (self.unet, self.vae):  # safetensors wants contiguous weights
            m.to(memory_format=torch.contiguous_format)
        self.unet.save_pretrained(folder / "unet")
        self.vae.save_pretrained(folder / "vae")
        self.scheduler.save_pretrained(folder / "scheduler")
        readable_like_other_files(folder)
        cfg = {"preset": self.preset, "resolution": list(self.resolution),
               "threshold": self.threshold, "default_guidance": self.default_guidance,
               "text_encoder": self.text_encoder.spec,
               "format": "ventura-viz planner v1"}
        (folder / CONFIG_NAME).write_text(json.dumps(cfg, indent=1))
        (folder / "README.md").write_text(model_card(cfg, self))
        return folder

    @classmethod
    def from_pretrained(cls, folder: str | Path, *, device: str = "cpu",
                        torch_dtype=torch.float32) -> "PathPlanPipeline":
        from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel

        folder = Path(folder)
        cfg = read_planner_config(folder)
        unet = UNet2DConditionModel.from_pretrained(folder / "unet", torch_dtype=torch_dtype)
        vae = AutoencoderKL.from_pretrained(folder / "vae", torch_dtype=torch_dtype)
        scheduler = DDPMScheduler.from_pretrained(folder / "scheduler")
        text = InstructionEncoder(cfg["text_encoder"], device=device)
        unet, vae = unet.float().to(device), vae.float().to(device)
        if device == "cpu":
            # oneDNN convolutions run ~15% faster on channels-last weights (measured on the
            # bundled planner, 2 cores); save_pretrained converts back.
            unet.to(memory_format=torch.channels_last)
            vae.to(memory_format=torch.channels_last)
        return cls(unet, vae, text, scheduler,
                   resolution=tuple(cfg["resolution"]), preset=cfg["preset"],
                   threshold=cfg.get("threshold", 0.5),
                   default_guidance=cfg.get("default_guidance", 1.0), device=device)

    # -- codecs --------------------------------------------------------------------------------
    @property
    def latent_scale(self) -> float:
        return float(getattr(self.vae.config, "scaling_factor", 1.0))

    def encode_rgb(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, h, w) in [-1, 1] -> latents (posterior mean x scaling factor)."""
        return self.vae.encode(images.to(self.device)).latent_dist.mean * self.latent_scale

    @property
    def colour_input(self) -> bool:
        """Does the UNet read the image's colours beside its latent? (Known from the UNet's
        own config, so every saved planner says it itself.)"""
        from ventura_viz.planner.model import COLOUR_CHANNELS

        latent = int(self.vae.config.latent_channels)
        return int(self.unet.config.in_channels) == 2 * latent + COLOUR_CHANNELS

    def condition(self, images: torch.Tensor) -> torch.Tensor:
        """What the UNet is conditioned on for (B, 3, h, w) images in [-1, 1]: the image
        latent, and with `colour_input` the image area-averaged to the latent grid."""
        lat = self.encode_rgb(images)
        if not self.colour_input:
            return lat
        colour = F.interpolate(images.to(self.device, lat.dtype), size=lat.shape[-2:],
                               mode="area")
        return torch.cat([lat, colour], dim=1)

    def encode_mask(self, masks: torch.Tensor) -> torch.Tensor:
        """(B, 1, h, w) in [0, 1] -> latents."""
        return self.encode_rgb((masks * 2 - 1).repeat(1, 3, 1, 1))

    def decode_mask(self, latents: torch.Tensor) -> torch.Tensor:
        """latents -> (B, h, w) likelihood in [0, 1]."""
        x = self.vae.decode(latents / self.latent_scale).sample
        return (x.mean(dim=1).clamp(-1, 1) + 1) / 2

    # -- inference -----------------------------------------------------------------------------
    def _predict(self, x: torch.Tensor, t, context: torch.Tensor, pooled: torch.Tensor
                 ) -> torch.Tensor:
        from ventura_viz.planner.model import unet_forward

        return unet_forward(self.unet, x, t, context, pooled)

    def _ddim(self, num_steps: int):
        """The DDIM sampler for `num_steps`, made once (building one costs more than a UNet
        step of the tiny model would allow); stepping it changes no state, so runs share it."""
        from diffusers import DDIMScheduler

        if num_steps not in self._ddim_cache:
            ddim = DDIMScheduler.from_config(self.scheduler.config)
            ddim.set_timesteps(num_steps, device=self.device)
            self._ddim_cache[num_steps] = ddim
        return self._ddim_cache[num_steps]

    @torch.no_grad()
    def __call__(self, image: np.ndarray, instruction: str, *, num_steps: int = 4,
                 guidance: float | None = None, ensemble: int = 1,
                 generator: torch.Generator | None = None,
                 callback: Callable[[int, int], None] | None = None) -> PlanOutput:
        """Plan for one RGB uint8 image. `guidance` None is the model's recorded
        `default_guidance` (the Marigold pattern: the checkpoint knows its settings); 1.0 runs
        without classifier-free guidance."""
        guidance = self.default_guidance if guidance is None else float(guidance)
        if image.ndim != 3 or image.shape[2] != 3:
            raise VenturaError(f"image must be H x W x 3 RGB, got shape {image.shape}")
        if num_steps < 1 or ensemble < 1:
            raise VenturaError("num_steps and ensemble must be at least 1")
        timings = {}
        # 1. instruction -> context (and the empty prompt for guidance)
        t0 = time.perf_counter()
        cond = self.text_encoder([instruction.strip()]).to(self.device)
        cond_pool = self.text_encoder.pooled([instruction.strip()]).to(self.device)
        use_cfg = abs(guidance - 1.0) > 1e-6
        uncond = self.text_encoder([""]).to(self.device) if use_cfg else None
        uncond_pool = self.text_encoder.pooled([""]).to(self.device) if use_cfg else None
        timings["text"] = (time.perf_counter() - t0) * 1000
        # 2. image -> latent (and its colours, for a UNet that reads them)
        t0 = time.perf_counter()
        img_lat = self.condition(image_to_tensor(image, self.resolution))
        timings["vae_encode"] = (time.perf_counter() - t0) * 1000
        # 3. DDIM, trailing timesteps, eta 0
        ddim = self._ddim(num_steps)
        img_lat = img_lat.repeat(ensemble, 1, 1, 1)
        shape = (ensemble, int(self.vae.config.latent_channels), *img_lat.shape[-2:])
        latents = torch.randn(shape, generator=generator, device="cpu").to(self.device)
        ctx = cond.repeat(ensemble, 1, 1)
        pool = cond_pool.repeat(ensemble, 1)
        t0 = time.perf_counter()
        for k, t in enumerate(ddim.timesteps):
            x = torch.cat([img_lat, latents], dim=1)
            if use_cfg:
                both = self._predict(torch.cat([x, x]), t,
                                     torch.cat([uncond.repeat(ensemble, 1, 1), ctx]),
                                     torch.cat([uncond_pool.repeat(ensemble, 1), pool]))
                pred_u, pred_c = both.chunk(2)
                pred = pred_u + guidance * (pred_c - pred_u)
            else:
                pred = self._predict(x, t, ctx, pool)
            latents = ddim.step(pred, t, latents, eta=0.0).prev_sample
            if callback is not None:
                callback(k + 1, num_steps)
        timings["unet"] = (time.perf_counter() - t0) * 1000
        # 4. decode, average the ensemble's continuous maps, back to the input size
        t0 = time.perf_counter()
        like = self.decode_mask(latents).mean(dim=0).float().cpu().numpy()
        like = cv2.resize(like, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)
        timings["decode"] = (time.perf_counter() - t0) * 1000
        like = np.clip(like, 0.0, 1.0).astype(np.float32)
        settings = {"guidance": guidance, "num_steps": int(num_steps), "ensemble": int(ensemble),
                    "resolution": list(self.resolution)}
        return PlanOutput(likelihood=like, mask=like >= self.threshold, timings_ms=timings,
                          settings=settings)


def model_card(cfg: dict, pipe: "PathPlanPipeline") -> str:
    params = sum(p.numel() for p in pipe.unet.parameters()) / 1e6
    inputs = (f"{pipe.unet.config.in_channels} input channels: the image latent, the image "
              "averaged to the latent grid (colour input), the noisy mask latent"
              if pipe.colour_input else
              f"{pipe.unet.config.in_channels} input channels, Marigold widening")
    return f"""---
library_name: diffusers
tags: [ventura-viz, path-planning, image-diffusion, navigation]
---
# ventura-viz planner ({cfg['preset']})

Language-conditioned path planner in the manner of VENTURA: a UNet denoises a path-mask latent
conditioned on the camera image latent ({inputs}) and on the token
embeddings of the instruction ({cfg['text_encoder'].get('type')}).

- resolution: {cfg['resolution'][0]} x {cfg['resolution'][1]} (H x W)
- UNet parameters: {params:.1f} M
- scheduler: DDPM 1000 steps, trailing spacing, zero terminal SNR,
  prediction type {pipe.scheduler.config.prediction_type}; DDIM at inference
- output: likelihood map in [0, 1] and a binary plan (threshold {cfg['threshold']})
- recommended classifier-free guidance: {cfg['default_guidance']}

Load with `ventura_viz.planner.PathPlanPipeline.from_pretrained(folder)`.
"""
