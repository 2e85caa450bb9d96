"""`ventura-viz sample`: render sample-world episodes in parallel processes."""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ventura_viz.cli import command
from ventura_viz.errors import VenturaError
from ventura_viz.procs import die_with_parent
from ventura_viz.sim.world import TASK_TYPES


def episode_plan(episodes: int, seed: int, tasks: list[str], goal_choices: int = 0
                 ) -> list[tuple[int, str, str, int | None]]:
    """(seed, task type, file name, goal index) per episode; task types cycle so every type
    appears. With `goal_choices` K >= 2 each object_goal scene is rendered K times, naming each
    of its K objects in turn (files ..._g0, ..._g1, ...)."""
    plan = []
    for i in range(episodes):
        task = tasks[i % len(tasks)]
        if task == "object_goal" and goal_choices >= 2:
            plan += [(seed * 1000 + i, task, f"episode_{i:03d}_{task}_g{k}.mcap", k)
                     for k in range(goal_choices)]
        else:
            plan.append((seed * 1000 + i, task, f"episode_{i:03d}_{task}.mcap", None))
    return plan


def _render(job: tuple) -> dict:
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode

    seed, task, out, width, height, rate, goal_index, goal_choices, max_duration = job
    return generate_episode(EpisodeConfig(seed=seed, task_type=task, width=width, height=height,
                                          rate_hz=rate, goal_index=goal_index,
                                          goal_choices=max(goal_choices, 2),
                                          max_duration_s=max_duration), out)


@command("sample", "generate sample-world episodes (MuJoCo) as ROS 2 MCAP with ground truth")
def _sample_args(p: argparse.ArgumentParser):
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--episodes", type=int, default=10, help="number of episodes (default 10)")
    p.add_argument("--seed", type=int, default=0, help="base seed; same seed, same episodes")
    p.add_argument("--width", type=int, default=320, help="image width (default 320)")
    p.add_argument("--height", type=int, default=240, help="image height (default 240)")
    p.add_argument("--rate", type=float, default=10.0, help="frame rate in Hz (default 10)")
    p.add_argument("--tasks", nargs="+", choices=TASK_TYPES, default=list(TASK_TYPES),
                   help="task types to cycle through (default: all)")
    p.add_argument("--goal-choices", type=int, default=0, metavar="K",
                   help="object_goal scenes with K goal objects of different kinds, rendered K "
                        "times naming each in turn (contrastive training data; default off)")
    p.add_argument("--max-duration", type=float, default=None, metavar="S",
                   help="stop each episode after S seconds (default: drive to the goal)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="parallel rendering processes (default: CPU count)")

    def run(args: argparse.Namespace) -> int:
        from tqdm import tqdm

        if args.episodes < 1:
            raise VenturaError("--episodes must be at least 1")
        if args.width < 16 or args.height < 16 or args.rate <= 0:
            raise VenturaError("--width/--height must be >= 16 and --rate > 0")
        if args.goal_choices == 1 or args.goal_choices < 0 or args.goal_choices > 5:
            raise VenturaError("--goal-choices must be 0 (off) or 2 to 5")
        if args.max_duration is not None and args.max_duration <= 0:
            raise VenturaError("--max-duration must be positive")
        args.out.mkdir(parents=True, exist_ok=True)
        jobs = [(s, t, args.out / name, args.width, args.height, args.rate, k,
                 args.goal_choices, args.max_duration)
                for s, t, name, k in episode_plan(args.episodes, args.seed, args.tasks,
                                                  args.goal_choices)]
        results, failed = [], []
        with ProcessPoolExecutor(max_workers=max(1, args.jobs),
                                 initializer=die_with_parent) as pool:
            futures = {pool.submit(_render, j): j for j in jobs}
            for fut in tqdm(as_completed(futures), total=len(futures), desc="episodes",
                            unit="ep"):
                try:
                    results.append(fut.result())
                except (ValueError, VenturaError) as exc:
                    # one unlucky scene must not cost the others (or the index)
                    j = futures[fut]
                    failed.append(f"{Path(j[2]).name} (seed {j[0]}): {exc}")
        results.sort(key=lambda r: r["path"])
        index = args.out / "episodes.json"
        tmp = index.with_suffix(".json.partial")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(index)
        for r in results:
            print(f"{Path(r['path']).name:<44} {r['frames']:>4} frames  {r['duration_s']:>5.1f} s  "
                  f"{r['task_type']:<19} \"{r['caption']}\"")
        for f in failed:
            print(f"error: {f}", file=sys.stderr)
        if failed:
            print(f"{len(failed)} of {len(jobs)} episode(s) could not be generated; the other "
                  f"{len(results)} are in {index}", file=sys.stderr)
            return 1
        return 0

    return run
