"""`ventura-viz pack-models`: trained models into the bundle the app and `eval` use."""

from __future__ import annotations

import argparse
from pathlib import Path
from ventura_viz.commands._args import nonnegative_float

NAME = "pack-models"
HELP = "copy a trained planner and grounding policy into the bundled models (half precision)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ventura_viz.system import MODELS

    p.add_argument("planner", type=Path, help="trained planner folder")
    p.add_argument("grounding", type=Path, help="trained grounding folder")
    p.add_argument("--guidance", type=nonnegative_float,
                   help="record the guidance the planner was validated with (its default: the "
                        "app's initial value and what eval and the benchmarks run)")
    p.add_argument("--dest", type=Path, default=MODELS,
                   help=f"where to put them (default: the package's bundle, {MODELS})")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.system import PACKED, pack_models

    dest = pack_models(args.planner, args.grounding, guidance=args.guidance, dest=args.dest)
    size = sum(f.stat().st_size for name in PACKED for f in (dest / name).rglob("*")
               if f.is_file()) / 1e6
    print(f"bundled models in {dest} ({size:.1f} MB)")
    return 0
