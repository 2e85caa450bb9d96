"""Many sample-world episodes at once, in parallel processes, with an index."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from ventura_viz.errors import VenturaError, check_own_folder
from ventura_viz.procs import die_with_parent
from ventura_viz.vocab import TASK_TYPES


@dataclass(frozen=True)
class SampleConfig:
    """What `ventura-viz sample` renders (flags are built from these defaults).

    Attributes:
        episodes: number of scenes.
        seed: base seed; the same seed gives the same episodes.
        width, height: image size in pixels.
        rate_hz: frame rate.
        tasks: task types to cycle through.
        goal_choices: K >= 2 renders each object-goal scene K times, naming each of its K goal
            objects in turn, each terrain scene twice, "stay on the sidewalk" and "drive
            over the grass", and each spatial scene twice, passing the object on the left and
            on the right (contrastive data); 0 is off.
        max_duration_s: stop each episode after this long (None: drive to the goal).
    """

    episodes: int = 10
    seed: int = 0
    width: int = 320
    height: int = 240
    rate_hz: float = 10.0
    tasks: tuple[str, ...] = TASK_TYPES
    goal_choices: int = 0
    max_duration_s: float | None = None

    def validate(self) -> None:
        if self.episodes < 1:
            raise VenturaError("--episodes must be at least 1")
        if self.width < 16 or self.height < 16 or self.rate_hz <= 0:
            raise VenturaError("--width/--height must be >= 16 and --rate > 0")
        if self.goal_choices == 1 or self.goal_choices < 0 or self.goal_choices > 5:
            raise VenturaError("--goal-choices must be 0 (off) or 2 to 5")
        if self.max_duration_s is not None and self.max_duration_s <= 0:
            raise VenturaError("--max-duration must be positive")
        bad = [t for t in self.tasks if t not in TASK_TYPES]
        if bad:
            raise VenturaError(f"unknown task type(s) {bad}; choose from {', '.join(TASK_TYPES)}")


CHOICE_TASKS = ("object_goal", "terrain_preference", "spatial", "obstacle_avoidance")
"""The task types `goal_choices` renders as choice scenes (one scene, several instructions)."""


def episode_plan(episodes: int, seed: int, tasks, goal_choices: int = 0
                 ) -> list[tuple[int, str, str, int | None]]:
    """(seed, task type, file name, goal index) per episode; task types cycle so every type
    appears. With `goal_choices` K >= 2 each object_goal scene is rendered K times, naming each
    of its K objects in turn (files ..._g0, ..._g1, ...), each terrain_preference scene
    twice (sidewalk, grass), each spatial scene twice (left, right) and each obstacle-avoidance
    scene twice (avoid the object, go to it)."""
    plan = []
    for i in range(episodes):
        task = tasks[i % len(tasks)]
        if task in CHOICE_TASKS and goal_choices >= 2:
            # terrain, spatial and verb choice scenes have two instructions whatever K is
            k_choices = goal_choices if task == "object_goal" else 2
            plan += [(seed * 1000 + i, task, f"episode_{i:03d}_{task}_g{k}.mcap", k)
                     for k in range(k_choices)]
        else:
            plan.append((seed * 1000 + i, task, f"episode_{i:03d}_{task}.mcap", None))
    return plan


def _render(job: tuple) -> dict:
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode

    seed, task, out, cfg, goal_index = job
    return generate_episode(EpisodeConfig(seed=seed, task_type=task, width=cfg.width,
                                          height=cfg.height, rate_hz=cfg.rate_hz,
                                          goal_index=goal_index,
                                          goal_choices=max(cfg.goal_choices, 2),
                                          max_duration_s=cfg.max_duration_s), out)


def sample_episodes(out: str | Path, cfg: SampleConfig, *, jobs: int = 1,
                    progress: bool = False, overwrite: bool = False
                    ) -> tuple[list[dict], list[str]]:
    """Render the episodes of `cfg` into `out` and write `out/episodes.json` (atomically).

    Returns (one summary per episode, sorted by path; a line per episode that could not be
    made). One unlucky scene does not cost the others, or the index. A folder that holds an
    earlier run (its episodes.json) is refused unless `overwrite`: its index goes first (the
    folder is then incomplete until the new one is written), and its episodes that this run
    does not make again go last, so two runs are never mixed under one index."""
    from tqdm import tqdm

    cfg.validate()
    out = Path(out)
    # an export, a workspace or a model folder given as --out is refused, not mixed with
    check_own_folder(out, ("episodes.json", "episode_*.mcap"), "sample")
    index = out / "episodes.json"
    earlier: list[Path] = []
    if index.exists():
        if not overwrite:
            raise VenturaError("holds the episodes of an earlier run (episodes.json); pass "
                               "--overwrite to replace them, or choose another --out", out)
        try:
            earlier = [out / Path(r["path"]).name for r in json.loads(index.read_text())]
        except (OSError, ValueError, TypeError, KeyError):
            earlier = sorted(out.glob("episode_*.mcap"))
        index.unlink()
    out.mkdir(parents=True, exist_ok=True)
    work = [(s, t, out / name, cfg, k)
            for s, t, name, k in episode_plan(cfg.episodes, cfg.seed, cfg.tasks,
                                              cfg.goal_choices)]
    results, failed = [], []
    with ProcessPoolExecutor(max_workers=max(1, jobs), initializer=die_with_parent) as pool:
        futures = {pool.submit(_render, j): j for j in work}
        # choice scenes are rendered once per instruction: the bar counts renders then
        unit = "render" if len(work) > cfg.episodes else "ep"
        for fut in tqdm(as_completed(futures), total=len(futures), desc=f"{unit}s", unit=unit,
                        disable=not progress):
            try:
                results.append(fut.result())
            except (ValueError, VenturaError) as exc:
                j = futures[fut]
                failed.append(f"{Path(j[2]).name} (seed {j[0]}): {exc}")
    results.sort(key=lambda r: r["path"])
    tmp = index.with_suffix(".json.partial")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(index)
    made = {Path(r["path"]).name for r in results}
    for stale in earlier:
        if stale.name not in made:
            stale.unlink(missing_ok=True)
    return results, failed
