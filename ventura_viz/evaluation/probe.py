"""Does the planner follow the instruction? Held-out sample-world scenes with a goal object and
a distractor of another kind, both in view: the plan for "go to the X" should head for X.

For each scene both objects are named in turn; a plan heads for an object when the likelihood
mass in the far part of the plan (its upper rows) lies closer, in image x, to that object than
to the other one, and it reaches the object when the plan ends at it (see `probe`). Used by a
test and reported by `benchmarks/instruction_following.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ventura_viz.sim.episode import EpisodeConfig, SceneRenderer, camera_frames, intrinsics_for
from ventura_viz.sim.objects import SceneObject
from ventura_viz.sim.tasks import base_scene
from ventura_viz.sim.world import random_object

GOAL_KINDS = ["traffic cone", "trash can", "cardboard box", "ball", "pole", "person", "bench"]


@dataclass
class ProbeScene:
    image: np.ndarray
    objects: list[SceneObject]
    pixel_x: list[float]
    foot_px: list[tuple[float, float]]  # (u, v) of each object's centre on the ground


def make_scene(seed: int, width: int = 320, height: int = 240) -> ProbeScene:
    """Two objects of different kinds, one left and one right of the way ahead, 5-8 m out."""
    rng = np.random.default_rng(10_000_000 + seed)  # far from every training seed
    scene = base_scene(rng)
    k1, c1 = random_object(rng, GOAL_KINDS)
    k2, c2 = random_object(rng, [k for k in GOAL_KINDS if k != k1])
    d1, d2 = rng.uniform(5, 8, 2)
    side = rng.choice([-1, 1])
    a = SceneObject(k1, c1, float(d1), float(side * rng.uniform(1.5, 2.5)))
    b = SceneObject(k2, c2, float(d2), float(-side * rng.uniform(1.5, 2.5)))
    scene.objects = [a, b]
    cfg = EpisodeConfig(seed=seed, task_type="object_goal", width=width, height=height)
    intr = intrinsics_for(cfg)
    R_mj, R_cv = camera_frames(0.0, np.radians(cfg.camera_pitch_deg))
    C = np.array([cfg.camera_forward_m, 0.0, cfg.camera_height_m])
    renderer = SceneRenderer(scene, cfg, texture_seed=seed)
    try:
        rgb, _ = renderer.render(C, R_mj)
    finally:
        renderer.close()

    def project(p):
        pc = (np.asarray(p, float) - C) @ R_cv
        return float(intr.fx * pc[0] / pc[2] + intr.cx), float(intr.fy * pc[1] / pc[2] + intr.cy)

    xs = [project([o.x, o.y, o.height / 2])[0] for o in (a, b)]
    feet = [project([o.x, o.y, 0.0]) for o in (a, b)]
    return ProbeScene(rgb, [a, b], xs, feet)


def distance_to_plan(likelihood: np.ndarray, point: tuple[float, float]) -> float | None:
    """Pixels from `point` (u, v) to the nearest pixel of the binary plan (likelihood > 0.5)."""
    vv, uu = np.nonzero(likelihood > 0.5)
    if not len(uu):
        return None
    return float(np.sqrt((uu - point[0]) ** 2 + (vv - point[1]) ** 2).min())


def heading_x(likelihood: np.ndarray, far_fraction: float = 0.5) -> float | None:
    """Likelihood-weighted x of the plan's far part (the upper rows where it has mass)."""
    rows = np.nonzero(likelihood.max(axis=1) > 0.5)[0]
    if not len(rows):
        return None
    top = rows.min()
    cut = int(top + far_fraction * (rows.max() - top + 1))
    part = likelihood[top:cut + 1]
    w = np.clip(part - 0.3, 0, None)
    if w.sum() <= 0:
        return None
    return float((w.sum(axis=0) * np.arange(likelihood.shape[1])).sum() / w.sum())


REACH_FRACTION = 0.05  # of the image width: how close the plan must come to the object's foot

# Scene seeds. The selection range was used to choose the bundled planner's guidance, its
# training rounds and the test thresholds; figures are reported on the report range, which
# nothing was chosen on.
SELECTION_SEED = 0        # seeds 0-79
REPORT_SEED = 10_000      # seeds 10000 and up


def probe(system, scenes: int = 8, *, num_steps: int = 4, guidance: float | None = None,
          seed: int = SELECTION_SEED, empty_prompt: bool = False) -> dict:
    """Per named object: did the plan head for it, and does it reach it? Returns counts, rates,
    the settings it ran with and the per-instruction detail. `guidance` None is the planner's
    recorded default (what the app runs).

    A plan *reaches* the named object when its binary mask comes within 5% of the image width
    (16 px at 320) of the point under the object's centre, and not that close to the other one.
    Measured on the bundled planner: plans that reach come within 0-10 px, the rest stay 50-95
    px away, so the figure does not hinge on the tolerance.

    `empty_prompt=True` is the baseline: one plan per scene with the empty instruction, scored
    against each object in turn (it cannot depend on the named object, so it sits at chance
    unless the scenes are biased)."""
    guidance = system.planner.default_guidance if guidance is None else float(guidance)
    hits, reached, differs, detail = 0, 0, 0, []
    total = 0
    for s in range(seed, seed + scenes):
        sc = make_scene(s)
        plans = []
        for o in sc.objects:
            if empty_prompt and plans:
                plans.append(plans[0])
                continue
            out = system.planner(sc.image, "" if empty_prompt else f"go to the {o.name}",
                                 num_steps=num_steps, guidance=guidance,
                                 generator=torch.Generator().manual_seed(s))
            plans.append(out.likelihood)
        for k, (o, like) in enumerate(zip(sc.objects, plans)):
            hx = heading_x(like)
            total += 1
            ok = hx is not None and abs(hx - sc.pixel_x[k]) < abs(hx - sc.pixel_x[1 - k])
            hits += int(ok)
            tol = REACH_FRACTION * like.shape[1]
            d_named = distance_to_plan(like, sc.foot_px[k])
            d_other = distance_to_plan(like, sc.foot_px[1 - k])
            reaches = d_named is not None and d_named <= tol < d_other
            reached += int(reaches)
            detail.append({"scene": s, "object": o.name,
                           "instruction": "" if empty_prompt else f"go to the {o.name}",
                           "heading_x": hx,
                           "object_x": sc.pixel_x[k], "other_x": sc.pixel_x[1 - k], "ok": ok,
                           "distance_px": d_named, "other_distance_px": d_other,
                           "reaches": reaches})
        m0, m1 = plans[0] > 0.5, plans[1] > 0.5
        union = np.logical_or(m0, m1).sum()
        iou = np.logical_and(m0, m1).sum() / union if union else 1.0
        differs += int(iou < 0.9)
    return {"instructions": total, "heads_for_named_object": hits,
            "success_rate": hits / max(total, 1), "reaches_named_object": reached,
            "reach_rate": reached / max(total, 1), "scenes_with_different_plans": differs,
            "scenes": scenes, "guidance": guidance,
            "settings": {"guidance": guidance, "num_steps": num_steps,
                         "resolution": list(system.planner.resolution),
                         "seeds": [seed, seed + scenes - 1], "empty_prompt": empty_prompt},
            "detail": detail}
