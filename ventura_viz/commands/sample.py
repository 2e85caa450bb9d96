"""`ventura-viz sample`: render sample-world episodes."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ventura_viz.vocab import TASK_TYPES
from ventura_viz.commands._args import nonnegative_int, positive_float, positive_int

NAME = "sample"
HELP = "generate sample-world episodes (MuJoCo) as ROS 2 MCAP with ground truth"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ventura_viz.sim.batch import SampleConfig

    d = SampleConfig()
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--episodes", type=positive_int, default=d.episodes,
                   help=f"number of episodes (default {d.episodes})")
    p.add_argument("--seed", type=int, default=d.seed, help="base seed; same seed, same episodes")
    p.add_argument("--width", type=positive_int, default=d.width, help=f"image width (default {d.width})")
    p.add_argument("--height", type=positive_int, default=d.height,
                   help=f"image height (default {d.height})")
    p.add_argument("--rate", type=positive_float, default=d.rate_hz,
                   help=f"frame rate in Hz (default {d.rate_hz:g})")
    p.add_argument("--tasks", nargs="+", choices=TASK_TYPES, default=list(d.tasks),
                   help="task types to cycle through (default: all)")
    p.add_argument("--goal-choices", type=nonnegative_int, default=d.goal_choices, metavar="K",
                   help="0 (off, the default) or 2 to 5: object_goal scenes with K goal "
                        "objects of different kinds, rendered K "
                        "times naming each in turn; terrain scenes rendered twice (stay on "
                        "the sidewalk / drive over the grass) and spatial scenes twice (pass "
                        "the object on the left / on the right) and obstacle scenes twice (avoid "
                        "the object 3-5 m ahead / go to it), whatever K is: contrastive "
                        "training data; task_agnostic scenes are rendered once")
    p.add_argument("--max-duration", type=positive_float, default=d.max_duration_s, metavar="S",
                   help="stop each episode after S seconds (default: drive to the goal)")
    p.add_argument("--jobs", type=positive_int, default=os.cpu_count() or 1,
                   help="parallel rendering processes (default: CPU count)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the episodes of an earlier run in --out (refused without)")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.sim.batch import SampleConfig, sample_episodes

    cfg = SampleConfig(episodes=args.episodes, seed=args.seed, width=args.width,
                       height=args.height, rate_hz=args.rate, tasks=tuple(args.tasks),
                       goal_choices=args.goal_choices, max_duration_s=args.max_duration)
    results, failed = sample_episodes(args.out, cfg, jobs=args.jobs, progress=True,
                                      overwrite=args.overwrite)
    for r in results:
        print(f"{Path(r['path']).name:<44} {r['frames']:>4} frames  {r['duration_s']:>5.1f} s  "
              f"{r['task_type']:<19} \"{r['caption']}\"")
    for f in failed:
        print(f"error: {f}", file=sys.stderr)
    if failed:
        print(f"{len(failed)} of {len(results) + len(failed)} episode(s) could not be generated; "
              f"the other {len(results)} are in {Path(args.out) / 'episodes.json'}",
              file=sys.stderr)
        return 1
    return 0
