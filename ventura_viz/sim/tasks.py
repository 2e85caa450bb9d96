"""Episode tasks: each builds a scene whose cost map encodes the instruction, and a caption.

The route is planned by A* over the task's cost map, so "avoid the vest" really bends the path
where the task-agnostic route would have driven over it.
"""

from __future__ import annotations

import numpy as np

from ventura_viz.sim.objects import KINDS, SceneObject
from ventura_viz.sim.textures import TERRAINS
from ventura_viz.sim.world import (
    FLAT_KINDS,
    RES,
    Patch,
    Scene,
    free_spot,
    plan_route,
    random_object,
)
from ventura_viz.vocab import TASK_TYPES

CAPTIONS = {
    "task_agnostic": ["drive ahead and avoid obstacles", "go forward", "keep driving forward",
                      "move ahead safely", "continue straight, avoiding obstacles"],
    "object_goal": ["go to the {name}", "drive to the {name}", "head towards the {name}",
                    "navigate to the {name}", "move to the {name}"],
    "obstacle_avoidance": ["avoid the {name}", "keep away from the {name}",
                           "stay clear of the {name}", "steer around the {name}"],
    "terrain_sidewalk": ["stay on the sidewalk", "keep to the sidewalk",
                         "drive on the sidewalk"],
    "terrain_grass": ["drive over the grass", "stay on the grass", "keep to the grass"],
    "terrain_gravel": ["avoid the gravel", "keep off the gravel", "do not drive on the gravel"],
    "spatial_left": ["pass to the left of the {name}", "go around the {name} on the left",
                     "keep the {name} on your right"],
    "spatial_right": ["pass to the right of the {name}", "go around the {name} on the right",
                      "keep the {name} on your left"],
}

AVOID_KINDS = ["safety vest", "person", "traffic cone", "cardboard box", "garden hose", "ball",
               "trash can"]
GOAL_KINDS = ["traffic cone", "trash can", "bench", "cardboard box", "ball", "pole", "chair",
              "person"]
VERB_CHOICE_KINDS = [k for k in AVOID_KINDS if k in GOAL_KINDS]  # "avoid the X" and "go to it"
SPATIAL_KINDS = ["bench", "trash can", "pole", "chair", "cardboard box", "person"]


def base_scene(rng: np.random.Generator) -> Scene:
    """Grass with a sidewalk, a dirt path and a gravel or mulch patch in random places."""
    side = rng.choice([-1, 1])
    walk_y = float(side * rng.uniform(2.0, 4.0))
    patches = [
        Patch("sidewalk", -2, 20, walk_y - 0.8, walk_y + 0.8),
        Patch("dirt", float(rng.uniform(-2, 4)), 20, -side * 5.5 - 0.6, -side * 5.5 + 0.6),
    ]
    px = float(rng.uniform(8, 14))
    py = float(rng.uniform(-5, 5))
    patches.append(Patch(str(rng.choice(["gravel", "mulch"])), px - 1.5, px + 1.5,
                         py - 1.2, py + 1.2))
    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 1.2)
    light = (float(np.cos(az) * np.cos(el)), float(np.sin(az) * np.cos(el)), float(-np.sin(el)))
    return Scene(patches=patches, objects=[], light_dir=light,
                 light_intensity=float(rng.uniform(0.55, 0.95)))


def _scatter(rng: np.random.Generator, scene: Scene, n: int, keep_clear, exclude: set[str],
             x_range=(3, 18), y_range=(-6, 6)) -> None:
    for _ in range(n):
        kind, colour = random_object(rng, exclude_kinds=exclude)
        spot = free_spot(rng, scene, KINDS[kind]["radius"], x_range, y_range, keep_clear)
        if spot:
            scene.objects.append(SceneObject(kind, colour, *spot, float(rng.uniform(0, 6.28))))


def _grid_extra(scene: Scene, fn) -> np.ndarray:
    X, Y = scene.cell_centres()
    return fn(X, Y)


def _terrain_extra(scene: Scene, predicate, weight: float, margin_m: float = 0.0) -> np.ndarray:
    """`weight` on cells whose terrain matches `predicate`, grown by `margin_m` so the robot's
    footprint (not just its centre) keeps off, and smoothing cannot cut the corner."""
    import cv2

    names = scene.terrain_names()
    grid = scene.terrain_grid()
    bad = np.vectorize(lambda i: predicate(names[i]))(grid).astype(np.uint8)
    if margin_m > 0:
        k = 2 * int(round(margin_m / RES)) + 1
        bad = cv2.dilate(bad, np.ones((k, k), np.uint8))
    return np.where(bad > 0, weight, 0.0)


def _choice_objects(rng: np.random.Generator, n: int) -> list[SceneObject]:
    """`n` goal objects of different kinds spread across the view 4-8 m ahead, at least
    2.2 m apart sideways, so naming one of them decides where the route goes. Not farther:
    beyond ~8 m a ball or a cone is a pixel or two at the planner's 96 x 128, and the paths
    to two objects differ only in a thin band at the horizon (measured on 11 m scenes: no
    planner we could train on 2 CPU cores learnt to tell them apart)."""
    kinds = [str(k) for k in rng.choice(GOAL_KINDS, size=n, replace=False)]
    for _ in range(100):
        ys = np.sort(rng.uniform(-3.3, 3.3, n))
        if n < 2 or np.diff(ys).min() >= 2.2:
            break
    else:
        ys = np.linspace(-2.7, 2.7, n)
    rng.shuffle(ys)
    objs = []
    for kind, y in zip(kinds, ys):
        colour = str(rng.choice(KINDS[kind]["colours"]))
        x = float(rng.uniform(4.0, 8.0))
        objs.append(SceneObject(kind, colour, x, float(y), float(rng.uniform(0, 6.28))))
    return objs


VIEW_CONE_DEG = 32.0
"""Terrain choice scenes: how far from straight ahead the route to a sidewalk beside the robot
may head (the camera sees 40 degrees either side)."""


def _terrain_choice(rng: np.random.Generator, scene: Scene, goal_y: float, goal_index: int
                    ) -> tuple[str, tuple[float, float], np.ndarray, list]:
    """A terrain choice scene (training data): one scene in which "stay on the sidewalk"
    (even `goal_index`) and "drive over the grass" (odd) lead different ways from the same
    start image, as naming one object of several does for object goals.

    Half the scenes put the sidewalk straight ahead (grass: leave it to the side), half keep
    `base_scene`'s sidewalk 2-4 m to the side (sidewalk: join it; grass: drive on). Joining a
    sidewalk beside the robot is priced so the route stays within `VIEW_CONE_DEG` of straight
    ahead until it meets it: the evaluation's oracle (4x the cost off the sidewalk) turns
    almost square to it, which leaves the 80-degree camera's view at once, and a label that is
    a sliver at the image edge teaches the planner nothing it can see."""
    ahead = bool(rng.random() < 0.5)
    walk = scene.patches[0]
    if ahead:
        scene.patches[0] = walk = Patch("sidewalk", 1.0, 20, -0.8, 0.8)
    walk_y = (walk.y0 + walk.y1) / 2
    goal_x = float(rng.uniform(13, 16))
    goals = [(goal_x, walk_y), (goal_x, 0.0 if ahead else goal_y)]
    if goal_index % 2 == 0:
        extra = _terrain_extra(scene, lambda n: n != "sidewalk", 4.0 if ahead else 0.4)
        if not ahead:   # stay inside the camera's view until the sidewalk is reached
            extra = extra + _grid_extra(scene, lambda X, Y: np.where(
                np.abs(Y) > np.tan(np.radians(VIEW_CONE_DEG)) * X + 0.2, 3.0, 0.0))
        return "sidewalk", goals[0], extra, goals
    return "grass", goals[1], _terrain_extra(scene, lambda n: n != "grass", 6.0), goals


def straight_start(route: np.ndarray, straight_m: float = 0.8, blend_m: float = 1.6
                   ) -> np.ndarray:
    """The route with its lateral offset faded to exactly 0 before `straight_m` (smoothstep up
    to `blend_m`): the camera's heading in the first frames is then exactly 0 whichever goal a
    choice scene names. A* + smoothing alone leave a start heading of a degree or two towards
    the goal, and that was enough for a planner to read the goal off the image and ignore the
    instruction."""
    out = route.copy()
    u = np.clip((out[:, 0] - straight_m) / (blend_m - straight_m), 0.0, 1.0)
    out[:, 1] *= u * u * (3 - 2 * u)
    return out


def build_task(task_type: str, rng: np.random.Generator, goal_index: int | None = None,
               goal_choices: int = 3, attempts: int = 10) -> tuple[Scene, np.ndarray]:
    """A scene, its task dict (in `scene.task`) and the planned (M, 2) route.

    A random scene can leave no route (an object dropped on the goal, a wall of obstacles);
    then the scene is drawn again from the same, advanced, rng, up to `attempts` times, so a
    seed still gives one deterministic episode (and every goal index of a choice scene the
    same scene, since whether a draw fails does not depend on the index).

    `goal_index` (object_goal): a choice scene with `goal_choices` goal objects of
    different kinds, of which the `goal_index`-th is named; (terrain_preference) a terrain
    choice scene, see `_terrain_choice`; (spatial) one object ahead, passed on the left (even
    index) or on the right (odd); (obstacle_avoidance) one object 3-5 m ahead, avoided (even)
    or driven to (odd; the task is then an object goal). The scene depends on the rng only,
    so the same seed with each index gives the same images with different instructions and
    routes: the contrast that makes a planner read the instruction.
    """
    if task_type not in TASK_TYPES:
        raise ValueError(f"unknown task type {task_type!r}")
    last = None
    for _attempt in range(attempts):
        try:
            return _build_task_once(task_type, rng, goal_index, goal_choices)
        except ValueError as exc:  # no route in this draw
            last = exc
    raise ValueError(f"no {task_type} scene with a route in {attempts} draws ({last})")


def _build_task_once(task_type: str, rng: np.random.Generator, goal_index: int | None,
                     goal_choices: int) -> tuple[Scene, np.ndarray]:
    scene = base_scene(rng)
    goal_y = float(rng.uniform(-1.5, 1.5))
    goal = (float(rng.uniform(13, 16)), goal_y)
    extra = None
    target = None
    route = None
    if task_type == "task_agnostic":
        # Obstacles near the straight line, so the route has to swerve.
        _scatter(rng, scene, 2, [(0, 0, 1.5), (*goal, 1.0)], FLAT_KINDS, (4, 12), (-1.0, 1.0))
        _scatter(rng, scene, 3, [(0, 0, 1.5), (*goal, 1.0)], set())
        caption = str(rng.choice(CAPTIONS["task_agnostic"]))
    elif task_type == "object_goal" and goal_index is not None:
        # Leave straight ahead before turning: the route's first heading (the camera's yaw in
        # the first frames) is then the same whichever object is named.
        extra = _grid_extra(scene, lambda X, Y: np.where(
            (X > -0.5) & (X < 1.2) & (np.abs(Y) > 0.2), 50.0, 0.0))
        base_objects = list(scene.objects)
        for _attempt in range(20):
            # Every object must be reachable, checked for all of them whichever is named, so
            # the scene (and the rng) is the same for every goal index.
            scene.objects = list(base_objects)
            choices = _choice_objects(rng, max(2, goal_choices))
            scene.objects.extend(choices)
            _scatter(rng, scene, 1, [(0, 0, 1.5)] + [(o.x, o.y, 1.2) for o in choices],
                     {o.kind for o in choices} | FLAT_KINDS, (4, 14))
            goals = []
            for o in choices:
                goals.append(_stand_off(o))
            routes = []
            try:
                for g in goals:
                    routes.append(plan_route(scene, g, extra))
            except ValueError:
                continue
            break
        else:
            raise ValueError("no choice scene with every object reachable in 20 attempts")
        k = goal_index % len(choices)
        target, goal, route = choices[k], goals[k], straight_start(routes[k])
        caption = str(rng.choice(CAPTIONS["object_goal"])).format(name=target.name)
    elif task_type == "object_goal":
        kind, colour = random_object(rng, GOAL_KINDS)
        tx, ty = float(rng.uniform(7, 12)), float(rng.uniform(-3.5, 3.5))
        target = SceneObject(kind, colour, tx, ty, float(rng.uniform(0, 6.28)))
        scene.objects.append(target)
        # Distractors of other kinds, so the instruction decides where to go.
        _scatter(rng, scene, 3, [(0, 0, 1.5), (tx, ty, 1.2)], {kind} | FLAT_KINDS, (5, 14))
        goal = _stand_off(target)
        caption = str(rng.choice(CAPTIONS["object_goal"])).format(name=target.name)
    elif task_type == "obstacle_avoidance" and goal_index is not None:
        # A verb choice scene (training data): one object 3-5 m straight ahead, named with
        # "avoid the X" (even index: round it to a goal beyond) or "go to the X" (odd: stop just
        # short of it). Probed at 2.5 m from an obstacle, the planner drew its straight-ahead
        # path through it whatever the verb; here only the verb tells the paths apart, and the
        # object is near enough that they part well below the horizon.
        kind, colour = random_object(rng, VERB_CHOICE_KINDS)
        target = SceneObject(kind, colour, float(rng.uniform(3, 5)), float(rng.uniform(-0.3, 0.3)),
                             float(rng.uniform(0, 6.28)))
        avoid_extra = _add_obstacle(rng, scene, target, goal)
        reach = _stand_off(target)
        # both planned whichever is named: a scene without either route is drawn again for both
        routes = [plan_route(scene, goal, avoid_extra), plan_route(scene, reach, None)]
        if goal_index % 2 == 0:
            route = straight_start(routes[0])
            caption = str(rng.choice(CAPTIONS["obstacle_avoidance"])).format(name=target.name)
        else:
            task_type, goal, route = "object_goal", reach, straight_start(routes[1])
            caption = str(rng.choice(CAPTIONS["object_goal"])).format(name=target.name)
    elif task_type == "obstacle_avoidance":
        kind, colour = random_object(rng, AVOID_KINDS)
        t = float(rng.uniform(0.35, 0.6))
        target = SceneObject(kind, colour, goal[0] * t, goal[1] * t + float(rng.uniform(-0.2, 0.2)),
                             float(rng.uniform(0, 6.28)))
        extra = _add_obstacle(rng, scene, target, goal)
        caption = str(rng.choice(CAPTIONS["obstacle_avoidance"])).format(name=target.name)
    elif task_type == "terrain_preference" and goal_index is not None:
        variant, goal, extra, goals = _terrain_choice(rng, scene, goal_y, goal_index)
        # both goals kept clear, so the scene is the same whichever instruction is given
        _scatter(rng, scene, 2, [(0, 0, 1.5)] + [(*g, 1.0) for g in goals], FLAT_KINDS,
                 (4, 18), (-7, 7))
        route = straight_start(plan_route(scene, goal, extra))  # same first heading
        target = variant
        caption = str(rng.choice(CAPTIONS[f"terrain_{variant}"]))
    elif task_type == "terrain_preference":
        variant = str(rng.choice(["sidewalk", "grass", "gravel"]))
        if variant == "sidewalk":
            walk = scene.patches[0]
            goal = (float(rng.uniform(13, 16)), (walk.y0 + walk.y1) / 2)
            extra = _terrain_extra(scene, lambda n: n != "sidewalk", 4.0)
        elif variant == "grass":
            # Put the sidewalk straight ahead so that "grass" really changes the route.
            scene.patches[0] = Patch("sidewalk", 1.0, 20, -0.8, 0.8)
            goal = (float(rng.uniform(13, 16)), 0.0)
            extra = _terrain_extra(scene, lambda n: n != "grass", 6.0)
        else:
            gx = float(rng.uniform(6, 9))
            scene.patches.append(Patch("gravel", gx - 2.0, gx + 2.0, -1.6 + goal_y / 2,
                                       1.6 + goal_y / 2))
            extra = _terrain_extra(scene, lambda n: n == "gravel", 12.0, margin_m=0.5)
        _scatter(rng, scene, 2, [(0, 0, 1.5), (*goal, 1.0)], FLAT_KINDS, (4, 18), (-7, 7))
        target = variant
        caption = str(rng.choice(CAPTIONS[f"terrain_{variant}"]))
    elif task_type == "spatial":
        kind, colour = random_object(rng, SPATIAL_KINDS)
        tx = float(rng.uniform(5, 9))
        target = SceneObject(kind, colour, tx, float(goal_y * tx / goal[0]), 0.0)
        scene.objects.append(target)
        # A choice scene (training data) names each side in turn (`goal_index` even: left)
        # from the same rng, so both see the same scene.
        side = str(rng.choice(["left", "right"])) if goal_index is None else \
            ("left", "right")[goal_index % 2]

        def wrong_side_blocked(side: str) -> np.ndarray:
            sign = 1.0 if side == "left" else -1.0
            return _grid_extra(scene, lambda X, Y: np.where(
                (np.abs(X - target.x) < target.radius + 0.8) & (sign * (Y - target.y) < 0),
                1e3, 0.0))

        # Block the wrong side of the object so A* must pass on the named side.
        extra = wrong_side_blocked(side)
        _scatter(rng, scene, 2, [(0, 0, 1.5), (target.x, target.y, 3.0), (*goal, 1.0)],
                 FLAT_KINDS)
        if goal_index is not None:
            # Both sides are planned whichever is named, so a scene with no route on one side
            # is drawn again for both; and the same first heading for both.
            routes = {s: plan_route(scene, goal, wrong_side_blocked(s)) for s in ("left", "right")}
            route = straight_start(routes[side])
        caption = str(rng.choice(CAPTIONS[f"spatial_{side}"])).format(name=target.name)
        target_side = side
    else:
        raise ValueError(f"unknown task type {task_type!r}")
    if route is None:  # choice scenes planned theirs while checking every goal
        route = plan_route(scene, goal, extra)
    task = {"task_type": task_type, "caption": caption, "goal": list(goal)}
    if isinstance(target, SceneObject):
        task["target"] = target.name
        task["target_object"] = target.to_dict()
        task["unseen"] = target.unseen
    else:
        task["target"] = target
        task["unseen"] = bool(target and TERRAINS.get(target, {}).get("unseen", False))
    if task_type == "spatial":
        task["side"] = target_side
    task["success"] = judge_success(task, scene, route)
    scene.task = task
    return scene, route


def _stand_off(obj: SceneObject) -> tuple[float, float]:
    """Where a route to `obj` ends: on the line from the start, just outside the inflated
    obstacle (0.45 m from its edge, so within the 0.5 m that counts as reaching it)."""
    d = np.hypot(obj.x, obj.y)
    s = obj.radius + 0.45
    return (obj.x - obj.x / d * s, obj.y - obj.y / d * s)


def _add_obstacle(rng: np.random.Generator, scene: Scene, target: SceneObject,
                  goal: tuple[float, float]) -> np.ndarray:
    """Put the obstacle to avoid in the scene, with two flat distractors kept off it, the start
    and the goal; return the extra route cost that keeps a route clear of it (wider round a
    person)."""
    scene.objects.append(target)
    keep = 1.6 if target.kind == "person" else 1.1
    extra = _grid_extra(scene, lambda X, Y: np.where(
        np.hypot(X - target.x, Y - target.y) - target.radius < keep, 25.0, 0.0))
    _scatter(rng, scene, 2, [(0, 0, 1.5), (target.x, target.y, 3.0), (*goal, 1.0)], FLAT_KINDS)
    return extra


def judge_success(task: dict, scene: Scene, route: np.ndarray) -> bool:
    """Did the planned route do what the caption asks (the paper's success criteria)?"""
    tt = task["task_type"]
    end = route[-1]
    obj = task.get("target_object")
    if tt == "task_agnostic":
        return bool(np.hypot(*(end - np.asarray(task["goal"]))) < 0.5)
    if tt == "object_goal":
        return bool(np.hypot(end[0] - obj["x"], end[1] - obj["y"]) - obj["radius"] < 0.5)
    if tt == "obstacle_avoidance":
        d = np.hypot(route[:, 0] - obj["x"], route[:, 1] - obj["y"]) - obj["radius"]
        return bool(d.min() > 0.5)
    if tt == "terrain_preference":
        on = [scene.terrain_at(x, y) for x, y in route[::4]]
        if task["target"] == "gravel":
            return "gravel" not in on
        frac = np.mean([t == task["target"] for t in on[len(on) // 4:]])
        return bool(frac > 0.8)
    if tt == "spatial":
        i = int(np.argmin(np.abs(route[:, 0] - obj["x"])))
        sign = 1 if task["side"] == "left" else -1
        return bool(sign * (route[i, 1] - obj["y"]) > obj["radius"])
    return False
