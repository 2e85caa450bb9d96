"""`ventura-viz train planner|grounding` and `ventura-viz eval`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.cli import command


@command("train", "train the planner (pi_plan) or the grounding policy (pi_gnd) on an export")
def _train_args(p: argparse.ArgumentParser):
    p.add_argument("model", choices=["planner", "grounding"])
    p.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    p.add_argument("--out", type=Path, required=True, help="output model folder")
    p.add_argument("--preset", default="tiny",
                   help="planner: tiny | sd2; grounding: tiny | resnet34 (default tiny)")
    p.add_argument("--pretrained", help="planner sd2: SD2 folder or hub id")
    p.add_argument("--init-from", type=Path, metavar="PLANNER_DIR",
                   help="planner: fine-tune a trained planner (its UNet and frozen VAE) with a "
                        "fresh optimiser and schedule, instead of starting from scratch")
    p.add_argument("--resolution", type=int, nargs=2, default=[96, 128], metavar=("H", "W"))
    p.add_argument("--steps", type=int, help="optimiser steps (planner 3000, grounding 2000)")
    p.add_argument("--vae-steps", type=int, default=1500, help="tiny planner: VAE stage steps")
    p.add_argument("--vae-crop", type=int, nargs=2, metavar=("H", "W"),
                   help="tiny planner: train the VAE on random H x W crops (more steps for the "
                        "same time; default whole frames)")
    p.add_argument("--contrast-weight", type=float, default=0.0,
                   help="planner: extra loss weight where labels of the same image disagree "
                        "(several instructions per frame); 0 disables (default)")
    p.add_argument("--contrast-fraction", type=float, default=0.0,
                   help="planner: share of each batch drawn from those samples (default 0)")
    p.add_argument("--batch-size", type=int, help="batch size (planner 8, grounding 32)")
    p.add_argument("--grad-accum", type=int, default=1, help="gradient accumulation steps")
    p.add_argument("--lr", type=float, help="learning rate (planner 3e-4, grounding 1e-3)")
    p.add_argument("--mixed-precision", default="auto", choices=["auto", "no", "fp16", "bf16"])
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--planner", type=Path, help="grounding: the frozen planner folder")
    p.add_argument("--plans", choices=["predicted", "labels"], default="predicted",
                   help="grounding: train on the planner's plans (default) or on labels")
    p.add_argument("--max-samples", type=int, default=1500, help="grounding: samples used")
    p.add_argument("--resnet-pretrained", help="grounding: ResNet weights (hub id or folder)")
    p.add_argument("--seed", type=int, default=0)

    def run(args: argparse.Namespace) -> int:
        if args.model == "planner":
            from ventura_viz.planner.train import PlannerTrainConfig, train_planner

            cfg = PlannerTrainConfig(preset=args.preset, pretrained=args.pretrained,
                                     resolution=tuple(args.resolution),
                                     steps=args.steps or 3000, vae_steps=args.vae_steps,
                                     batch_size=args.batch_size or 8, grad_accum=args.grad_accum,
                                     lr=args.lr or 3e-4, mixed_precision=args.mixed_precision,
                                     val_every=args.val_every, seed=args.seed,
                                     init_from=str(args.init_from) if args.init_from else None,
                                     vae_crop=tuple(args.vae_crop) if args.vae_crop else None,
                                     contrast_weight=args.contrast_weight,
                                     contrast_fraction=args.contrast_fraction)
            summary = train_planner(args.data, args.out, cfg)
        else:
            from ventura_viz.grounding.train import GroundingTrainConfig, train_grounding

            cfg = GroundingTrainConfig(preset=args.preset if args.preset != "tiny" else "tiny",
                                       pretrained_resnet=args.resnet_pretrained, plans=args.plans,
                                       steps=args.steps or 2000, batch_size=args.batch_size or 32,
                                       lr=args.lr or 1e-3, max_samples=args.max_samples,
                                       seed=args.seed)
            summary = train_grounding(args.data, args.planner, args.out, cfg)
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, default=str))
        print(f"saved to {args.out}")
        return 0

    return run


@command("eval", "evaluate planner + grounding on an export (mask IoU, L2, Hausdorff, baselines)")
def _eval_args(p: argparse.ArgumentParser):
    p.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    p.add_argument("--planner", type=Path, help="planner folder (default: bundled)")
    p.add_argument("--grounding", type=Path, help="grounding folder (default: bundled)")
    p.add_argument("--split", choices=["train", "val", "test", "all"], default="test")
    p.add_argument("--steps", type=int, default=4, help="denoising steps (default 4)")
    p.add_argument("--max-samples", type=int, help="evaluate a random subset")
    p.add_argument("--json", action="store_true", help="print the result as JSON")

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.planner.bundled import load_bundled
        from ventura_viz.planner.evaluate import evaluate

        system = load_bundled(args.planner, args.grounding)
        res = evaluate(args.data, system, split=args.split, num_steps=args.steps,
                       max_samples=args.max_samples)
        if args.json:
            print(json.dumps(res))
        else:
            for k, v in res.items():
                if not isinstance(v, dict):
                    print(f"{k:>36}: {v}")
            for group in ("per_task", "seen_unseen"):
                for name, sub in res[group].items():
                    print(f"  {group}/{name}: " + ", ".join(
                        f"{k}={v}" for k, v in sub.items() if k in ("samples", "mask_iou",
                                                                    "mean_l2_m")))
        return 0

    return run
