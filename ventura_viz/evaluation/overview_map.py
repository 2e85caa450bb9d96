"""A picture of a closed-loop run: one top-down map per scene (terrain, objects, the oracle
route, every condition's trajectory in its colour, a cross where a rollout failed), tiled."""

from __future__ import annotations

import cv2
import numpy as np

from ventura_viz.sim.objects import COLOURS
from ventura_viz.sim.textures import TERRAINS
from ventura_viz.sim.world import X_RANGE, Y_RANGE
from ventura_viz.vocab import CONDITION_COLOURS

PX_PER_M = 16
TITLE_PX = 52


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
            if r.get("collided"):     # a cross where it hit something, a ring otherwise
                cv2.line(img, (u - 5, v - 5), (u + 5, v + 5), colour, 2)
                cv2.line(img, (u - 5, v + 5), (u + 5, v - 5), colour, 2)
            else:
                cv2.circle(img, (u, v), 5, colour, 2, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w, TITLE_PX), (25, 25, 25), -1)
    words, lines = (rows[0]["instruction"] if rows else "").split(), [""]
    for word in words:                                        # wrap, never cut
        trial = f"{lines[-1]} {word}".strip()
        if cv2.getTextSize(trial, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)[0][0] > w - 8 and lines[-1]:
            lines.append(word)
        else:
            lines[-1] = trial
    for k, line in enumerate(lines[:2]):
        cv2.putText(img, line, (4, 14 + 15 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (255, 255, 255), 1, cv2.LINE_AA)
    x = 4
    for r in rows:                    # one coloured mark per condition: ok / hit / miss
        colour = CONDITION_COLOURS.get(r["condition"], (200, 200, 200))
        word = "ok" if r["success"] else "hit" if r.get("collided") else "miss"
        cv2.rectangle(img, (x, TITLE_PX - 13), (x + 8, TITLE_PX - 5), colour, -1)
        cv2.putText(img, word, (x + 11, TITLE_PX - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.36,
                    (230, 230, 230), 1, cv2.LINE_AA)
        x += 14 + cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, 0.36, 1)[0][0] + 8
    return img


def tile(maps: list[np.ndarray], columns: int = 6, conditions=None) -> np.ndarray:
    """Maps in a grid, with a legend of the `conditions` drawn (default all) underneath."""
    if not maps:
        return np.zeros((40, 200, 3), np.uint8)
    h, w = maps[0].shape[:2]
    rows = (len(maps) + columns - 1) // columns
    cols = min(columns, len(maps))
    legend = [(c, CONDITION_COLOURS[c]) for c in (conditions or CONDITION_COLOURS)
              if c in CONDITION_COLOURS]
    legend_w = sum(46 + cv2.getTextSize(c, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0]
                   for c, _ in legend)
    out = np.full((rows * (h + 4) + 44, max(cols * (w + 4), legend_w + 12), 3), 255, np.uint8)
    for k, m in enumerate(maps):
        r, c = divmod(k, columns)
        out[r * (h + 4):r * (h + 4) + h, c * (w + 4):c * (w + 4) + w] = m
    x, y = 6, out.shape[0] - 24
    for name, colour in legend:
        cv2.line(out, (x, y - 4), (x + 18, y - 4), colour, 3)
        cv2.putText(out, name, (x + 22, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        x += 46 + cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0]
    cv2.putText(out, "thick: success; cross: hit an object; ring: stopped or ended elsewhere; "
                "white dashes: the oracle route", (6, out.shape[0] - 6),
                cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    return out
