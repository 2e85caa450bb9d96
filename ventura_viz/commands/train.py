"""`ventura-viz train planner` and `ventura-viz train grounding`: two models, two parsers (a flag
that does not apply to the model is an error, not silently ignored)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from ventura_viz.commands._args import nonnegative_float, nonnegative_int, positive_float, positive_int

NAME = "train"
HELP = "train the planner (pi_plan) or the grounding policy (pi_gnd) on an export"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ventura_viz.grounding.config import GroundingTrainConfig
    from ventura_viz.planner.config import PLANNER_PRESETS, PlannerTrainConfig

    sub = p.add_subparsers(dest="model", metavar="MODEL", required=True)
    d = PlannerTrainConfig()
    pl = sub.add_parser("planner", help="the diffusion planner (pi_plan)",
                        description="Train the diffusion planner on a `ventura` export. "
                                    "A run into an --out that holds a checkpoint resumes "
                                    "it (up to --steps in all; the VAE stage resumes "
                                    "too). Several processes: "
                                    "`accelerate launch --multi_gpu --num_processes N "
                                    "\"$(which ventura-viz)\" train planner ...` (see the "
                                    "README).")
    pl.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    pl.add_argument("--out", type=Path, required=True, help="output model folder")
    pl.add_argument("--preset", choices=PLANNER_PRESETS, default=d.preset,
                    help=f"tiny (trains its own VAE) or sd2 (default {d.preset})")
    pl.add_argument("--pretrained", help="sd2: a Stable Diffusion 2 folder or hub id")
    pl.add_argument("--init-from", type=Path, metavar="PLANNER_DIR",
                    help="fine-tune a trained planner (its UNet and frozen VAE) with a fresh "
                         "optimiser and schedule, instead of starting from scratch")
    pl.add_argument("--vae-from", type=Path, metavar="PLANNER_DIR",
                    help="tiny: a new UNet beside a trained planner's VAE (frozen), instead of "
                         "the VAE stage")
    pl.add_argument("--resolution", type=positive_int, nargs=2, default=list(d.resolution),
                    metavar=("H", "W"),
                    help=f"processing resolution (default {d.resolution[0]} {d.resolution[1]})")
    pl.add_argument("--steps", type=positive_int, default=d.steps,
                    help=f"UNet optimiser steps (default {d.steps})")
    pl.add_argument("--vae-steps", type=nonnegative_int,
                    help=f"tiny: VAE stage steps (default {d.vae_steps})")
    pl.add_argument("--vae-crop", type=positive_int, nargs=2, metavar=("H", "W"),
                    help="tiny: train the VAE on random H x W crops (more steps for the same "
                         "time; default whole frames)")
    pl.add_argument("--contrast-weight", type=nonnegative_float, default=d.contrast_weight,
                    help="extra loss weight where labels of the same image disagree (several "
                         f"instructions per frame); 0 disables (default {d.contrast_weight:g})")
    pl.add_argument("--contrast-fraction", type=nonnegative_float, default=d.contrast_fraction,
                    help="share of each batch drawn from those samples "
                         f"(default {d.contrast_fraction:g})")
    pl.add_argument("--colour-input", action="store_true",
                    help="the UNet also reads the image averaged to the latent grid, so colours "
                         "the VAE loses reach it (with --init-from: added with zero weights)")
    pl.add_argument("--batch-size", type=positive_int, default=d.batch_size,
                    help=f"batch size (default {d.batch_size})")
    pl.add_argument("--grad-accum", type=positive_int, default=d.grad_accum,
                    help="gradient accumulation steps")
    pl.add_argument("--lr", type=positive_float, default=d.lr, help=f"learning rate (default {d.lr:g})")
    pl.add_argument("--mixed-precision", default=d.mixed_precision,
                    choices=["auto", "no", "fp16", "bf16"],
                    help=f"accelerate's mixed precision (default {d.mixed_precision}: bf16 on "
                         "a GPU that has it, fp16 on other GPUs, full precision on CPU)")
    pl.add_argument("--val-every", type=positive_int, default=d.val_every,
                    help=f"validate every n steps, and at the end (default {d.val_every})")
    pl.add_argument("--checkpoint-every", type=positive_int, default=d.checkpoint_every,
                    help=f"save a checkpoint to resume from every n steps (default "
                         f"{d.checkpoint_every}; Ctrl-C or SIGTERM saves one too, so this "
                         "is what a crash or kill -9 can lose)")
    pl.add_argument("--val-samples", type=positive_int, default=d.val_samples,
                    help=f"val frames planned per validation (default {d.val_samples}; each "
                         "is a full planner run)")
    pl.add_argument("--seed", type=nonnegative_int, default=d.seed,
                    help=f"random seed (default {d.seed})")
    pl.set_defaults(_train=_train_planner)

    g = GroundingTrainConfig()
    gr = sub.add_parser("grounding", help="the grounding policy (pi_gnd)",
                        description="Train the grounding policy on the frozen planner's plans "
                                    "of a `ventura` export (made with the settings it will be "
                                    "served with: the planner's default guidance).")
    gr.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    gr.add_argument("--out", type=Path, required=True, help="output model folder")
    gr.add_argument("--planner", type=Path, help="the frozen planner (needed with --plans "
                                                 "predicted)")
    gr.add_argument("--preset", choices=("tiny", "resnet34"), default=g.preset,
                    help=f"tiny or the paper's ResNet-34 (default {g.preset})")
    gr.add_argument("--resnet-pretrained", help="ResNet weights (hub id or folder)")
    gr.add_argument("--plans", choices=["predicted", "labels"], default=g.plans,
                    help=f"train on the planner's plans or on the labels (default {g.plans})")
    gr.add_argument("--planner-guidance", type=nonnegative_float, default=g.planner_guidance,
                    help="guidance of the training plans (default: the planner's recorded "
                         "default, which the app and eval serve)")
    gr.add_argument("--planner-steps", type=positive_int, default=g.planner_steps,
                    help=f"denoising steps of the training plans (default {g.planner_steps})")
    gr.add_argument("--steps", type=positive_int, default=g.steps,
                    help=f"optimiser steps (default {g.steps})")
    gr.add_argument("--batch-size", type=positive_int, default=g.batch_size,
                    help=f"batch size (default {g.batch_size})")
    gr.add_argument("--lr", type=positive_float, default=g.lr, help=f"learning rate (default {g.lr:g})")
    gr.add_argument("--max-samples", type=positive_int, default=g.max_samples,
                    help=f"samples used (default {g.max_samples})")
    gr.add_argument("--seed", type=nonnegative_int, default=g.seed,
                    help=f"random seed (default {g.seed})")
    gr.add_argument("--plan-channels", type=nonnegative_int, default=g.plan_channels,
                    help=f"channels of the plan encoder; 0 feeds the plan in as one channel "
                         f"(the design before it) (default {g.plan_channels})")
    gr.add_argument("--no-augment", action="store_true",
                    help="no left-right mirroring, and label masks used as they are")
    gr.add_argument("--include-incomplete", action="store_true",
                    help="also learn from frames near a recording's end, whose path is shorter "
                         "than the waypoints span (the robot stops at its end): right where "
                         "recordings end at the goal, wrong where a log just stops")
    gr.set_defaults(_train=_train_grounding)


def _train_planner(args: argparse.Namespace) -> dict:
    from ventura_viz.errors import VenturaError
    from ventura_viz.planner.config import PlannerTrainConfig
    from ventura_viz.planner.train import train_planner

    given_vae = "--init-from" if args.init_from else "--vae-from" if args.vae_from else None
    if given_vae and (args.vae_steps is not None or args.vae_crop):
        raise VenturaError(f"--vae-steps and --vae-crop set the VAE stage, which {given_vae} "
                           "replaces (the VAE is that planner's): leave them out")
    cfg = PlannerTrainConfig(preset=args.preset, pretrained=args.pretrained,
                             resolution=tuple(args.resolution), steps=args.steps,
                             vae_steps=PlannerTrainConfig.vae_steps if args.vae_steps is None
                             else args.vae_steps, batch_size=args.batch_size,
                             grad_accum=args.grad_accum, lr=args.lr,
                             mixed_precision=args.mixed_precision, val_every=args.val_every,
                             val_samples=args.val_samples, seed=args.seed,
                             checkpoint_every=args.checkpoint_every,
                             init_from=str(args.init_from) if args.init_from else None,
                             vae_from=str(args.vae_from) if args.vae_from else None,
                             vae_crop=tuple(args.vae_crop) if args.vae_crop else None,
                             contrast_weight=args.contrast_weight,
                             contrast_fraction=args.contrast_fraction,
                             colour_input=args.colour_input)
    return train_planner(args.data, args.out, cfg)


def _train_grounding(args: argparse.Namespace) -> dict:
    from ventura_viz.grounding.config import GroundingTrainConfig
    from ventura_viz.grounding.train import train_grounding

    cfg = GroundingTrainConfig(preset=args.preset, pretrained_resnet=args.resnet_pretrained,
                               plans=args.plans, planner_guidance=args.planner_guidance,
                               planner_steps=args.planner_steps, steps=args.steps,
                               batch_size=args.batch_size, lr=args.lr,
                               max_samples=args.max_samples, seed=args.seed,
                               plan_channels=args.plan_channels, augment=not args.no_augment,
                               include_incomplete=args.include_incomplete)
    return train_grounding(args.data, args.planner, args.out, cfg)


def run(args: argparse.Namespace) -> int:
    import os

    summary = args._train(args)
    if os.environ.get("RANK", "0") != "0":   # `accelerate launch`: the main process reports
        return 0
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}, default=str))
    start = summary.get("resumed_from_step") or 0
    if start and not summary.get("steps_this_run"):
        print(f"{args.out} was already trained to {start} steps: nothing to do, left as it "
              "is (raise --steps to go on, or give another --out)")
        return 0
    if start:
        print(f"resumed from step {start} (the checkpoint in {args.out})")
    print(f"saved to {args.out}")
    return 0
