"""Paired comparison of closed-loop runs: is one planner (or the system against a baseline)
better on the *same* scenes, or is the difference what chance gives at this many scenes?

Two runs of `eval closed-loop` with the same `--seed` drive the same scenes, so their outcomes
pair up scene by scene. Only the discordant pairs (one succeeded, the other did not) carry
information about the difference; McNemar's exact test asks whether they split more unevenly
than a fair coin would. At 8 scenes a group, a difference of 0.25 (two scenes) is never
significant: this is the check to run before calling a training round an improvement.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ventura_viz.errors import VenturaError
from ventura_viz.evaluation.closed_loop import CONDITIONS, _group_order, table_groups, wilson
from ventura_viz.system import BUNDLED_GROUNDING, BUNDLED_PLANNER, model_label

# Settings that change what the robot sees or how it is driven: a comparison of two planners
# should not differ in any of these (they would be compared too), so runs that do are refused
# unless the comparison is meant to be of such a setting (`settings_may_differ`: the scenes are
# the same, only how they are driven is not). The model settings (planner, guidance, steps,
# ensemble) are what a comparison compares.
SCENE_SETTINGS = ("plan_hz", "control_hz", "time_limit_s", "width", "height", "renderer",
                  "simulated_time")
# The five task groups whose mean the closed-loop targets are read from.
TASK_GROUPS = ("object_goal_seen", "object_goal_unseen", "obstacle_avoidance",
               "terrain_preference", "spatial")
ALPHA = 0.05
# The `eval closed-loop` flags that set some of them, to name in messages.
SETTING_FLAGS = {"plan_hz": "--plan-hz", "plan_hz_effective": "--plan-hz",
                 "time_limit_s": "--time-limit", "seed": "--seed", "num_steps": "--steps",
                 "guidance": "--guidance", "guidance_used": "--guidance",
                 "ensemble": "--ensemble", "planner": "--planner", "grounding": "--grounding"}
# A setting as asked and as it was used: where both runs recorded the used one, it is what is
# compared (--plan-hz 2.1 drives at 2 Hz, as --plan-hz 2 does; --guidance left out is the
# planner's recorded default).
USED = {"plan_hz": "plan_hz_effective", "guidance": "guidance_used"}
# What only matters to the conditions that run the planner, or the grounding policy: not a
# difference between runs compared on a condition that does not (straight ahead, oracle).
PLANNER_SETTINGS = ("planner", "guidance", "guidance_used", "num_steps", "ensemble")
GROUNDING_SETTINGS = ("grounding",)
USES_PLANNER = ("system", "empty_prompt")
USES_GROUNDING = ("system", "empty_prompt", "gt_mask")
USED_AS = {used: asked for asked, used in USED.items()}

def load_run(path: str | Path) -> dict:
    """A closed-loop run's results: its output folder or its `results.json`."""
    p = Path(path)
    f = p / "results.json" if p.is_dir() else p
    if not f.exists():
        raise VenturaError("no closed-loop results here (give the --out folder of `eval "
                           "closed-loop`, or its results.json)", p)
    try:
        res = json.loads(f.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VenturaError(f"not a readable results file ({exc})", f) from None
    if not isinstance(res, dict):
        raise VenturaError("not the results of `eval closed-loop` (not a JSON object)", f)
    if "rollout_outcomes" not in res:
        raise VenturaError("not the results of `eval closed-loop` (no rollout_outcomes; "
                           "the --json output leaves them out: use OUT/results.json)", f)
    if not isinstance(res["rollout_outcomes"], list):
        raise VenturaError("not the results of `eval closed-loop` (rollout_outcomes is not "
                           "a list)", f)
    if not isinstance(res.get("settings"), dict) or not res["settings"]:
        raise VenturaError("not the results of `eval closed-loop` (no settings: they say how "
                           "its scenes were driven)", f)
    for i, r in enumerate(res["rollout_outcomes"]):
        bad = _bad_outcome(r)
        if bad:
            raise VenturaError(f"rollout {i} is not a closed-loop outcome ({bad})", f)
    res["_path"] = str(f)
    return res


def _where(res: dict) -> str:
    """The file a run came from; a run still in memory (a benchmark's) is 'this run'."""
    return res.get("_path", "this run")


def _bad_outcome(r) -> str | None:
    if not isinstance(r, dict):
        return "not an object"
    if not isinstance(r.get("seed"), int) or isinstance(r.get("seed"), bool):
        return "its seed is not a whole number"
    for key in ("task_type", "group", "condition"):
        if not isinstance(r.get(key), str):
            return f"its {key} is not a name"
    if not isinstance(r.get("success"), bool):
        return "its success is not true or false"
    return None


def mcnemar_p(new_only: int, base_only: int, *, exact: bool = False) -> float:
    """Exact two-sided McNemar p-value: the chance of a split of the discordant pairs at least
    this uneven if neither side were better (binomial, p = 1/2). Rounded to 4 places for
    reading, unless `exact` (what the adjustment and the verdicts use)."""
    n = new_only + base_only
    if n == 0:
        return 1.0
    k = min(new_only, base_only)
    tail = math.fsum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    p = min(1.0, 2 * tail)
    return p if exact else round(p, 4)


def holm_adjusted(p_values: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjustment (1979) of a family of p-values: the smallest times m, the
    next times m - 1, ..., each at least its predecessor's, capped at 1. A row whose adjusted
    p is under alpha is significant with the chance of any false verdict in the family at
    most alpha, whatever the rows' dependence (the object-goal row overlaps its parts). Give
    it unrounded p-values; round what it returns for reading only."""
    order = sorted(p_values, key=lambda k: p_values[k])
    m, running, out = len(order), 0.0, {}
    for i, k in enumerate(order):
        running = max(running, min(1.0, (m - i) * p_values[k]))
        out[k] = running
    return out


def paired_difference_ci95(both: int, new_only: int, base_only: int, neither: int
                           ) -> tuple[float, float]:
    """95% interval of new rate - base rate on paired outcomes: Newcombe's method 10 (1998),
    the Wilson intervals of both rates combined with the correlation of the pairs (phi, with
    its continuity correction). Sound at 0 and at n, unlike the Wald interval."""
    n = both + new_only + base_only + neither
    if n == 0:
        return (-1.0, 1.0)
    p1, p2 = (both + new_only) / n, (both + base_only) / n
    l1, u1 = wilson(both + new_only, n, rounded=False)
    l2, u2 = wilson(both + base_only, n, rounded=False)
    margins = ((both + new_only) * (base_only + neither) * (both + base_only) *
               (new_only + neither))
    phi = 0.0
    if margins > 0:
        cross = both * neither - new_only * base_only
        corrected = cross - n / 2 if cross > n / 2 else cross if cross < 0 else 0.0
        phi = corrected / math.sqrt(margins)
    d = p1 - p2
    lower = d - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2)
                              + (u2 - p2) ** 2))
    upper = d + math.sqrt(max(0.0, (p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1)
                              + (u1 - p1) ** 2))
    return (round(max(-1.0, lower), 3), round(min(1.0, upper), 3))


def _outcomes(res: dict, condition: str) -> dict:
    rows = [r for r in res["rollout_outcomes"] if r.get("condition") == condition]
    if not rows:
        have = sorted({r.get("condition") for r in res["rollout_outcomes"]},
                      key=lambda c: CONDITIONS.index(c) if c in CONDITIONS else 99)
        raise VenturaError(f"no {condition!r} rollouts in this run (it has: "
                           f"{', '.join(map(str, have)) or 'none'})", _where(res))
    return {(r["seed"], r["task_type"], r["group"]): bool(r["success"]) for r in rows}


# What a run's settings hold besides what it compares: not shown as a difference.
NOT_COMPARED = ("jobs", "record", "episodes", "tasks", "conditions", "torch_threads_per_scene")


def _named(key: str) -> str:
    """A setting as a person set it: `time_limit_s (--time-limit)`."""
    return f"{key} ({SETTING_FLAGS[key]})" if key in SETTING_FLAGS else key


def _setting(settings: dict, key: str):
    """A run's setting, with the bundled models named one way whichever way the run named
    them (runs before `model_label` recorded the folder as it was given)."""
    v = settings.get(key)
    if key in ("planner", "grounding") and v is not None and v != "bundled":
        return model_label(v, BUNDLED_PLANNER if key == "planner" else BUNDLED_GROUNDING)
    return v


def _compared_keys(sa: dict, sb: dict, conditions: tuple[str, ...]) -> list[str]:
    """The settings that say how two runs drove `conditions` (the base's and the new's): the
    used value where both recorded it, not the asked one; the model settings only where both
    conditions run that model."""
    keys = set(sa) | set(sb)
    keys -= {asked for asked, used in USED.items() if used in sa and used in sb}
    keys -= {used for asked, used in USED.items() if not (used in sa and used in sb)}
    if not all(c in USES_PLANNER for c in conditions):
        keys -= set(PLANNER_SETTINGS)
    if not all(c in USES_GROUNDING for c in conditions):
        keys -= set(GROUNDING_SETTINGS)
    return sorted(k for k in keys if k not in NOT_COMPARED)


def _settings_differ(sa: dict, sb: dict, conditions: tuple[str, ...]) -> dict:
    """{setting: [base, new]} for what the runs did differently in driving `conditions`."""
    return {k: [_setting(sa, k), _setting(sb, k)] for k in _compared_keys(sa, sb, conditions)
            if _setting(sa, k) != _setting(sb, k)}


def compare_runs(base: dict, new: dict | None = None, *, condition: str = "system",
                 baseline: str | None = None, settings_may_differ: bool = False) -> dict:
    """`new`'s `condition` against `base`'s on the scenes both drove; with `new` None,
    `base`'s `condition` against its own `baseline` condition (say, system vs straight).
    Runs that drove their scenes differently (`SCENE_SETTINGS`: plan rate, time limit, image
    size...) are refused unless `settings_may_differ`: then those settings are what is
    compared, and the result lists them under `settings_differ`."""
    base_condition = baseline or condition
    differ = {}
    if new is None:
        if baseline is None:
            raise VenturaError("give a second run, or --baseline CONDITION to compare within one")
        new = base
    else:
        sa, sb = base["settings"], new["settings"]
        differ = _settings_differ(sa, sb, (base_condition, condition))
        driven = [f"{_named(k)}: {a!r} in {_where(base)}, {b!r} here"
                  for k, (a, b) in differ.items() if USED_AS.get(k, k) in SCENE_SETTINGS]
        if driven and not settings_may_differ:
            raise VenturaError(f"the runs drove their scenes differently ({'; '.join(driven)}); "
                               "rerun one with the other's settings (those without a flag "
                               "come from the ventura-viz version that ran it), or give "
                               "--settings-may-differ to compare the settings themselves",
                               _where(new))
    _outcomes(new, condition)   # a condition the run lacks says so before anything else
    same_run = new is base or ("_path" in new and "_path" in base and
                               Path(new["_path"]).resolve() == Path(base["_path"]).resolve())
    if same_run and base_condition == condition:
        raise VenturaError(f"this compares the {condition!r} rollouts with themselves: give "
                           "another run, or --baseline another condition", _where(new))
    base_label = f"{base_condition} of {_where(base)}"
    new_label = f"{condition} of {_where(new)}"
    a, b = _outcomes(base, base_condition), _outcomes(new, condition)
    shared = sorted(set(a) & set(b))
    if not shared:
        sa, sb = base["settings"].get("seed"), new["settings"].get("seed")
        why = (f"--seed {sa} in {_where(base)}, --seed {sb} here" if sa != sb else
               "the same --seed, but no task group in common")
        raise VenturaError(f"the runs share no scenes ({why}): run both with the same --seed "
                           "and --tasks", _where(new))
    groups: dict[str, list] = {}
    for key in shared:
        for g in (*table_groups(key[2]), "all"):
            groups.setdefault(g, []).append(key)
    table, exact = {}, {}
    for g in sorted(groups, key=lambda g: (g == "all", _group_order(g))):
        keys = groups[g]
        n = len(keys)
        both = sum(a[k] and b[k] for k in keys)
        new_only = sum(b[k] and not a[k] for k in keys)
        base_only = sum(a[k] and not b[k] for k in keys)
        base_wins, new_wins = both + base_only, both + new_only
        ci = paired_difference_ci95(both, new_only, base_only, n - both - new_only - base_only)
        table[g] = {"n": n, "base_success": round(base_wins / n, 3),
                    "new_success": round(new_wins / n, 3),
                    "difference": round((new_wins - base_wins) / n, 3),
                    "difference_ci95": ci,
                    "new_only": new_only, "base_only": base_only,
                    "p_value": mcnemar_p(new_only, base_only)}
        exact[g] = mcnemar_p(new_only, base_only, exact=True)
    # `all` is the one question asked of every comparison, tested as it is; the task rows are
    # a family of several, so their verdicts read Holm-adjusted p-values (one row at 0.04
    # among six is what chance gives about a fifth of the time).
    family = holm_adjusted({g: p for g, p in exact.items() if g != "all"})
    for g, c in table.items():
        p = family.get(g, exact[g])
        c["p_adjusted"] = round(p, 4)
        c["verdict"] = ("new better" if p < ALPHA and c["new_only"] > c["base_only"] else
                        "base better" if p < ALPHA else "no clear difference")
    five = [table[g] for g in TASK_GROUPS if g in table]
    left_out = {}
    for side, only in (("base", set(a) - set(b)), ("new", set(b) - set(a))):
        for key in only:
            left_out.setdefault(side, {}).setdefault(key[2], 0)
            left_out[side][key[2]] += 1
    out = {"base": base_label, "new": new_label, "scenes_compared": len(shared),
           "scenes_left_out": len(set(a) ^ set(b)), "left_out_by_side": left_out,
           "alpha": ALPHA, "adjustment": "holm over the task rows; all as it is",
           "settings_differ": differ, "table": table}
    if five:
        out["mean_of_task_groups_base"] = round(sum(c["base_success"] for c in five) / len(five), 3)
        out["mean_of_task_groups_new"] = round(sum(c["new_success"] for c in five) / len(five), 3)
        out["task_groups_in_mean"] = [g for g in TASK_GROUPS if g in table]
    return out


def _p(p: float) -> str:
    """A p-value for reading: three places, and '<0.001' rather than a p of 0.000."""
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def markdown_comparison(res: dict) -> str:
    lines = [f"base: {res['base']}", f"new:  {res['new']}"]
    differ = res.get("settings_differ") or {}
    if differ:
        lines.append("settings that differ (base -> new): " + "; ".join(
            f"{_named(k)} {a!r} -> {b!r}" for k, (a, b) in differ.items()))
    lines += ["",
             "Scene by scene on the scenes both drove. new only / base only: the scenes only "
             "that side succeeded on;",
             "p: McNemar's exact test on those; p adj.: the task rows' p-values adjusted "
             "together (Holm), since with",
             "several rows one of them falls under 0.05 by chance far more often than 1 in 20; "
             f"a verdict needs p adj. < {res['alpha']}.",
             "`all` pools every scene and is tested as it is. The interval (Newcombe's, "
             "unadjusted) and the exact test may",
             "disagree at the edge; the verdict follows the test. The mean averages the task "
             "groups' rates.", "",
             "| task | n | base | new | difference [95% interval] | new only | base only | "
             "p (McNemar) | p adj. | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    for g, c in res["table"].items():
        lo, hi = c["difference_ci95"]
        lines.append(f"| {g.replace('_', ' ')} | {c['n']} | {c['base_success']:.2f} | "
                     f"{c['new_success']:.2f} | {c['difference']:+.2f} [{lo:+.2f}, {hi:+.2f}] | "
                     f"{c['new_only']} | "
                     f"{c['base_only']} | {_p(c['p_value'])} | "
                     f"{_p(c.get('p_adjusted', c['p_value']))} | {c['verdict']} |")
    after = []   # paragraphs of their own: not rows of the table, nor one line
    if "mean_of_task_groups_base" in res:
        after.append(f"mean of the task groups ({', '.join(res['task_groups_in_mean'])}): "
                     f"base {res['mean_of_task_groups_base']:.2f}, new "
                     f"{res['mean_of_task_groups_new']:.2f}")
    for side, groups in res["left_out_by_side"].items():
        after.append(f"left out, driven by {side} only: " + ", ".join(
            f"{n} {g.replace('_', ' ')}" for g, n in sorted(groups.items(),
                                                             key=lambda x: _group_order(x[0]))))
    return "\n".join(lines + [x for a in after for x in ("", a)]) + "\n"
