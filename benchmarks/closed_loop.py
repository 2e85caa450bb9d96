"""Closed-loop success in the sample world (see ventura_viz.evaluation.closed_loop): the bundled
planning system drives the robot on seeded task scenes, and every baseline drives the same
scenes in the same run (empty prompt, ground-truth mask through the grounding policy, the oracle
route, straight ahead). Success rates per task group with 95% Wilson intervals are in `table`;
the flat keys are `{group}_success` for the system and `{group}_success_{baseline}`. Paired
on the same scenes, `{group}_wins_losses_vs_{baseline}` counts the scenes only the system
(first) or only the baseline (second) succeeded on, and `{group}_p_vs_{baseline}` is McNemar's
exact p-value of that split (`ventura-viz eval compare`), for straight ahead and the empty prompt;
`{group}_p_adjusted_vs_{baseline}` is the same adjusted with the other task rows (Holm; `all`
as it is).

Targets (issue 18): object goal seen >= 0.8, >= 0.4 above straight ahead and >= 0.3 above the
empty prompt; unseen >= 0.7; obstacle avoidance success >= 0.8 with at most half the collisions
of straight ahead; terrain preference and spatial >= 0.25 above straight ahead.

Scenes: `--seed 1` (the default here) is the report set. Seed 0 is the development set: the
controller's gains, the stop rule and the arrival rules were chosen on it, never on seed 1.
What it measures is what `ventura-viz eval closed-loop` runs by default (2 Hz re-planning,
4 denoising steps, the planner's recorded guidance), with 8 scenes per task type and 2 jobs so
that it ends in about a quarter of an hour on 2 cores."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit, peak_rss_mb  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--episodes", type=int, default=8, help="scenes per task type (default 8)")
    ap.add_argument("--seed", type=int, default=1, help="scene set (default 1, the report set)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--planner", type=Path)
    ap.add_argument("--grounding", type=Path)
    ap.add_argument("--out", type=Path, help="also keep results, overview and failed rollouts")
    args = ap.parse_args()
    from ventura_viz.evaluation.closed_loop import ClosedLoopConfig, evaluate_closed_loop

    cfg = ClosedLoopConfig(episodes=args.episodes, seed=args.seed,
                           record="failures" if args.out else "none")
    res = evaluate_closed_loop(cfg, planner_dir=args.planner, grounding_dir=args.grounding,
                               out=args.out, jobs=args.jobs, progress=not args.json)
    # The targets are differences from baselines on the same scenes: say, per group, how
    # likely a split of the scenes that uneven is by chance (McNemar's exact test).
    from ventura_viz.evaluation.compare import compare_runs

    for baseline in ("straight", "empty_prompt"):
        if baseline in cfg.conditions and "system" in cfg.conditions:
            paired = compare_runs(res, condition="system", baseline=baseline)
            for group, cell in paired["table"].items():
                res[f"{group}_p_vs_{baseline}"] = cell["p_value"]
                res[f"{group}_p_adjusted_vs_{baseline}"] = cell["p_adjusted"]
                res[f"{group}_wins_losses_vs_{baseline}"] = [cell["new_only"],
                                                             cell["base_only"]]
    res.pop("rollout_outcomes")
    res["scene_set"] = "report" if args.seed == 1 else "development" if args.seed == 0 \
        else "custom"
    res["peak_rss_mb_driver"] = round(peak_rss_mb(), 1)
    emit(res, args)


if __name__ == "__main__":
    main()
