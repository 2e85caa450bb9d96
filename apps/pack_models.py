"""Copy trained planner and grounding folders into ventura_viz/models/ in half precision (the
bundled models `make demo` and `ventura-viz eval` use by default).

    python apps/pack_models.py PLANNER_DIR GROUNDING_DIR [--guidance G]

`--guidance` records the classifier-free guidance the planner was validated with (the app's
initial value and what `benchmarks/instruction_following.py` uses).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("planner", type=Path)
    ap.add_argument("grounding", type=Path)
    ap.add_argument("--guidance", type=float, help="recommended guidance (default: keep)")
    ap.add_argument("--dest", type=Path, default=ROOT / "ventura_viz" / "models")
    args = ap.parse_args()
    from ventura_viz.grounding import GroundingPolicy
    from ventura_viz.planner import PathPlanPipeline

    pipe = PathPlanPipeline.from_pretrained(args.planner)
    if args.guidance is not None:
        pipe.default_guidance = args.guidance
    pipe.unet.to(torch.float16)
    pipe.vae.to(torch.float16)
    with tempfile.TemporaryDirectory(dir=args.dest.parent) as tmp:
        p = Path(tmp) / "tiny_planner"
        g = Path(tmp) / "tiny_grounding"
        pipe.save_pretrained(p)
        for extra in ("training_summary.json",):
            if (args.planner / extra).exists():
                shutil.copy(args.planner / extra, p / extra)
        GroundingPolicy.from_pretrained(args.grounding).save_pretrained(g, half=True)
        if (args.grounding / "training_summary.json").exists():
            shutil.copy(args.grounding / "training_summary.json", g / "training_summary.json")
        args.dest.mkdir(parents=True, exist_ok=True)
        for src in (p, g):
            dst = args.dest / src.name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.move(str(src), dst)
    size = sum(f.stat().st_size for f in args.dest.rglob("*") if f.is_file()) / 1e6
    print(f"bundled models in {args.dest} ({size:.1f} MB)")


if __name__ == "__main__":
    main()
