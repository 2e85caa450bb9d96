"""Closed loop in the sample world: the controller and judge on their own, the oracle and the
straight-ahead baseline on real rendered scenes, rollout recordings as real MCAP files that
`info`, the label store, the app's session code and Rerun read, determinism, and the CLI with
the bundled planner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import run_cli
from ventura_viz.evaluation.closed_loop import (
    ClosedLoopConfig,
    evaluate_closed_loop,
    markdown_table,
    run_rollout,
    scene_plan,
    wilson,
    OraclePolicy,
    StraightPolicy,
)
from ventura_viz.sim.rollout import Pose, PurePursuit, TaskWorld, judge_rollout
from ventura_viz.vocab import PLAN_MASK_TOPIC, PLAN_TOPIC, ROLLOUT_OUTCOME_TOPIC


def drive(ctrl: PurePursuit, pose: Pose, seconds: float, dt: float = 0.05) -> list[Pose]:
    out = [pose]
    for _ in range(int(seconds / dt)):
        out.append(ctrl.step(out[-1], dt))
    return out


def test_pure_pursuit_follows_a_curve_within_limits_and_stops_at_its_end():
    ctrl = PurePursuit()
    # a quarter circle of 3 m radius to the left, as waypoints in the robot frame
    a = np.linspace(0.1, np.pi / 2, 12)
    wp = np.c_[3 * np.sin(a), 3 * (1 - np.cos(a)), np.zeros_like(a)]
    ctrl.set_plan(Pose(), wp)
    poses = drive(ctrl, Pose(), 12.0)
    end = poses[-1]
    assert np.hypot(end.x - 3.0, end.y - 3.0) < 0.3       # at the curve's end
    r = [abs(np.hypot(p.x, p.y - 3.0) - 3.0) for p in poses if p.x > 0.5]
    assert max(r) < 0.25                                   # never far off the arc
    speeds = np.hypot(np.diff([p.x for p in poses]), np.diff([p.y for p in poses])) / 0.05
    assert speeds.max() <= ctrl.limits.max_speed_mps + 1e-6
    assert np.abs(np.diff(speeds)).max() <= ctrl.limits.max_accel_mps2 * 0.05 + 0.02
    assert ctrl.idle
    # a plan that ends where the robot stands means stop
    ctrl.set_plan(end, np.zeros((8, 3)))
    assert ctrl.stop and drive(ctrl, end, 1.0)[-1].x == pytest.approx(end.x, abs=0.05)


def test_wilson_interval():
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    lo, hi = wilson(8, 10)
    assert lo < 0.8 < hi and hi - lo < 0.5
    assert wilson(80, 100)[1] - wilson(80, 100)[0] < hi - lo


@pytest.fixture(scope="module")
def goal_world():
    """An object-goal scene whose target is well off the straight line."""
    cfg = ClosedLoopConfig(episodes=6, tasks=("object_goal",))
    for spec in scene_plan(cfg):
        world = TaskWorld.build(spec.seed, spec.task_type)
        if abs(world.task["target_object"]["y"]) > 2.0:
            yield world
            world.close()
            return
    pytest.fail("no off-axis object goal in the first scenes")


def test_the_oracle_reaches_an_off_axis_goal_and_straight_ahead_does_not(goal_world):
    cfg = ClosedLoopConfig()
    oracle = run_rollout(goal_world, OraclePolicy(), cfg, keep_frames=False)
    straight = run_rollout(goal_world, StraightPolicy(), cfg, keep_frames=False)
    assert oracle.end == "arrived" and oracle.outcome["success"], oracle.summary()
    assert 0.9 < oracle.outcome["path_length_m"] / oracle.outcome["route_length_m"] < 1.15
    assert not straight.outcome["success"] and straight.end in ("outside", "time limit",
                                                                "collision")
    # the robot started at rest and drove within its limits
    t, xy = oracle.trajectory[:, 0], oracle.trajectory[:, 1:3]
    v = np.hypot(*np.diff(xy, axis=0).T) / np.diff(t)
    assert v[0] < 0.1 and v.max() <= 1.0 + 1e-6


def test_the_judge_fails_a_trajectory_that_ignores_the_instruction():
    world = TaskWorld.build(scene_plan(ClosedLoopConfig(episodes=1,
                                                        tasks=("obstacle_avoidance",)))[0].seed,
                            "obstacle_avoidance")
    obj = world.task["target_object"]
    through = np.stack([np.linspace(0, world.task["goal"][0], 200),
                        np.linspace(0, obj["y"], 200)], axis=1)   # straight over the object
    bad = judge_rollout(world, through, arrived=True, collided=False)
    good = judge_rollout(world, world.route, arrived=True, collided=False)
    assert not bad["success"] and bad["min_clearance_m"] < 0.5
    assert good["success"] and good["min_clearance_m"] > 0.5
    assert not judge_rollout(world, world.route, arrived=True, collided=True)["success"]
    assert not judge_rollout(world, world.route[:20], arrived=False, collided=False)["success"]
    world.close()


def _summary(rows):
    return [{k: v for k, v in r.items() if k not in ("plan_ms", "recording")} for r in rows]


def test_rollouts_are_recordings_and_seeds_are_deterministic(tmp_path):
    """The ground-truth-mask baseline through the bundled grounding policy writes plans
    (mask + waypoints) like the system does, at a fraction of the planner's cost."""
    cfg = ClosedLoopConfig(episodes=1, tasks=("obstacle_avoidance", "terrain_preference"),
                           conditions=("gt_mask", "oracle", "straight"), time_limit_s=25)
    res = evaluate_closed_loop(cfg, out=tmp_path / "a", progress=False)
    again = evaluate_closed_loop(cfg, out=None, progress=False)
    other = evaluate_closed_loop(ClosedLoopConfig(**{**cfg.__dict__, "seed": 5}), out=None,
                                 progress=False)
    assert _summary(res["rollout_outcomes"]) == _summary(again["rollout_outcomes"])
    assert [r["seed"] for r in other["rollout_outcomes"]] != [r["seed"] for r in
                                                           res["rollout_outcomes"]]
    assert res["episodes"] == 2 and res["rollouts"] == 6
    assert res["table"]["obstacle_avoidance"]["oracle"]["success"] == 1.0
    assert res["obstacle_avoidance_collision_rate_straight"] == 1.0
    for name in ("results.json", "table.md", "overview.rrd"):
        assert (tmp_path / "a" / name).stat().st_size > 100
    assert json.loads((tmp_path / "a" / "results.json").read_text())["rollouts"] == 6
    assert "| obstacle avoidance (n=1) |" in (tmp_path / "a" / "table.md").read_text()
    assert markdown_table(res) == (tmp_path / "a" / "table.md").read_text()

    rec_row = next(r for r in res["rollout_outcomes"] if r["condition"] == "gt_mask")
    path = tmp_path / "a" / rec_row["recording"]
    info = run_cli("info", path, "--json", check=True)
    got = json.loads(info.stdout)
    assert got["has_poses"] and got["has_intrinsics"] and got["frames"] >= 4
    assert got["rollout"]["condition"] == "gt_mask" and got["task"]["caption"]
    assert PLAN_MASK_TOPIC in got["topics"] and PLAN_TOPIC in got["topics"]

    from ventura_viz.io import open_recording
    from ventura_viz.store.workspace import Workspace

    rec = open_recording(path)
    assert rec.channels[PLAN_MASK_TOPIC].has(1)
    plan = json.loads(rec.text_at(PLAN_TOPIC, 1))
    assert np.asarray(plan["waypoints"]).shape == (8, 3)
    assert json.loads(rec.text_at(ROLLOUT_OUTCOME_TOPIC, 0))["success"] == rec_row["success"]
    ws = Workspace(tmp_path / "ws")
    row = ws.store.register_recording(path)
    assert row.frames == len(rec)
    ws.store.close()

    from ventura_viz.rerun_log import log_recording

    rrd = log_recording(rec, tmp_path / "r.rrd")
    assert rrd.stat().st_size > 10_000


def test_record_failures_only_keeps_only_failures(tmp_path):
    cfg = ClosedLoopConfig(episodes=1, tasks=("spatial",), conditions=("oracle", "straight"),
                           record="failures")
    res = evaluate_closed_loop(cfg, out=tmp_path, progress=False)
    files = sorted(p.name for p in (tmp_path / "rollouts").glob("*.mcap"))
    failed = [r for r in res["rollout_outcomes"] if not r["success"]]
    assert len(files) == len(failed) >= 1 and all("_fail" in f for f in files)
    assert not list(tmp_path.rglob("*.partial"))


def test_overwrite_replaces_an_earlier_run_only_once_the_new_one_is_complete(tmp_path,
                                                                             monkeypatch):
    from ventura_viz.errors import VenturaError
    from ventura_viz.evaluation import closed_loop

    cfg = ClosedLoopConfig(episodes=1, tasks=("spatial",), conditions=("oracle", "straight"))
    first = evaluate_closed_loop(cfg, out=tmp_path, progress=False)
    files = {p: p.read_bytes() for p in closed_loop.run_files(tmp_path)}
    assert len(files) == 4 + 2
    with pytest.raises(VenturaError, match="--overwrite"):
        evaluate_closed_loop(cfg, out=tmp_path, progress=False)

    def interrupted(*args, **kwargs):   # Ctrl-C as the new run writes its overview
        raise KeyboardInterrupt

    other = ClosedLoopConfig(**{**cfg.__dict__, "seed": 5})
    with monkeypatch.context() as m:
        m.setattr(closed_loop, "write_overview", interrupted)
        with pytest.raises(KeyboardInterrupt):
            evaluate_closed_loop(other, out=tmp_path, progress=False, overwrite=True)
    assert {p: p.read_bytes() for p in closed_loop.run_files(tmp_path)} == files
    second = evaluate_closed_loop(other, out=tmp_path, progress=False, overwrite=True)
    assert [r["seed"] for r in second["rollout_outcomes"]] != \
        [r["seed"] for r in first["rollout_outcomes"]]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["rollout_outcomes"] == second["rollout_outcomes"]
    assert sorted(p.name for p in (tmp_path / "rollouts").glob("*.mcap")) == \
        sorted(r["recording"].split("/")[-1] for r in second["rollout_outcomes"])
    for r in second["rollout_outcomes"]:
        assert (tmp_path / r["recording"]).exists()
    assert not list(tmp_path.glob(".next-run-*"))   # the killed run's folder is gone too


def test_models_not_used_by_the_conditions_are_not_recorded_as_evaluated(tmp_path, capsys):
    """--planner with only straight ahead: nothing loads it, so the run says so and records
    no planner (it recorded whatever folder was named, even one that does not exist); a run
    without recordings makes no rollouts folder."""
    cfg = ClosedLoopConfig(episodes=1, tasks=("spatial",), conditions=("straight",),
                           record="none")
    res = evaluate_closed_loop(cfg, planner_dir=tmp_path / "nope", out=tmp_path / "cl",
                               progress=False)
    assert res["settings"]["planner"] is None and res["settings"]["grounding"] is None
    assert (tmp_path / "cl" / "results.json").exists()
    assert not (tmp_path / "cl" / "rollouts").exists()   # no recordings: no empty folder
    err = capsys.readouterr().err
    assert "--planner is not used by the conditions" in err and "--grounding" not in err


def test_cli_closed_loop_with_the_bundled_planner(tmp_path):
    """The whole command with the bundled system, one scene, the JSON the benchmark reads."""
    proc = run_cli("eval", "closed-loop", "--episodes", "1", "--tasks", "obstacle_avoidance",
                   "--conditions", "system", "straight", "--time-limit", "20",
                   "--ensemble", "2", "--out", tmp_path / "cl", "--json", check=True)
    res = json.loads(proc.stdout)
    for key in ("obstacle_avoidance_success", "obstacle_avoidance_collision_rate",
                "obstacle_avoidance_collision_rate_straight", "episodes", "settings", "table"):
        assert key in res, key
    assert res["settings"]["guidance"] is None and res["settings"]["plan_hz"] == 2.0
    assert res["settings"]["ensemble"] == 2
    assert len(list((tmp_path / "cl" / "rollouts").glob("*_system_*.mcap"))) == 1
    bad = run_cli("eval", "closed-loop", "--conditions", "psychic", "--out", tmp_path / "x")
    assert bad.returncode == 2 and "unknown condition" in bad.stderr and "Traceback" not in \
        bad.stderr
    bad = run_cli("eval", "closed-loop", "--ensemble", "0", "--out", tmp_path / "x")
    assert bad.returncode == 2 and "--ensemble" in bad.stderr and "Traceback" not in bad.stderr
    bad = run_cli("eval", "closed-loop", "--planner", tmp_path / "nowhere", "--out",
                  tmp_path / "x")
    assert bad.returncode == 2 and "nowhere" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "x").exists()   # nothing made for a run that cannot start
