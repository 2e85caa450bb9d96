"""Instruction following of the planner on held-out sample-world scenes (see
ventura_viz.planner.probe): for scenes with two objects of different kinds, the plan for
"go to the X" should head for X and reach it. Keys: success_rate (heads for the named object),
reach_rate (comes within 5% of the image width of the point under it, not of the other),
scenes_with_different_plans (at the planner's recommended guidance, `--guidance` to override)
and the same at guidance 1. The baselines in the same run are chance (0.5) and the same planner
with the instruction swapped for the empty prompt (`empty_prompt_success_rate` and
`empty_prompt_reach_rate`, which cannot depend on the named object)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scenes", type=int, default=16)
    ap.add_argument("--planner", type=Path)
    ap.add_argument("--guidance", type=float,
                    help="classifier-free guidance (default: the planner's default_guidance)")
    args = ap.parse_args()
    from ventura_viz.planner.bundled import load_bundled
    from ventura_viz.planner.probe import probe

    system = load_bundled(args.planner)
    guidance = args.guidance if args.guidance is not None else system.planner.default_guidance
    res = probe(system, args.scenes, guidance=guidance)
    res1 = probe(system, args.scenes, guidance=1.0) if guidance != 1.0 else res
    res0 = probe(system, args.scenes, guidance=1.0, empty_prompt=True)
    emit({"scenes": args.scenes, "instructions": res["instructions"], "guidance": guidance,
          "success_rate": round(res["success_rate"], 3), "reach_rate": round(res["reach_rate"], 3),
          "scenes_with_different_plans": res["scenes_with_different_plans"],
          "success_rate_guidance_1": round(res1["success_rate"], 3),
          "reach_rate_guidance_1": round(res1["reach_rate"], 3),
          "scenes_with_different_plans_guidance_1": res1["scenes_with_different_plans"],
          "empty_prompt_success_rate": round(res0["success_rate"], 3),
          "empty_prompt_reach_rate": round(res0["reach_rate"], 3), "chance": 0.5}, args.json)


if __name__ == "__main__":
    main()
