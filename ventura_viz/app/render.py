"""Compose what the image canvas shows: frame, masks, crumbs, waypoints, the polygon being drawn.

Pure numpy/OpenCV so it is fast and testable without a browser.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ventura_viz.vocab import MASK_CLASSES, PLANNER_HEAT_COLOUR

MASK_COLOURS = {kind: c.colour for kind, c in MASK_CLASSES.items()}


@dataclass
class Layers:
    """What the canvas shows and how strongly (opacity 0..1)."""

    tracks: bool = True
    auto_mask: bool = True
    edited_mask: bool = True       # edited and propagated masks
    ground_truth: bool = False
    waypoints: bool = True
    plan: bool = True
    opacity: dict = field(default_factory=lambda: {"auto": 0.35, "edited": 0.45,
                                                   "propagated": 0.4, "ground_truth": 0.35,
                                                   "plan": 0.5})


def blend_mask(img: np.ndarray, mask: np.ndarray, colour, alpha: float,
               outline: bool = True, scale: int = 1) -> None:
    """Tint `mask` (at the frame's resolution) into `img` (the frame at `scale` times that),
    with its outline drawn at `scale`: the fill is cheap at 1x, the line stays crisp."""
    if mask is None or not mask.any() or alpha <= 0:
        return
    m = mask.astype(bool)
    if scale > 1:
        big = cv2.resize(m.view(np.uint8), (img.shape[1], img.shape[0]),
                         interpolation=cv2.INTER_NEAREST).view(bool)
    else:
        big = m
    x, y, w, h = cv2.boundingRect(big.view(np.uint8))
    sub, msub = img[y:y + h, x:x + w], big[y:y + h, x:x + w]
    tint = np.empty_like(sub)
    tint[:] = np.asarray(colour, np.uint8)
    np.copyto(sub, cv2.addWeighted(sub, 1 - alpha, tint, alpha, 0), where=msub[..., None])
    if outline:
        cnts, _ = cv2.findContours(m.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if scale > 1:
            cnts = [((c.astype(np.float32) + 0.5) * scale).astype(np.int32) for c in cnts]
        cv2.drawContours(img, cnts, -1, tuple(int(c) for c in colour), 1, cv2.LINE_AA)


def blend_heat(img: np.ndarray, likelihood: np.ndarray, alpha: float,
               colour=PLANNER_HEAT_COLOUR) -> None:
    """A planner likelihood map (H x W in [0, 1]) as an overlay of one colour whose strength
    follows the likelihood (one hue, so it is not mistaken for another layer)."""
    a = (np.clip(likelihood, 0, 1) * alpha)[..., None]
    img[:] = (img * (1 - a) + np.asarray(colour, np.float32) * a).astype(np.uint8)


def compose(frame: np.ndarray, layers: Layers, *, masks: dict[str, np.ndarray | None],
            crumbs: tuple[np.ndarray, np.ndarray] | None = None,
            trails: list[np.ndarray] | None = None,
            waypoints_px: list[tuple[np.ndarray, tuple]] | None = None,
            polygon: list[tuple[float, float]] | None = None, polygon_colour=(255, 255, 255),
            plan_heat: np.ndarray | None = None, plan_mask: np.ndarray | None = None,
            scale: int = 1) -> np.ndarray:
    """The canvas image (RGB uint8). `scale` upsamples small frames so lines stay crisp."""
    img = frame.copy()
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)

    op = layers.opacity
    if layers.ground_truth:
        blend_mask(img, masks.get("ground_truth"), MASK_COLOURS["ground_truth"],
                   op["ground_truth"], scale=scale)
    if layers.auto_mask:
        blend_mask(img, masks.get("auto"), MASK_COLOURS["auto"], op["auto"], scale=scale)
    if layers.edited_mask:
        if masks.get("edited") is not None:
            blend_mask(img, masks.get("edited"), MASK_COLOURS["edited"], op["edited"],
                       scale=scale)
        else:
            blend_mask(img, masks.get("propagated"), MASK_COLOURS["propagated"],
                       op.get("propagated", op["edited"]), scale=scale)
    if layers.plan and plan_heat is not None:
        heat = cv2.resize(plan_heat.astype(np.float32), (img.shape[1], img.shape[0]))
        blend_heat(img, heat, op["plan"])
    if layers.plan and plan_mask is not None:
        blend_mask(img, plan_mask, MASK_COLOURS["predicted"], 0.0, scale=scale)  # outline
    if layers.tracks and crumbs is not None:
        pos, colours = crumbs
        colours = np.asarray(colours).reshape(-1, 3)
        keys, group = np.unique(colours, axis=0, return_inverse=True)
        group = group.reshape(-1)
        tuples = [tuple(int(x) for x in k) for k in keys]
        if trails:
            lines: dict[int, list] = {}
            for tr, g in zip(trails, group):
                if len(tr) >= 2:
                    lines.setdefault(int(g), []).append(np.round(tr * scale).astype(np.int32))
            for g, ls in lines.items():   # one call per colour
                cv2.polylines(img, ls, False, tuples[g], 1, cv2.LINE_AA)
        r = max(2, scale + 1)
        centres = np.round(np.asarray(pos).reshape(-1, 2) * scale).astype(int).tolist()
        for (x, y), g in zip(centres, group.tolist()):
            cv2.circle(img, (x, y), r, tuples[g], -1, cv2.LINE_AA)
    if layers.waypoints and waypoints_px:
        for pts, colour in waypoints_px:
            if len(pts) >= 2:
                line = [np.round(pts * scale).astype(np.int32)]
                # a dark edge keeps light colours visible on a light road
                cv2.polylines(img, line, False, (20, 20, 20), max(1, scale) + 2, cv2.LINE_AA)
                cv2.polylines(img, line, False, colour, max(1, scale), cv2.LINE_AA)
                for p in pts[1:]:
                    c = (int(p[0] * scale), int(p[1] * scale))
                    cv2.circle(img, c, max(2, scale + 1) + 1, (20, 20, 20), -1, cv2.LINE_AA)
                    cv2.circle(img, c, max(2, scale + 1), colour, -1, cv2.LINE_AA)
    if polygon:
        pts = np.round(np.asarray(polygon) * scale).astype(np.int32)
        if len(pts) >= 2:
            cv2.polylines(img, [pts], len(pts) >= 3, polygon_colour, max(1, scale), cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(v) for v in p), max(3, scale + 2), polygon_colour, -1)
    return img


def polygon_to_mask(polygon: list[tuple[float, float]], width: int, height: int) -> np.ndarray:
    m = np.zeros((height, width), np.uint8)
    if len(polygon) >= 3:
        cv2.fillPoly(m, [np.round(np.asarray(polygon) * 16).astype(np.int32)], 1, shift=4)
    return m.astype(bool)


def rect_to_mask(p0, p1, width: int, height: int) -> np.ndarray:
    m = np.zeros((height, width), bool)
    x0, x1 = sorted((int(np.floor(p0[0])), int(np.ceil(p1[0]))))
    y0, y1 = sorted((int(np.floor(p0[1])), int(np.ceil(p1[1]))))
    m[max(y0, 0):max(min(y1, height), 0), max(x0, 0):max(min(x1, width), 0)] = True
    return m
