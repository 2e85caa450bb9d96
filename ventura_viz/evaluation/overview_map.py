"""A picture of a closed-loop run: one top-down map per scene (terrain, objects, the oracle
route, every condition's trajectory in its colour, a cross where a rollout failed), tiled."""

from __future__ import annotations

import cv2
import numpy as np

from ventura_viz.sim.objects import COLOURS
from ventura_viz.sim.textures import TERRAINS
from ventura_viz.sim.world import X_RANGE, Y_RANGE
from ventura_viz.vocab import CONDITION_COLOURS

PX_PER_M = 13
TITLE_PX = 30


def _to_px(xy: np.ndarray) -> np.ndarray:
    """World (x forward, y left) to map pixels: forward is up, left is left."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    u = (Y_RANGE[1] - xy[:, 1]) * PX_PER_M
    v = TITLE_PX + (X_RANGE[1] - xy[:, 0]) * PX_PER_M
    return np.stack([u, v], axis=1)


def scene_map(scene, route: np.ndarray, rows: list[dict]) -> np.ndarray:
    """RGB map of one scene with the trajectories of `rows` (closed-loop rollout summaries with
    `trajectory`, `condition`, `success`, `end`)."""
    w = int((Y_RANGE[1] - Y_RANGE[0]) * PX_PER_M)
    h = int((X_RANGE[1] - X_RANGE[0]) * PX_PER_M) + TITLE_PX
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = TERRAINS[scene.base_terrain]["base"]
    for p in scene.patches:
        a, b = _to_px([(p.x1, p.y1), (p.x0, p.y0)]).astype(int)
        cv2.rectangle(img, tuple(a), tuple(b), TERRAINS[p.terrain]["base"], -1)
    for gx in range(int(X_RANGE[0]), int(X_RANGE[1]) + 1, 5):   # a line every 5 m
        (u0, v), (u1, _) = _to_px([(gx, Y_RANGE[1]), (gx, Y_RANGE[0])]).astype(int)
        cv2.line(img, (u0, v), (u1, v), (90, 90, 90), 1)
    for o in scene.objects:
        c = tuple(int(255 * k) for k in COLOURS[o.colour])
        centre = tuple(_to_px([(o.x, o.y)])[0].astype(int))
        cv2.circle(img, centre, max(2, int(o.radius * PX_PER_M)), c, -1, cv2.LINE_AA)
        cv2.circle(img, centre, max(2, int(o.radius * PX_PER_M)), (20, 20, 20), 1, cv2.LINE_AA)
    pts = _to_px(route).astype(np.int32)
    for k in range(0, len(pts) - 1, 6):                          # the oracle route, dashed
        cv2.line(img, tuple(pts[k]), tuple(pts[min(k + 3, len(pts) - 1)]), (255, 255, 255), 1,
                 cv2.LINE_AA)
    for r in rows:
        colour = CONDITION_COLOURS.get(r["condition"], (200, 200, 200))
        tr = _to_px(r["trajectory"]).astype(np.int32)
        cv2.polylines(img, [tr], False, colour, 2 if r["success"] else 1, cv2.LINE_AA)
        if not r["success"] and len(tr):
            u, v = tr[-1]
            cv2.line(img, (u - 4, v - 4), (u + 4, v + 4), colour, 2)
            cv2.line(img, (u - 4, v + 4), (u + 4, v - 4), colour, 2)
    cv2.rectangle(img, (0, 0), (w, TITLE_PX), (25, 25, 25), -1)
    title = rows[0]["instruction"] if rows else ""
    cv2.putText(img, title[:34], (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1,
                cv2.LINE_AA)
    marks = " ".join(f"{r['condition'][:5]}:{'ok' if r['success'] else 'x'}" for r in rows)
    cv2.putText(img, marks[:48], (4, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (210, 210, 210), 1,
                cv2.LINE_AA)
    return img


def tile(maps: list[np.ndarray], columns: int = 6) -> np.ndarray:
    """Maps in a grid (with a legend row of the condition colours underneath)."""
    if not maps:
        return np.zeros((40, 200, 3), np.uint8)
    h, w = maps[0].shape[:2]
    rows = (len(maps) + columns - 1) // columns
    cols = min(columns, len(maps))
    out = np.full((rows * (h + 4) + 24, cols * (w + 4), 3), 255, np.uint8)
    for k, m in enumerate(maps):
        r, c = divmod(k, columns)
        out[r * (h + 4):r * (h + 4) + h, c * (w + 4):c * (w + 4) + w] = m
    x = 6
    for name, colour in CONDITION_COLOURS.items():
        y = out.shape[0] - 8
        cv2.line(out, (x, y - 4), (x + 18, y - 4), colour, 3)
        cv2.putText(out, name, (x + 22, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
        x += 30 + 8 * len(name)
    return out
