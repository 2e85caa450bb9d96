"""Planner latency on CPU.

1. `tiny_p50_ms`: median image-to-waypoints latency of the tiny planner + grounding as the app
   runs it by default (the planner's own resolution and recorded guidance, 4 DDIM steps,
   ensemble 1; target <= 150 ms on 2 cores), with a breakdown: text, VAE encode, UNet steps,
   decode, grounding; `settings` says what that was. Uses the bundled models when present (else
   freshly initialised ones of the same architecture: latency does not depend on the weights).
2. `sd2_unet_step_ms`: one UNet step of a Stable-Diffusion-2-sized UNet (random weights, the
   SD2 config, conv_in widened to 8) at 180 px on the long edge, so users know what to expect.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402


def tiny_latency(runs: int) -> dict:
    from ventura_viz.grounding import GroundingPolicy
    from ventura_viz.planner import PathPlanPipeline
    from ventura_viz.system import BUNDLED_GROUNDING, BUNDLED_PLANNER, PlanningSystem

    if (BUNDLED_PLANNER / "planner_config.json").exists():
        pipe = PathPlanPipeline.from_pretrained(BUNDLED_PLANNER)
        grounding = GroundingPolicy.from_pretrained(BUNDLED_GROUNDING)
        source = "bundled"
    else:
        pipe, grounding, source = PathPlanPipeline.tiny(), GroundingPolicy().eval(), "random"
    system = PlanningSystem(pipe, grounding)
    img = (np.random.default_rng(0).random((240, 320, 3)) * 255).astype(np.uint8)
    system.plan(img, "go to the orange traffic cone")  # warm-up
    totals, parts = [], []
    for k in range(runs):
        t0 = time.perf_counter()
        out = system.plan(img, f"go to the orange traffic cone {k % 3}", seed=k)
        totals.append((time.perf_counter() - t0) * 1000)
        parts.append(out.timings_ms)
    breakdown = {key: round(float(np.median([p[key] for p in parts])), 2) for key in parts[0]}
    return {"tiny_p50_ms": round(float(np.median(totals)), 1), "tiny_breakdown_ms": breakdown,
            "tiny_weights": source,
            "settings": {**out.settings, "runs": runs, "image": [240, 320],
                         "what": "the app's defaults (Plan tab as it opens)"}}


def sd2_unet_step() -> float:
    from diffusers import UNet2DConditionModel

    from ventura_viz.planner.model import widen_conv_in

    unet = UNet2DConditionModel(
        sample_size=96, in_channels=4, out_channels=4, layers_per_block=2,
        block_out_channels=(320, 640, 1280, 1280), attention_head_dim=(5, 10, 20, 20),
        cross_attention_dim=1024, use_linear_projection=True,
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3)
    unet = widen_conv_in(unet, 8).eval()
    x = torch.randn(1, 8, 136 // 8 * 1, 180 // 8)  # 180 px long edge, 4:3 -> 136 x 180 image
    ctx = torch.randn(1, 77, 1024)
    with torch.no_grad():
        unet(x, 500, encoder_hidden_states=ctx)
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            unet(x, 500, encoder_hidden_states=ctx)
            times.append((time.perf_counter() - t0) * 1000)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--skip-sd2", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(2)
    result = tiny_latency(args.runs)
    if not args.skip_sd2:
        result["sd2_unet_step_ms"] = round(sd2_unet_step(), 1)
    result["target_tiny_p50_ms"] = 150
    emit(result, args)


if __name__ == "__main__":
    main()
