"""Planner components: UNet, VAE, scheduler, and the Marigold widening of `conv_in`.

Presets (same code path):
    tiny: a small UNet and a small VAE the project trains itself, MiniLM text encoder.
    sd2:  any diffusers-layout Stable Diffusion 2 folder or hub id, conv_in widened 4 -> 8.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ventura_viz.errors import VenturaError

SD2_HOW_TO = ("Stable Diffusion 2 weights are not available here. Download a diffusers-layout "
              "SD2 model (for example stabilityai/stable-diffusion-2 with `huggingface-cli "
              "download stabilityai/stable-diffusion-2 --local-dir sd2`) on a machine with "
              "network, copy the folder here and pass --pretrained sd2.")


def widen_conv_in(unet, in_channels: int = 8):
    """Marigold: repeat the pretrained conv_in weights once per extra input and scale by
    1/repeats (bias unchanged), so the widened UNet starts out computing the same function when
    the extra latent equals the image latent."""
    old = unet.conv_in
    if old.in_channels == in_channels:
        return unet
    if in_channels % old.in_channels:
        raise ValueError(f"cannot widen conv_in from {old.in_channels} to {in_channels}")
    repeats = in_channels // old.in_channels
    new = torch.nn.Conv2d(in_channels, old.out_channels, old.kernel_size, old.stride,
                          old.padding)
    with torch.no_grad():
        new.weight.copy_(old.weight.repeat(1, repeats, 1, 1) / repeats)
        new.bias.copy_(old.bias)
    unet.conv_in = new
    unet.register_to_config(in_channels=in_channels)
    return unet


COLOUR_CHANNELS = 3
"""The image itself, area-averaged to the latent grid: what the UNet reads besides the VAE's
latent when it is built or widened with colour input (`add_colour_input`)."""


def add_colour_input(unet, latent_channels: int = 4):
    """Widen conv_in by `COLOUR_CHANNELS` inputs between the image latent and the noisy mask
    latent (the order `PathPlanPipeline.condition` and the UNet input use), with zero weights:
    the widened UNet computes exactly what it did, and fine-tuning can learn to read colours
    the tiny VAE loses (it turns most colours dark and drops cones and balls)."""
    old = unet.conv_in
    want = 2 * latent_channels + COLOUR_CHANNELS
    if old.in_channels == want:
        return unet
    if old.in_channels != 2 * latent_channels:
        raise ValueError(f"cannot add colour input to a conv_in of {old.in_channels} channels")
    new = torch.nn.Conv2d(want, old.out_channels, old.kernel_size, old.stride, old.padding)
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, :latent_channels] = old.weight[:, :latent_channels]
        new.weight[:, latent_channels + COLOUR_CHANNELS:] = old.weight[:, latent_channels:]
        new.bias.copy_(old.bias)
    unet.conv_in = new.to(old.weight.device, old.weight.dtype)
    unet.register_to_config(in_channels=want)
    return unet


def tiny_unet(cross_attention_dim: int = 384, sample_size=(24, 32), pooled_dim: int | None = 384,
              time_scale_shift: str = "scale_shift", colour_input: bool = False):
    """Cross-attention on the instruction's tokens at the two coarse levels and, with
    `pooled_dim`, the pooled sentence embedding projected and added to the timestep embedding
    (diffusers' `class_embed_type="projection"`).

    `time_scale_shift="scale_shift"`: that embedding scales *and* shifts every ResNet block's
    normalised features (FiLM) instead of only adding a bias ("default"). A text-dependent
    scale per channel followed by the next convolution's channel mix is a dot product between
    each pixel's features and a vector chosen by the instruction - the "where is the named
    object" map - in one layer; with a bias alone it has to come from higher-order terms.

    `colour_input`: conv_in also reads the image area-averaged to the latent grid (see
    `add_colour_input`)."""
    from diffusers import UNet2DConditionModel

    extra = {}
    if pooled_dim:
        extra = {"class_embed_type": "projection",
                 "projection_class_embeddings_input_dim": pooled_dim}
    return UNet2DConditionModel(
        sample_size=sample_size, in_channels=8 + (COLOUR_CHANNELS if colour_input else 0),
        out_channels=4,
        block_out_channels=(32, 64, 128), layers_per_block=1,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=cross_attention_dim, attention_head_dim=8, norm_num_groups=16,
        resnet_time_scale_shift=time_scale_shift, **extra)


def tiny_vae():
    """4x downsampling, 4 latent channels; narrow at full resolution and without the mid-block
    attention, because encode + decode run on every plan (about 45 ms at 128 x 160 on 2 CPU
    cores, against 100 ms for the 32-channel version)."""
    from diffusers import AutoencoderKL

    return AutoencoderKL(in_channels=3, out_channels=3, block_out_channels=(16, 32, 64),
                         down_block_types=("DownEncoderBlock2D",) * 3,
                         up_block_types=("UpDecoderBlock2D",) * 3, latent_channels=4,
                         layers_per_block=1, norm_num_groups=16, sample_size=128,
                         mid_block_add_attention=False)


def unet_forward(unet, x: torch.Tensor, t, context: torch.Tensor,
                 pooled: torch.Tensor | None = None):
    """The UNet's prediction; the pooled instruction goes in as `class_labels` when the UNet
    has a projection class embedding (tiny), and is ignored otherwise (SD2). `unet` may be
    wrapped for multi-process training (DDP): it is called as given, its config read from the
    module inside."""
    config = getattr(unet, "module", unet).config
    if getattr(config, "class_embed_type", None) == "projection":
        if pooled is None:
            raise ValueError("this UNet needs the pooled instruction embedding")
        return unet(x, t, encoder_hidden_states=context, class_labels=pooled).sample
    return unet(x, t, encoder_hidden_states=context).sample


def make_scheduler(prediction_type: str = "v_prediction", beta_schedule: str = "scaled_linear"):
    """DDPM for training and DDIM for inference share this configuration: 1000 steps, trailing
    timestep spacing and zero terminal SNR (few-step inference is broken with 'leading')."""
    from diffusers import DDPMScheduler

    return DDPMScheduler(num_train_timesteps=1000, beta_schedule=beta_schedule,
                         beta_start=0.00085, beta_end=0.012, prediction_type=prediction_type,
                         timestep_spacing="trailing", rescale_betas_zero_snr=True,
                         clip_sample=False)


def load_sd2(pretrained: str | Path):
    """(unet widened to 8 channels, vae, text encoder spec, scheduler) from an SD2 folder/hub id."""
    from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel

    try:
        unet = UNet2DConditionModel.from_pretrained(pretrained, subfolder="unet")
        vae = AutoencoderKL.from_pretrained(pretrained, subfolder="vae")
        base = DDPMScheduler.from_pretrained(pretrained, subfolder="scheduler")
    except (OSError, ValueError) as exc:
        raise VenturaError(f"cannot load SD2 from {pretrained!r} ({type(exc).__name__}). "
                           + SD2_HOW_TO) from exc
    scheduler = make_scheduler(base.config.prediction_type,
                               beta_schedule=base.config.beta_schedule)
    return widen_conv_in(unet, 8), vae, {"type": "clip", "path": str(pretrained)}, scheduler
