"""`ventura-viz sample`: render sample-world episodes in parallel processes."""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ventura_viz.cli import command
from ventura_viz.errors import VenturaError
from ventura_viz.sim.world import TASK_TYPES


def episode_plan(episodes: int, seed: int, tasks: list[str]) -> list[tuple[int, str, str]]:
    """(seed, task type, file name) per episode; task types cycle so every type appears."""
    return [(seed * 1000 + i, tasks[i % len(tasks)], f"episode_{i:03d}_{tasks[i % len(tasks)]}.mcap")
            for i in range(episodes)]


def _render(job: tuple) -> dict:
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode

    seed, task, out, width, height, rate = job
    return generate_episode(EpisodeConfig(seed=seed, task_type=task, width=width, height=height,
                                          rate_hz=rate), out)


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
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="parallel rendering processes (default: CPU count)")

    def run(args: argparse.Namespace) -> int:
        from tqdm import tqdm

        if args.episodes < 1:
            raise VenturaError("--episodes must be at least 1")
        if args.width < 16 or args.height < 16 or args.rate <= 0:
            raise VenturaError("--width/--height must be >= 16 and --rate > 0")
        args.out.mkdir(parents=True, exist_ok=True)
        jobs = [(s, t, args.out / name, args.width, args.height, args.rate)
                for s, t, name in episode_plan(args.episodes, args.seed, args.tasks)]
        results = []
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(_render, j) for j in jobs]
            for fut in tqdm(as_completed(futures), total=len(futures), desc="episodes",
                            unit="ep"):
                results.append(fut.result())
        results.sort(key=lambda r: r["path"])
        index = args.out / "episodes.json"
        tmp = index.with_suffix(".json.partial")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(index)
        for r in results:
            print(f"{Path(r['path']).name:<44} {r['frames']:>4} frames  {r['duration_s']:>5.1f} s  "
                  f"{r['task_type']:<19} \"{r['caption']}\"")
        return 0

    return run
