"""`ventura-viz eval`: the planning system on an export, open loop, with baselines."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.datasets.schema import SPLITS
from ventura_viz.commands._args import nonnegative_float, nonnegative_int, positive_int

NAME = "eval"
HELP = "evaluate planner + grounding on an export (mask IoU, L2, Hausdorff, baselines)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    p.add_argument("--planner", type=Path, help="planner folder (default: bundled)")
    p.add_argument("--grounding", type=Path, help="grounding folder (default: bundled)")
    p.add_argument("--split", choices=SPLITS + ("all",), default="test",
                   help="which split of the export to evaluate (default test)")
    p.add_argument("--steps", type=positive_int, default=4, help="denoising steps (default 4)")
    p.add_argument("--guidance", type=nonnegative_float,
                   help="classifier-free guidance (default: the planner's recorded default, "
                        "what the app runs)")
    p.add_argument("--max-samples", type=positive_int, help="evaluate a random subset")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the subset and the noise")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.evaluation.open_loop import evaluate
    from ventura_viz.system import load_system

    system = load_system(args.planner, args.grounding)
    res = evaluate(args.data, system, split=args.split, num_steps=args.steps,
                   guidance=args.guidance, max_samples=args.max_samples, seed=args.seed)
    if args.json:
        print(json.dumps(res))
        return 0
    print("settings: " + ", ".join(f"{k}={v}" for k, v in res["settings"].items()))
    for k, v in res.items():
        if not isinstance(v, dict):
            print(f"{k:>36}: {v}")
    for group in ("per_task", "seen_unseen"):
        for name, sub in res[group].items():
            print(f"  {group}/{name}: " + ", ".join(
                f"{k}={v}" for k, v in sub.items() if k in ("samples", "mask_iou", "mean_l2_m")))
    return 0
