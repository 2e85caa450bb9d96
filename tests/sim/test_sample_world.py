"""The sample world: determinism, every task type, and ground-truth mask sanity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers import run_cli
from ventura_viz.io import open_recording
from ventura_viz.sim.episode import EpisodeConfig, footprint_mask, generate_episode, intrinsics_for
from ventura_viz.sim.episode import camera_frames
from ventura_viz.sim.tasks import build_task
from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC, GROUND_TRUTH_TASK_TOPIC, TASK_TYPES

SMALL = dict(width=96, height=72)


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "ep.mcap"
    generate_episode(EpisodeConfig(seed=11, task_type="obstacle_avoidance", **SMALL), out)
    return out


def test_same_seed_same_frames_and_masks(tmp_path):
    # 3 s of driving: every frame is drawn from the seed as much as in a whole episode
    cfg = EpisodeConfig(seed=4, task_type="object_goal", max_duration_s=3.0, **SMALL)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    generate_episode(cfg, a)
    generate_episode(cfg, b)
    ra, rb = open_recording(a), open_recording(b)
    assert len(ra) == len(rb)
    for i in (0, len(ra) // 2, len(ra) - 1):
        np.testing.assert_array_equal(ra.frame(i), rb.frame(i))
        np.testing.assert_array_equal(ra.channels[GROUND_TRUTH_MASK_TOPIC].get(i),
                                      rb.channels[GROUND_TRUTH_MASK_TOPIC].get(i))
    c = open_recording(generate_episode(EpisodeConfig(seed=5, task_type="object_goal",
                                                      max_duration_s=1.0, **SMALL),
                                        tmp_path / "c.mcap")["path"])
    assert not np.array_equal(ra.frame(0), c.frame(0))


@pytest.mark.parametrize("task_type", TASK_TYPES)
def test_every_task_type_plans_a_successful_route(task_type):
    for seed in range(3):
        scene, route = build_task(task_type, np.random.default_rng(seed))
        assert scene.task["task_type"] == task_type
        assert scene.task["success"], (task_type, seed, scene.task["caption"])
        assert np.linalg.norm(np.diff(route, axis=0), axis=1).sum() > 5.0


def test_scene_without_a_route_is_drawn_again_deterministically():
    """Seed 57's first object-goal draw leaves no route (the sample run of 900 episodes used to
    die there, after 885, without writing its index); the scene is drawn again instead."""
    from ventura_viz.sim.tasks import _build_task_once

    with pytest.raises(ValueError, match="blocked"):
        _build_task_once("object_goal", np.random.default_rng(57), None, 3)
    scene, route = build_task("object_goal", np.random.default_rng(57))
    again, route2 = build_task("object_goal", np.random.default_rng(57))
    assert len(route) > 10 and np.array_equal(route, route2)
    assert scene.task["caption"] == again.task["caption"]
    with pytest.raises(ValueError, match="unknown task type"):
        build_task("fly", np.random.default_rng(0))


def test_avoidance_route_differs_from_task_agnostic_default():
    """The instruction changes the plan: the vest on the straight line is given a wide berth."""
    scene, route = build_task("obstacle_avoidance", np.random.default_rng(2))
    obj = scene.task["target_object"]
    clearance = (np.hypot(route[:, 0] - obj["x"], route[:, 1] - obj["y"]) - obj["radius"]).min()
    assert clearance > 0.5
    # The object sits near the straight start-goal line, so going straight would hit it.
    goal = np.asarray(scene.task["goal"])
    along = np.dot([obj["x"], obj["y"]], goal) / np.dot(goal, goal)
    off_line = np.linalg.norm(np.array([obj["x"], obj["y"]]) - along * goal)
    assert off_line < obj["radius"] + 0.5


def test_ground_truth_channels_and_task(episode):
    rec = open_recording(episode)
    assert GROUND_TRUTH_MASK_TOPIC in rec.channels
    assert rec.channels[GROUND_TRUTH_MASK_TOPIC].count == len(rec)
    task = json.loads(rec.text_at(GROUND_TRUTH_TASK_TOPIC, 0))
    assert set(task) >= {"task_type", "caption", "target", "success"}
    scene = rec.metadata["mcap_metadata"]["scene"]
    objects = json.loads(scene["objects"])
    assert all({"kind", "colour", "x", "y", "unseen"} <= set(o) for o in objects)
    assert rec.intrinsics is not None and rec.has_poses


def test_mask_under_robot_while_moving_and_empty_at_end(episode):
    rec = open_recording(episode)
    masks = rec.channels[GROUND_TRUTH_MASK_TOPIC]
    h, w = rec.image_size[1], rec.image_size[0]
    steps = np.linalg.norm(np.diff(rec.poses[:, :3, 3], axis=0), axis=1)
    remaining = np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])
    # Moving, with enough future path to reach past the ground hidden below the image bottom.
    moving = [i for i in range(len(rec) - 1) if steps[i] > 0.02 and remaining[i] > 1.5]
    assert moving
    for i in moving[:: max(1, len(moving) // 8)]:
        m = masks.get(i)[:, :, 0] > 127
        assert m[h - 2, w // 2 - 2: w // 2 + 3].all(), f"bottom centre not path at frame {i}"
    assert not (masks.get(len(rec) - 1) > 127).any(), "mask must be empty after the final pose"


def test_object_between_camera_and_path_occludes_mask(tmp_path):
    """An obstacle standing on the future path hides the path behind it."""
    from ventura_viz.sim import episode as ep
    from ventura_viz.sim.objects import SceneObject
    from ventura_viz.sim.world import Scene

    cfg = EpisodeConfig(seed=0, task_type="task_agnostic", **SMALL)
    intr = intrinsics_for(cfg)
    R_mj, R_cv = camera_frames(0.0, np.radians(cfg.camera_pitch_deg))
    C = np.array([cfg.camera_forward_m, 0.0, cfg.camera_height_m])
    future = np.stack([np.linspace(0, 8, 161), np.zeros(161)], axis=1)
    unoccluded = footprint_mask(future, R_cv, C, intr)
    scene = Scene(patches=[], objects=[SceneObject("trash can", "blue", 3.0, 0.0)],
                  light_dir=(0.3, 0.2, -0.9), light_intensity=0.8)
    renderer = ep.SceneRenderer(scene, cfg, texture_seed=0)
    _, depth = renderer.render(C, R_mj)
    renderer.close()
    occluded = ep.occluded_by_scene(depth, ep.ground_depth(R_cv, C, intr))
    hidden = unoccluded.astype(bool) & occluded
    assert hidden.sum() > 20, "the trash can should hide part of the path behind it"
    rows = np.where(hidden.any(axis=1))[0]
    # what is hidden lies above (farther than) the bottom of the can on screen
    assert rows.max() < intr.height - 5


def test_sample_cli_writes_episodes_and_index(tmp_path):
    out = tmp_path / "eps"
    proc = run_cli("sample", "--out", out, "--episodes", "2", "--seed", "3", "--jobs", "2",
                   "--width", "64", "--height", "48", "--tasks", "object_goal", "spatial",
                   check=True)
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 2 and "spatial" in files[1].name
    index = json.loads((out / "episodes.json").read_text())
    assert [r["task_type"] for r in index] == ["object_goal", "spatial"]
    # recorded to the end of the route, which meets its task
    assert all(r["driven_to_end"] and r["route_success"] for r in index)
    info = json.loads(run_cli("info", files[0], "--json", check=True).stdout)
    assert info["width"] == 64 and info["task"]["task_type"] == "object_goal"
    assert "/ground_truth/path_mask" in info["ground_truth"]
    assert "object_goal" in proc.stdout


def test_choice_scene_same_view_different_goal(tmp_path):
    """`--goal-choices`: the same scene named object by object gives exactly the same first
    images (the route leaves straight ahead), different captions and different ground-truth
    paths, each reaching its object."""
    frames, masks, caps = [], [], []
    for k in range(3):
        scene, route = build_task("object_goal", np.random.default_rng(77), goal_index=k)
        assert scene.task["success"], scene.task
        caps.append(scene.task["caption"])
        out = tmp_path / f"g{k}.mcap"
        info = generate_episode(EpisodeConfig(seed=77, task_type="object_goal", goal_index=k,
                                              max_duration_s=0.3, **SMALL), out)
        assert info["frames"] == 4
        rec = open_recording(out)
        frames.append(np.stack([rec.frame(i) for i in range(4)]))
        masks.append(rec.channels[GROUND_TRUTH_MASK_TOPIC].get(0)[:, :, 0] > 127)
    assert len(set(caps)) == 3
    for f in frames[1:]:  # not one pixel may give the goal away
        np.testing.assert_array_equal(f, frames[0])
    ious = [np.logical_and(masks[0], m).sum() / np.logical_or(masks[0], m).sum()
            for m in masks[1:]]
    assert max(ious) < 0.9, ious


def test_terrain_choice_scene_same_view_different_path_in_view(tmp_path):
    """Terrain choice scenes (`--goal-choices` on terrain_preference): "stay on the sidewalk"
    and "drive over the grass" in the same scene give the same first images and different
    paths, and a path to a sidewalk beside the robot stays in the camera's view (within
    40 degrees of straight ahead) instead of turning square to it."""
    from ventura_viz.sim.tasks import VIEW_CONE_DEG

    side_scenes = 0
    for seed in range(12):
        (a, ra), (b, rb) = (build_task("terrain_preference", np.random.default_rng(seed),
                                       goal_index=k) for k in (0, 1))
        assert a.task["target"] == "sidewalk" and b.task["target"] == "grass"
        assert [o.to_dict() for o in a.objects] == [o.to_dict() for o in b.objects]
        assert [p.to_dict() for p in a.patches] == [p.to_dict() for p in b.patches]
        assert b.task["success"]
        walk = a.patches[0]
        if walk.y0 > 0.5 or walk.y1 < -0.5:   # the sidewalk beside the robot
            side_scenes += 1
            near = ra[(np.hypot(ra[:, 0], ra[:, 1]) > 1.0) & (ra[:, 0] < 6.0)]
            bearing = np.degrees(np.abs(np.arctan2(near[:, 1], near[:, 0])))
            assert bearing.max() < VIEW_CONE_DEG + 3 < 40, (seed, bearing.max())
            assert np.abs(rb[:, 1]).max() < np.abs(ra[:, 1]).max() - 1.0
    assert side_scenes >= 3
    masks, iou = first_frames_of_both_instructions(tmp_path, "terrain_preference", seed=5)
    assert min(m.mean() for m in masks) > 0.05   # the path is in view, not a sliver
    assert iou < 0.6, iou


def first_frames_of_both_instructions(tmp_path, task_type: str, seed: int):
    """Render a choice scene's first frames under goal index 0 and 1: check the images are
    identical; return both ground-truth masks and their IoU."""
    frames, masks = [], []
    for k in (0, 1):
        out = tmp_path / f"{task_type}_{k}.mcap"
        generate_episode(EpisodeConfig(seed=seed, task_type=task_type, goal_index=k,
                                       max_duration_s=0.2, **SMALL), out)
        rec = open_recording(out)
        frames.append(rec.frame(0))
        masks.append(rec.channels[GROUND_TRUTH_MASK_TOPIC].get(0)[:, :, 0] > 127)
    np.testing.assert_array_equal(frames[0], frames[1])
    return masks, np.logical_and(*masks).sum() / np.logical_or(*masks).sum()


def test_spatial_choice_scene_same_view_passes_on_each_side(tmp_path):
    """Spatial choice scenes: "pass on the left" and "on the right" of the object ahead in
    the same scene give the same scene and first images, and routes that pass the object on
    the named side (judged by the task's own criterion); evaluation scenes are unchanged."""
    for seed in range(10):
        (a, ra), (b, rb) = (build_task("spatial", np.random.default_rng(seed), goal_index=k)
                            for k in (0, 1))
        assert (a.task["side"], b.task["side"]) == ("left", "right")
        assert [o.to_dict() for o in a.objects] == [o.to_dict() for o in b.objects]
        assert a.task["success"] and b.task["success"], seed
        obj = a.task["target_object"]
        beside = lambda r: r[np.argmin(np.abs(r[:, 0] - obj["x"])), 1] - obj["y"]  # noqa: E731
        assert beside(ra) > 0 > beside(rb), seed
        np.testing.assert_array_equal(ra[ra[:, 0] < 0.8, 1], 0.0)   # the same first heading
        np.testing.assert_array_equal(rb[rb[:, 0] < 0.8, 1], 0.0)
    # an evaluation scene (no goal index) draws its side as before: seeds give both sides
    sides = {build_task("spatial", np.random.default_rng(s))[0].task["side"] for s in range(8)}
    assert sides == {"left", "right"}
    _, iou = first_frames_of_both_instructions(tmp_path, "spatial", seed=3)
    assert iou < 0.8, iou


def test_verb_choice_scene_avoids_or_reaches_the_same_object(tmp_path):
    """Obstacle-avoidance choice scenes: "avoid the X" and "go to the X" in one scene give the
    same scene and first images; the first route keeps clear of the object and the second
    ends at it, each by its task's own criterion; evaluation scenes still draw any obstacle."""
    for seed in range(10):
        (a, ra), (b, rb) = (build_task("obstacle_avoidance", np.random.default_rng(seed),
                                       goal_index=k) for k in (0, 1))
        assert [o.to_dict() for o in a.objects] == [o.to_dict() for o in b.objects]
        assert (a.task["task_type"], b.task["task_type"]) == ("obstacle_avoidance", "object_goal")
        assert a.task["target"] == b.task["target"] and b.task["target"] in b.task["caption"]
        assert a.task["success"] and b.task["success"], seed
        obj = a.task["target_object"]
        assert 3.0 <= obj["x"] <= 5.0 and abs(obj["y"]) <= 0.3
        gap = lambda r: np.hypot(r[:, 0] - obj["x"], r[:, 1] - obj["y"]) - obj["radius"]  # noqa
        assert gap(ra).min() > 0.5 and gap(rb)[-1] < 0.5, seed
        np.testing.assert_array_equal(ra[ra[:, 0] < 0.8, 1], 0.0)   # the same first heading
        np.testing.assert_array_equal(rb[rb[:, 0] < 0.8, 1], 0.0)
    # evaluation scenes (no goal index) keep their far obstacles
    far = [build_task("obstacle_avoidance", np.random.default_rng(s))[0].task["target_object"]
           for s in range(8)]
    assert max(o["x"] for o in far) > 5.0
    _, iou = first_frames_of_both_instructions(tmp_path, "obstacle_avoidance", seed=2)
    assert iou < 0.8, iou


def test_choice_objects_are_near_enough_to_tell_apart():
    """Choice-scene goal objects stand 4-8 m ahead, at least 2.2 m apart sideways (farther
    ones are a pixel or two at the planner's resolution)."""
    from ventura_viz.sim.tasks import _choice_objects

    for seed in range(40):
        for n in (2, 3):
            objs = _choice_objects(np.random.default_rng(seed), n)
            assert len({o.kind for o in objs}) == n
            assert all(4.0 <= o.x <= 8.0 for o in objs)
            ys = np.sort([o.y for o in objs])
            assert np.diff(ys).min() >= 2.2 - 1e-9 and np.abs(ys).max() <= 3.3


def test_sample_cli_goal_choices(tmp_path):
    run_cli("sample", "--out", tmp_path / "eps", "--episodes", "4", "--tasks", "object_goal",
            "terrain_preference", "spatial", "obstacle_avoidance", "--goal-choices", "3",
            "--max-duration", "0.2",
            "--width", "64", "--height", "48", "--jobs", "1", check=True)
    names = sorted(p.name for p in (tmp_path / "eps").glob("*.mcap"))
    assert names == [f"episode_000_object_goal_g{k}.mcap" for k in range(3)] + \
        [f"episode_001_terrain_preference_g{k}.mcap" for k in range(2)] + \
        [f"episode_002_spatial_g{k}.mcap" for k in range(2)] + \
        [f"episode_003_obstacle_avoidance_g{k}.mcap" for k in range(2)]
    bad = run_cli("sample", "--out", tmp_path / "x", "--goal-choices", "1")
    assert bad.returncode == 2 and "--goal-choices must be 0 (off) or 2 to 5" in bad.stderr
    # 0 is off, as the help says
    run_cli("sample", "--out", tmp_path / "off", "--episodes", "1", "--goal-choices", "0",
            "--max-duration", "0.2", "--width", "32", "--height", "24", "--jobs", "1",
            check=True)
    assert [p.name for p in (tmp_path / "off").glob("*.mcap")] == \
        ["episode_000_task_agnostic.mcap"]
    # an earlier run is refused, then replaced whole with --overwrite: no stale episodes
    again = ["sample", "--out", tmp_path / "eps", "--episodes", "1", "--max-duration", "0.2",
             "--width", "32", "--height", "24", "--jobs", "1"]
    before = (tmp_path / "eps" / "episodes.json").read_bytes()
    bad = run_cli(*again)
    assert bad.returncode == 2 and "--overwrite" in bad.stderr
    assert (tmp_path / "eps" / "episodes.json").read_bytes() == before
    run_cli(*again, "--overwrite", check=True)
    index = json.loads((tmp_path / "eps" / "episodes.json").read_text())
    assert sorted(p.name for p in (tmp_path / "eps").glob("*.mcap")) == \
        [Path(r["path"]).name for r in index] == ["episode_000_task_agnostic.mcap"]
    # cut at --max-duration: the index says so rather than only that the route succeeds
    assert [r["driven_to_end"] for r in index] == [False] and index[0]["route_success"]
