"""Planner settings importable without torch: training settings (the command line builds its
flags from these defaults) and a planner folder's `planner_config.json`."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ventura_viz.errors import VenturaError

CONFIG_NAME = "planner_config.json"


def read_planner_config(folder: str | Path) -> dict:
    """A planner folder's `planner_config.json` (cheap: no weights are loaded)."""
    folder = Path(folder)
    cfg_path = folder / CONFIG_NAME
    if not cfg_path.exists():
        raise VenturaError(why_not_a_planner(folder), folder)
    try:
        return json.loads(cfg_path.read_text())
    except ValueError as exc:
        raise VenturaError(f"planner_config.json is not valid JSON ({exc})", cfg_path) from exc


def why_not_a_planner(folder: Path) -> str:
    """What a folder without planner_config.json is, in the words a user needs."""
    if not folder.exists():
        return "no such folder (a planner folder: what `ventura-viz train planner` writes)"
    if not folder.is_dir():
        return "is a file, not a planner folder"
    if (folder / "checkpoint" / "state.pt").is_file() or (folder / "checkpoint").is_dir():
        return ("holds an unfinished `train planner` run (a checkpoint, no model yet): run the "
                "same command again to finish it")
    return ("not a ventura-viz planner folder (no planner_config.json); train one with "
            "`ventura-viz train planner`")


PLANNER_PRESETS = ("tiny", "sd2")


@dataclass
class PlannerTrainConfig:
    """Planner training settings (paper values where it gives them: lr 3e-4, p_drop 0.05).

    Attributes:
        preset: `tiny` (trains its own VAE) or `sd2` (needs `pretrained`).
        pretrained: SD2 folder or hub id for the sd2 preset.
        resolution: (H, W) processing resolution.
        steps: optimiser steps for the UNet; vae_steps: steps of the tiny VAE stage.
        batch_size, grad_accum: per-step batch and accumulation.
        lr, warmup, final_lr_frac: Adam schedule (warm-up, then exponential decay).
        drop_prob: probability of training with the empty instruction (for guidance).
        multires_noise: Marigold multi-resolution noise strength (0 disables), annealed in t.
        mixed_precision: `auto`, `no`, `fp16`, `bf16`.
        val_every, val_samples: validation cadence and size; checkpoint_every: resume points.
        init_from: a trained planner folder to fine-tune (UNet and VAE taken from it; no VAE
            stage), with a fresh optimiser and schedule.
        vae_from: a trained planner folder whose VAE the tiny preset takes, frozen, instead
            of its VAE stage (the UNet still starts from scratch): a planner keeps its VAE
            frozen, so a new UNet can be trained beside one that already works.
        vae_crop: (h, w) crops for the tiny VAE stage (None: whole frames).
        contrast_weight: extra loss weight on the latent pixels where labels of the same image
            disagree (several instructions for one frame): only the instruction can tell those
            pixels apart, and without the weight they are a few percent of the loss. 0 disables.
        contrast_fraction: share of each batch drawn from those samples (0: uniform sampling).
        colour_input: the UNet also reads the image area-averaged to the latent grid, so
            colours the VAE loses reach it; with `init_from` a planner without it is widened
            with zero weights (it starts out computing what it did).
    """

    preset: str = "tiny"
    pretrained: str | None = None
    resolution: tuple[int, int] = (96, 128)
    steps: int = 3000
    vae_steps: int = 1500
    batch_size: int = 8
    grad_accum: int = 1
    lr: float = 3e-4
    warmup: int = 100
    final_lr_frac: float = 0.1
    drop_prob: float = 0.05
    multires_noise: float = 0.9
    mixed_precision: str = "auto"
    val_every: int = 500
    val_samples: int = 16
    checkpoint_every: int = 500
    seed: int = 0
    init_from: str | None = None
    vae_from: str | None = None
    vae_crop: tuple[int, int] | None = None
    contrast_weight: float = 0.0
    contrast_fraction: float = 0.0
    colour_input: bool = False

    def validate(self) -> None:
        """Refuse settings that cannot train, in one line, before any data is read: image
        sizes the VAE cannot encode and decode back to the same size, crops larger than the
        frames, shares above one."""
        if self.preset not in PLANNER_PRESETS:
            raise VenturaError(f"unknown preset {self.preset!r} ({' or '.join(PLANNER_PRESETS)})")
        if self.preset == "sd2" and not self.pretrained and not self.init_from:
            raise VenturaError("--preset sd2 needs --pretrained (an SD2 folder or hub id)")
        if self.init_from and not (Path(self.init_from) / CONFIG_NAME).is_file():
            raise VenturaError(f"--init-from needs a planner folder: "
                               f"{why_not_a_planner(Path(self.init_from))}", self.init_from)
        if self.vae_from:
            if self.init_from:
                raise VenturaError("--vae-from and --init-from both give the VAE: --init-from "
                                   "fine-tunes a planner with its own VAE, --vae-from starts a "
                                   "new UNet beside another planner's VAE; give one")
            if self.preset != "tiny":
                raise VenturaError("--vae-from is for the tiny preset (sd2 brings its own VAE)")
            if not (Path(self.vae_from) / "vae" / "config.json").is_file():
                why = "no such folder" if not Path(self.vae_from).exists() else \
                    "no vae/config.json in it"
                raise VenturaError(f"--vae-from needs a planner folder with its VAE "
                                   f"(vae/config.json): {why}", self.vae_from)
        if not 0.0 <= self.contrast_fraction <= 1.0:
            raise VenturaError(f"--contrast-fraction is a share of each batch, 0 to 1 (got "
                               f"{self.contrast_fraction:g})")
        f = self.vae_factor()
        h, w = self.resolution
        if h % f or w % f:
            raise VenturaError(f"--resolution {h} {w}: the VAE downsamples by {f}, so both "
                               f"sides must be multiples of {f} (e.g. {h - h % f or f} "
                               f"{w - w % f or f})")
        if self.vae_crop:
            ch, cw = self.vae_crop
            if ch > h or cw > w or ch % f or cw % f:
                raise VenturaError(f"--vae-crop {ch} {cw}: crops must fit in the --resolution "
                                   f"{h} {w} frames and be multiples of {f}")

    def vae_factor(self) -> int:
        """How much the VAE downsamples: 4 for the tiny one, 8 for Stable Diffusion's, and
        whatever the --init-from or --vae-from planner's VAE does."""
        if self.init_from or self.vae_from:
            try:
                vae = json.loads((Path(self.init_from or self.vae_from) / "vae"
                                  / "config.json").read_text())
                return 2 ** (len(vae["block_out_channels"]) - 1)
            except (OSError, ValueError, KeyError, TypeError):
                return 1   # loading it will say what is wrong
        return 8 if self.preset == "sd2" else 4
