"""The instruction-following probe scores what it claims: a planner that draws its path to the
named object heads for it and reaches it every time, one that always picks the same object only
half the time, and one that draws nothing never (scenes rendered by the real sample world)."""

from __future__ import annotations

import hashlib
from types import SimpleNamespace

import cv2
import numpy as np

from ventura_viz.evaluation.probe import distance_to_plan, make_scene, probe

SCENES = 4


class DrawingPlanner:
    """Draws a robot-wide strip from the bottom centre to the foot of an object of the scene:
    the named one (`follow=True`) or always the first. Knows the scenes' geometry because it
    renders them itself, keyed by image content."""

    default_guidance = 1.0       # what a planner records (the probe reports its settings)
    resolution = (240, 320)

    def __init__(self, follow: bool, draw: bool = True):
        self.follow, self.draw, self.feet = follow, draw, {}
        for s in range(SCENES):
            sc = make_scene(s)
            key = hashlib.blake2b(sc.image.tobytes()).digest()
            self.feet[key] = {f"go to the {o.name}": p for o, p in zip(sc.objects, sc.foot_px)}

    def __call__(self, image, instruction, **_):
        feet = self.feet[hashlib.blake2b(image.tobytes()).digest()]
        u, v = feet[instruction] if self.follow else next(iter(feet.values()))
        like = np.zeros(image.shape[:2], np.float32)
        if self.draw:
            h, w = like.shape
            cv2.line(like, (w // 2, h - 1), (round(u), round(v)), 1.0, thickness=14)
        return SimpleNamespace(likelihood=like)


def test_distance_to_plan():
    like = np.zeros((10, 10), np.float32)
    assert distance_to_plan(like, (3, 3)) is None
    like[2, 7] = 0.9
    assert distance_to_plan(like, (3, 2)) == 4.0


def test_probe_scores_following_and_ignoring_planners():
    follow = probe(SimpleNamespace(planner=DrawingPlanner(follow=True)), SCENES)
    assert follow["success_rate"] == 1.0 and follow["reach_rate"] == 1.0
    assert follow["scenes_with_different_plans"] == SCENES
    fixed = probe(SimpleNamespace(planner=DrawingPlanner(follow=False)), SCENES)
    assert fixed["success_rate"] == 0.5 and fixed["reach_rate"] == 0.5
    assert fixed["scenes_with_different_plans"] == 0
    empty = probe(SimpleNamespace(planner=DrawingPlanner(follow=True, draw=False)), SCENES)
    assert empty["success_rate"] == 0.0 and empty["reach_rate"] == 0.0
