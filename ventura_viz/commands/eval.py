"""`ventura-viz eval`: the planning system open loop on an export, or closed loop in the sample
world, with baselines in the same run."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ventura_viz.datasets.schema import SPLITS
from ventura_viz.commands._args import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)

NAME = "eval"
HELP = ("evaluate planner + grounding: open loop on an export (mask IoU, L2) or closed loop in "
        "the sample world (success rates), with baselines; compare closed-loop runs")
SUB_VERBS = ("open-loop", "closed-loop", "compare")
DEFAULT_JOBS = max(1, min(4, os.cpu_count() or 1))


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="mode", metavar="MODE", required=True)
    ol = sub.add_parser("open-loop", help="mask IoU, waypoint L2 and Hausdorff on an export "
                        "(`eval --data DS` means this)",
                        description="Open loop on an export: mask IoU against the labels, mean "
                        "L2 / Hausdorff of grounded waypoints, per task and seen/unseen, with "
                        "straight-ahead, empty-prompt and ground-truth-mask baselines.")
    _model_args(ol)
    ol.add_argument("--data", type=Path, required=True, help="a `ventura` export folder")
    ol.add_argument("--split", choices=SPLITS + ("all",), default="test",
                    help="which split of the export to evaluate (default test)")
    ol.add_argument("--max-samples", type=positive_int, help="evaluate a random subset")
    ol.add_argument("--seed", type=nonnegative_int, default=0,
                    help="seed of the subset and the noise")
    ol.set_defaults(_mode=_open_loop)

    from ventura_viz.evaluation.closed_loop import (
        CLOSED_LOOP_TASKS,
        CONDITIONS,
        ClosedLoopConfig,
    )

    d = ClosedLoopConfig()
    cl = sub.add_parser(
        "closed-loop", help="the planner drives the robot in seeded sample-world scenes",
        description="Closed loop in the sample world: the robot starts at rest, re-plans from "
        "its rendered camera image at --plan-hz, follows the grounded waypoints (pure "
        "pursuit) and stops on arrival, contact, or the time limit. Every scene is driven by "
        "the system and by each baseline (empty prompt, ground-truth mask through the "
        "grounding policy, the oracle route, straight ahead). Writes OUT/results.json, "
        "OUT/table.md, OUT/overview.rrd, OUT/overview.png and a ROS 2 MCAP per rollout in "
        "OUT/rollouts/.")
    _model_args(cl)
    cl.add_argument("--episodes", type=positive_int, default=d.episodes,
                    help=f"scenes per task type; object goal gets this many with seen and as "
                         f"many with unseen targets (default {d.episodes})")
    cl.add_argument("--tasks", nargs="+", default=list(d.tasks), metavar="TASK",
                    help=f"task types (default: {' '.join(CLOSED_LOOP_TASKS)}; task_agnostic "
                         "too if asked)")
    cl.add_argument("--conditions", nargs="+", default=list(d.conditions), metavar="NAME",
                    help=f"system and baselines to run (default: {' '.join(CONDITIONS)})")
    cl.add_argument("--seed", type=nonnegative_int, default=d.seed,
                    help=f"which scenes; the same seed gives the same scenes and outcomes "
                         f"(default {d.seed})")
    cl.add_argument("--plan-hz", type=positive_float, default=d.plan_hz,
                    help=f"re-planning rate in simulated time (default {d.plan_hz})")
    cl.add_argument("--time-limit", type=positive_float, default=d.time_limit_s,
                    help=f"seconds of simulated time per rollout (default {d.time_limit_s:g})")
    cl.add_argument("--jobs", "-j", type=positive_int, default=DEFAULT_JOBS,
                    help=f"scenes driven at once, in processes, one thread each (default "
                         f"{DEFAULT_JOBS}: the cores, at most 4)")
    cl.add_argument("--out", type=Path, default=Path("closed_loop"),
                    help="results folder (default ./closed_loop)")
    cl.add_argument("--overwrite", action="store_true",
                    help="replace an earlier run's results and recordings in --out")
    rec = cl.add_mutually_exclusive_group()
    rec.add_argument("--record-failures-only", action="store_true",
                     help="write a rollout recording only for failed rollouts")
    rec.add_argument("--no-recordings", action="store_true",
                     help="write no rollout recordings (results, table and overview only)")
    cl.set_defaults(_mode=_closed_loop)

    cmp_ = sub.add_parser(
        "compare", help="paired comparison of closed-loop runs on the same scenes (McNemar)",
        description="Scene by scene, on the scenes both drove: NEW's --condition against "
        "BASE's (two runs with the same --seed, e.g. a trained planner against the bundled "
        "one), or with one run and --baseline, its --condition against its own baseline "
        "condition (e.g. system against straight). Per task group: both success rates, the "
        "difference with its 95% interval (Newcombe's, for paired rates), the discordant "
        "scenes and McNemar's exact p-value (the task rows' adjusted together, Holm's "
        "method, for the verdicts), so that a difference chance gives at this many scenes "
        "is not taken for an improvement.")
    cmp_.add_argument("base", type=Path, metavar="BASE",
                      help="a closed-loop --out folder (or its results.json): the reference")
    cmp_.add_argument("new", type=Path, nargs="?", metavar="NEW",
                      help="a second run on the same scenes (left out: compare within BASE)")
    cmp_.add_argument("--condition", default="system", choices=CONDITIONS,
                      help="the condition compared (default system)")
    cmp_.add_argument("--baseline", choices=CONDITIONS,
                      help="compare against this condition (of BASE) instead of BASE's "
                           "--condition; needed with one run")
    cmp_.add_argument("--settings-may-differ", action="store_true",
                      help="compare runs that drove the same scenes differently (plan rate, "
                           "time limit, image size): those settings are then what is compared")
    cmp_.add_argument("--json", action="store_true", help="print the result as JSON")
    cmp_.set_defaults(_mode=_compare)


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", type=Path, help="planner folder (default: bundled)")
    p.add_argument("--grounding", type=Path, help="grounding folder (default: bundled)")
    p.add_argument("--steps", type=positive_int, default=4, help="denoising steps (default 4)")
    p.add_argument("--ensemble", type=positive_int, default=1,
                   help="masks drawn per plan from different noise, averaged (default 1, as "
                        "the app)")
    p.add_argument("--guidance", type=nonnegative_float,
                   help="classifier-free guidance (default: the planner's recorded default, "
                        "what the app runs)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    return args._mode(args)


def _open_loop(args: argparse.Namespace) -> int:
    from ventura_viz.evaluation.open_loop import evaluate
    from ventura_viz.system import load_system

    system = load_system(args.planner, args.grounding)
    res = evaluate(args.data, system, split=args.split, num_steps=args.steps,
                   guidance=args.guidance, ensemble=args.ensemble,
                   max_samples=args.max_samples, seed=args.seed)
    if args.json:
        print(json.dumps(res))
        return 0
    print("settings: " + ", ".join(f"{k}={v}" for k, v in res["settings"].items()))
    for k, v in res.items():
        if not isinstance(v, dict):
            print(f"{k:>36}: {v}")
    for group in ("per_task", "seen_unseen"):
        for name, sub in res[group].items():
            print(f"  {group}/{name}: " + ", ".join(
                f"{k}={v}" for k, v in sub.items() if k in ("samples", "mask_iou", "mean_l2_m")))
    return 0


def _closed_loop(args: argparse.Namespace) -> int:
    from ventura_viz.evaluation.closed_loop import (
        ClosedLoopConfig,
        evaluate_closed_loop,
        markdown_table,
    )

    cfg = ClosedLoopConfig(
        episodes=args.episodes, tasks=tuple(args.tasks), conditions=tuple(args.conditions),
        seed=args.seed, plan_hz=args.plan_hz, time_limit_s=args.time_limit,
        num_steps=args.steps, guidance=args.guidance, ensemble=args.ensemble,
        record="none" if args.no_recordings else
        "failures" if args.record_failures_only else "all")
    res = evaluate_closed_loop(cfg, planner_dir=args.planner, grounding_dir=args.grounding,
                               out=args.out, jobs=args.jobs, progress=not args.json,
                               overwrite=args.overwrite)
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "rollout_outcomes"}))
        return 0
    print(markdown_table(res))
    n = res["episodes"]
    recorded = sum(1 for r in res["rollout_outcomes"] if r.get("recording"))
    print(f"{n} scene{'s' * (n != 1)}, {res['rollouts']} rollout{'s' * (res['rollouts'] != 1)} in {res['wall_s']} s; "
          f"results in {args.out}/results.json, the table in {args.out}/table.md, the "
          f"overview in {args.out}/overview.png and {args.out}/overview.rrd "
          f"(`rerun {args.out}/overview.rrd`)"
          + (f"; {recorded} recording{'s' * (recorded != 1)} in {args.out}/rollouts/ (watch "
             f"them with `ventura-viz app {args.out}/rollouts`)" if recorded else
             "; no recordings"))
    return 0


def _compare(args: argparse.Namespace) -> int:
    from ventura_viz.evaluation.compare import compare_runs, load_run, markdown_comparison

    base = load_run(args.base)
    new = load_run(args.new) if args.new is not None else None
    res = compare_runs(base, new, condition=args.condition, baseline=args.baseline,
                       settings_may_differ=args.settings_may_differ)
    print(json.dumps(res) if args.json else markdown_comparison(res), end="\n" if args.json
          else "")
    return 0


def normalise_argv(argv: list[str]) -> list[str]:
    """`eval --data DS ...` (the verb before it had modes) still means `eval open-loop`."""
    if argv and argv[0] == NAME and (len(argv) == 1 or argv[1] not in
                                     SUB_VERBS + ("-h", "--help")):
        if len(argv) > 1:
            return [NAME, "open-loop", *argv[1:]]
    return argv
