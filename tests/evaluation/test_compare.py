"""Paired comparison of closed-loop runs, on real runs in the sample world (the oracle route and
straight ahead: no planner, a few seconds a scene)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from helpers import run_cli
from ventura_viz.errors import VenturaError
from ventura_viz.evaluation.closed_loop import ClosedLoopConfig, evaluate_closed_loop
from ventura_viz.evaluation.compare import (
    compare_runs,
    holm_adjusted,
    load_run,
    mcnemar_p,
    paired_difference_ci95,
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "run"
    cfg = ClosedLoopConfig(episodes=2, tasks=("object_goal", "obstacle_avoidance"),
                           conditions=("oracle", "straight"), time_limit_s=25,
                           record="none")
    evaluate_closed_loop(cfg, out=out, progress=False)
    return out


def test_mcnemar_exact_p_values():
    # two-sided exact binomial on the discordant pairs, by hand: 2 * P(X <= k), X ~ B(n, 1/2)
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(5, 0) == pytest.approx(2 / 32, abs=1e-4)     # 0.0625: five of five
    assert mcnemar_p(0, 6) == pytest.approx(2 / 64, abs=1e-4)     # 0.03125
    want = 2 * sum(math.comb(14, i) for i in range(6)) / 2 ** 14  # 9 against 5
    assert mcnemar_p(9, 5) == pytest.approx(want, abs=1e-4) and 0.42 < want < 0.43
    assert mcnemar_p(3, 3) == 1.0


def test_holm_adjustment_by_hand():
    # sorted 0.01, 0.03, 0.04, 0.5: times 4, 3, 2, 1, each at least the one before
    got = holm_adjusted({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.5})
    assert got == {"a": 0.04, "c": 0.09, "b": 0.09, "d": 0.5}
    assert holm_adjusted({"a": 0.6, "b": 0.7}) == {"a": 1.0, "b": 1.0}
    assert holm_adjusted({}) == {}


def _run_of(outcomes: list[tuple[str, bool]], seed0: int = 0) -> dict:
    """A results dict as `eval closed-loop` writes it, from (group, success) per scene."""
    rows = [{"seed": seed0 + i, "task_type": g.replace("_seen", "").replace("_unseen", ""),
             "group": g, "condition": "system", "success": ok}
            for i, (g, ok) in enumerate(outcomes)]
    return {"settings": {"seed": 0}, "rollout_outcomes": rows}


def test_a_task_row_under_005_alone_is_no_verdict_among_several():
    """Six task rows: spatial wins 6 of 6 discordant scenes (p 0.031) and nothing else
    differs; adjusted with its family, 0.031 is no verdict. The pooled row is tested as it is."""
    groups = ("object_goal_seen", "object_goal_unseen", "obstacle_avoidance",
              "terrain_preference", "spatial")
    base = [(g, i % 2 == 0) for g in groups for i in range(8)]    # 4 of 8 in every group
    spatial = [i for i, (g, _) in enumerate(base) if g == "spatial"]
    # new reaches every spatial scene; base fails two more of them than it did
    new = [(g, ok or i in spatial) for i, (g, ok) in enumerate(base)]
    base2 = [(g, ok and i not in spatial[:4]) for i, (g, ok) in enumerate(base)]
    res = compare_runs(_run_of(base2), _run_of(new))
    sp = res["table"]["spatial"]
    assert (sp["new_only"], sp["base_only"]) == (6, 0)
    assert sp["p_value"] == pytest.approx(0.0312, abs=1e-4)
    assert sp["p_adjusted"] > 0.05 and sp["verdict"] == "no clear difference"
    al = res["table"]["all"]
    assert al["p_adjusted"] == al["p_value"] == sp["p_value"]
    assert al["verdict"] == "new better"
    # alone in its family (only spatial driven), the same split is a verdict
    only = compare_runs(_run_of([x for x in base2 if x[0] == "spatial"]),
                        _run_of([x for x in new if x[0] == "spatial"]))
    assert only["table"]["spatial"]["verdict"] == "new better"


def test_paired_interval_covers_the_true_difference_about_95_percent_of_the_time():
    """Newcombe's paired interval on simulated scene outcomes (both succeed, only new, only
    base, neither): near 95% coverage where the pairs are correlated, as with real planners on
    shared scenes (ignoring the correlation, or taking it the wrong way round, covers 99-100%:
    too wide to tell planners apart)."""
    import numpy as np

    rng = np.random.default_rng(0)
    for probs, n in (((0.3, 0.15, 0.05, 0.5), 24), ((0.6, 0.1, 0.1, 0.2), 40)):
        d = probs[1] - probs[2]
        tables = rng.multinomial(n, probs, size=3000)
        cover = np.mean([lo <= d <= hi for lo, hi in
                         (paired_difference_ci95(*map(int, t)) for t in tables)])
        assert 0.93 <= cover <= 0.975, (probs, cover)
    assert paired_difference_ci95(0, 0, 0, 0) == (-1.0, 1.0)
    lo, hi = paired_difference_ci95(3, 5, 0, 16)     # five wins, no loss
    assert 0 < lo < 5 / 24 < hi < 1
    assert paired_difference_ci95(24, 0, 0, 0)[0] < 0 < paired_difference_ci95(24, 0, 0, 0)[1]


def test_within_a_run_the_oracle_against_straight_ahead(run_dir):
    run = load_run(run_dir)
    res = compare_runs(run, condition="oracle", baseline="straight")
    t = res["table"]
    # the same rates as the run's own table, now paired
    assert t["object_goal"]["new_success"] == run["object_goal_success_oracle"] == 1.0
    assert t["object_goal"]["base_success"] == run["object_goal_success_straight"]
    assert t["obstacle_avoidance"]["base_success"] == run["obstacle_avoidance_success_straight"]
    assert res["scenes_compared"] == 6 == t["all"]["n"]   # 2 seen + 2 unseen + 2 obstacle
    for cell in t.values():
        # the oracle always arrives, so every discordant scene is one straight ahead failed
        assert cell["base_only"] == 0
        assert cell["new_only"] == round(cell["n"] * (1 - cell["base_success"]))
        assert cell["p_value"] == mcnemar_p(cell["new_only"], 0)
        lo, hi = cell["difference_ci95"]
        assert lo <= cell["difference"] <= hi
    assert t["obstacle_avoidance"]["new_only"] == 2     # straight ahead hits the obstacle


def test_two_runs_pair_scene_by_scene_and_must_drive_alike(run_dir, tmp_path):
    run = load_run(run_dir)
    # a rerun with the same seed drives the same rollouts (closed loop is deterministic)
    (tmp_path / "rerun.json").write_text((run_dir / "results.json").read_text())
    same = compare_runs(run, load_run(tmp_path / "rerun.json"), condition="straight")
    assert all(c["difference"] == 0 and c["new_only"] == c["base_only"] == 0 and
               c["p_value"] == 1.0 and c["verdict"] == "no clear difference"
               for c in same["table"].values())
    # another time limit: a rollout differs from the same seed, so the runs do not pair
    raw = json.loads((run_dir / "results.json").read_text())
    raw["settings"]["time_limit_s"] = 40.0
    (tmp_path / "other.json").write_text(json.dumps(raw))
    with pytest.raises(VenturaError, match="time_limit_s"):
        compare_runs(run, load_run(tmp_path / "other.json"))
    # other scenes (another --seed): nothing to pair
    raw["settings"]["time_limit_s"] = run["settings"]["time_limit_s"]
    for r in raw["rollout_outcomes"]:
        r["seed"] += 10_000
    (tmp_path / "seed5.json").write_text(json.dumps(raw))
    with pytest.raises(VenturaError, match="share no scenes"):
        compare_runs(run, load_run(tmp_path / "seed5.json"), condition="straight")
    with pytest.raises(VenturaError, match="no 'system' rollouts"):
        compare_runs(run, load_run(tmp_path / "seed5.json"))
    with pytest.raises(VenturaError, match="with themselves"):   # the same run, same condition
        compare_runs(run, load_run(run_dir / "results.json"), condition="straight")
    # two runs and --baseline: the base side is the baseline condition, and says so
    raw["settings"]["time_limit_s"] = run["settings"]["time_limit_s"]
    for r in raw["rollout_outcomes"]:
        r["seed"] -= 10_000
    (tmp_path / "copy.json").write_text(json.dumps(raw))
    cross = compare_runs(run, load_run(tmp_path / "copy.json"), condition="oracle",
                         baseline="straight")
    assert cross["base"].startswith("straight of ") and cross["new"].startswith("oracle of ")
    assert cross["table"]["obstacle_avoidance"]["base_success"] == 0.0
    # a malformed outcome is refused with its index, not a KeyError
    raw["rollout_outcomes"][3].pop("seed")
    (tmp_path / "noseed.json").write_text(json.dumps(raw))
    with pytest.raises(VenturaError, match="rollout 3 is not a closed-loop outcome"):
        load_run(tmp_path / "noseed.json")


def test_runs_driven_differently_compare_only_when_asked(run_dir, tmp_path):
    """The same scenes with a shorter time limit (a real second run): refused by default,
    naming the setting; with settings_may_differ the setting is what is compared, and the
    output says so. The oracle reaches no goal in 4 s, so every scene it reached at 25 s is
    one only the base succeeded on."""
    short = tmp_path / "short"
    evaluate_closed_loop(ClosedLoopConfig(episodes=2, tasks=("object_goal", "obstacle_avoidance"),
                                          conditions=("oracle",), time_limit_s=4,
                                          record="none"), out=short, progress=False)
    base, new = load_run(run_dir), load_run(short)
    with pytest.raises(VenturaError,
                       match=r"time_limit_s \(--time-limit\).*--settings-may-differ"):
        compare_runs(base, new, condition="oracle")
    res = compare_runs(base, new, condition="oracle", settings_may_differ=True)
    assert res["settings_differ"]["time_limit_s"] == [25.0, 4.0]
    assert "conditions" not in res["settings_differ"]   # what a run held, not how it drove
    reached = sum(r["success"] for r in base["rollout_outcomes"] if r["condition"] == "oracle")
    assert reached == 6 and res["table"]["all"]["base_only"] == reached
    assert res["table"]["all"]["new_only"] == 0 and res["table"]["all"]["new_success"] == 0
    proc = run_cli("eval", "compare", run_dir, short, "--condition", "oracle",
                   "--settings-may-differ", check=True)
    assert "settings that differ (base -> new): time_limit_s (--time-limit) 25 -> 4" \
        in proc.stdout
    proc = run_cli("eval", "compare", run_dir, short, "--condition", "oracle")
    assert proc.returncode == 2 and "--settings-may-differ" in proc.stderr


def test_settings_differ_compares_what_was_used_by_what_drove(run_dir, tmp_path):
    """What the compared conditions used, not what was asked: a plan rate of 2.1 Hz drives at
    2 Hz (the control ticks), as 2 Hz does, so the runs pair without a flag; 3 Hz drives at
    2.857 Hz and that is what is listed. The model settings count only where both sides ran
    the model: not for straight ahead. The bundled planner named by its folder, or left out,
    is one model; another folder is named by its absolute path."""
    from ventura_viz.system import BUNDLED_PLANNER

    run = load_run(run_dir)
    assert run["settings"]["planner"] is None   # oracle and straight ahead load no model
    raw = json.loads((run_dir / "results.json").read_text())

    def variant(name: str, as_system: bool = False, **settings) -> dict:
        r = json.loads(json.dumps(raw))
        r["settings"].update(settings)
        if as_system:   # the oracle's outcomes, filed as the system's: a run with a planner
            for o in r["rollout_outcomes"]:
                o["condition"] = "system" if o["condition"] == "oracle" else o["condition"]
        (tmp_path / name).write_text(json.dumps(r))
        return load_run(tmp_path / name)

    same_rate = variant("hz21.json", plan_hz=2.1)
    res = compare_runs(run, same_rate, condition="straight")    # no refusal: same driving
    assert res["settings_differ"] == {}
    faster = variant("hz3.json", plan_hz=3.0, plan_hz_effective=2.857)
    with pytest.raises(VenturaError, match=r"plan_hz_effective \(--plan-hz\): 2\.0"):
        compare_runs(run, faster, condition="straight")
    res = compare_runs(run, faster, condition="straight", settings_may_differ=True)
    assert res["settings_differ"] == {"plan_hz_effective": [2.0, 2.857]}
    # straight ahead runs no planner: its guidance and folder are no difference
    other = variant("other.json", planner=str(tmp_path / "mine"), guidance=3.0,
                    guidance_used=3.0)
    assert compare_runs(run, other, condition="straight")["settings_differ"] == {}
    # the system does: guidance as used (left out = the recorded 5, so 5 is no difference)
    base = variant("base.json", True, planner="bundled", guidance=None, guidance_used=5.0)
    named = variant("named.json", True, planner=str(BUNDLED_PLANNER), guidance=5.0,
                    guidance_used=5.0)
    assert compare_runs(base, named)["settings_differ"] == {}
    mine = variant("mine.json", True, planner="mine", guidance=3.0, guidance_used=3.0)
    res = compare_runs(base, mine)
    assert res["settings_differ"] == {"guidance_used": [5.0, 3.0],
                                      "planner": ["bundled", str(Path("mine").resolve())]}


def test_comparing_a_condition_a_run_lacks_says_so(run_dir):
    with pytest.raises(VenturaError, match="no 'system' rollouts in this run"):
        compare_runs(load_run(run_dir), load_run(run_dir))


def test_cli_compare(run_dir, tmp_path):
    proc = run_cli("eval", "compare", run_dir, "--condition", "oracle", "--baseline",
                   "straight", check=True)
    assert "| obstacle avoidance | 2 | 0.00 | 1.00 | +1.00 [" in proc.stdout
    assert "| 2 | 0 | 0.500 | " in proc.stdout and "p adj." in proc.stdout
    (tmp_path / "rerun.json").write_text((run_dir / "results.json").read_text())
    proc = run_cli("eval", "compare", run_dir / "results.json", tmp_path / "rerun.json",
                   "--condition", "straight", "--json", check=True)
    res = json.loads(proc.stdout)
    assert res["scenes_compared"] == 6 and res["table"]["all"]["difference"] == 0
    for bad, needle in ((tmp_path / "nowhere", "no closed-loop results"),
                        (tmp_path / "garbage.json", "not a readable results file")):
        if bad.suffix:
            bad.write_text("{not json")
        proc = run_cli("eval", "compare", bad, run_dir)
        assert proc.returncode == 2 and needle in proc.stderr and str(bad) in proc.stderr
        assert "Traceback" not in proc.stderr
    proc = run_cli("eval", "compare", run_dir)
    assert proc.returncode == 2 and "--baseline" in proc.stderr and "Traceback" not in \
        proc.stderr
