"""Instruction following of the planner on held-out sample-world scenes (see
ventura_viz.evaluation.probe): for scenes with two objects of different kinds, the plan for
"go to the X" should head for X and reach it. Keys: success_rate (heads for the named object),
reach_rate (comes within 5% of the image width of the point under it, not of the other),
scenes_with_different_plans (at the planner's recommended guidance, `--guidance` to override)
and the same at guidance 1. The baselines in the same run are chance (0.5) and the same planner
with the instruction swapped for the empty prompt (`empty_prompt_success_rate` and
`empty_prompt_reach_rate`, which cannot depend on the named object).

Scenes come from the probe's report seed range (10000 and up), which was not used to choose the
bundled planner's guidance, its training rounds or any threshold (those used seeds 0-79)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--planner", type=Path)
    ap.add_argument("--guidance", type=float,
                    help="classifier-free guidance (default: the planner's default_guidance, "
                         "what the app runs)")
    ap.add_argument("--seed", type=int, help="first scene seed (default: the report range)")
    args = ap.parse_args()
    from ventura_viz.evaluation.probe import REPORT_SEED, probe
    from ventura_viz.system import load_system

    system = load_system(args.planner)
    seed = REPORT_SEED if args.seed is None else args.seed
    res = probe(system, args.scenes, guidance=args.guidance, seed=seed)
    guidance = res["guidance"]
    res1 = probe(system, args.scenes, guidance=1.0, seed=seed) if guidance != 1.0 else res
    res0 = probe(system, args.scenes, guidance=1.0, seed=seed, empty_prompt=True)
    emit({"settings": {**res["settings"], "default_guidance": system.planner.default_guidance,
                       "seed_range": "report" if seed == REPORT_SEED else "custom"},
          "scenes": args.scenes, "instructions": res["instructions"], "guidance": guidance,
          "success_rate": round(res["success_rate"], 3), "reach_rate": round(res["reach_rate"], 3),
          "scenes_with_different_plans": res["scenes_with_different_plans"],
          "success_rate_guidance_1": round(res1["success_rate"], 3),
          "reach_rate_guidance_1": round(res1["reach_rate"], 3),
          "scenes_with_different_plans_guidance_1": res1["scenes_with_different_plans"],
          "empty_prompt_success_rate": round(res0["success_rate"], 3),
          "empty_prompt_reach_rate": round(res0["reach_rate"], 3), "chance": 0.5}, args)


if __name__ == "__main__":
    main()
