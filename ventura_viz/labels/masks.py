"""Path masks from breadcrumbs: a two-rail ribbon, not a convex hull.

For the frame being labelled: the visible crumbs dropped later; per drop time the centroids of
the left and right rail crumbs; each rail smoothed over drop time with a robust smoothing spline
(outliers down-weighted); both rails densified and extended to the image bottom; the ribbon
between them filled, opened, and reduced to its largest connected component.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ventura_viz.labels.breadcrumbs import LEFT, RIGHT


@dataclass(frozen=True)
class MaskFitConfig:
    """Quality gate and cleaning. Defaults follow the reference pipeline (method notes)."""

    min_drop_times: int = 3          # fewer rail points than this: too little future
    min_inside_fraction: float = 0.7
    min_solidity: float = 0.4
    opening_frac: float = 0.015      # opening kernel as a fraction of the image diagonal
    huber_px: float = 4.0
    inside_tolerance_frac: float = 0.02  # crumbs this close (x image width) count as inside


def _robust_smooth(s: np.ndarray, v: np.ndarray, huber: float, iterations: int = 3
                   ) -> callable:
    """A smooth function v(s) fitted with Huber reweighting; low-order when points are few.

    The smoother is the discrete form of a cubic smoothing spline (Whittaker: weighted least
    squares plus lam * the integral of the squared second derivative, by divided differences on
    the uneven drop times), solved directly: a few dozen points per rail, so a dense solve is
    ~30x cheaper than building a scipy spline for every frame and every reweighting pass."""
    w = np.ones_like(v)
    if len(s) < 6:
        for _ in range(iterations):
            f = np.poly1d(np.polyfit(s, v, min(2, len(s) - 1), w=np.sqrt(w)))
            r = np.abs(v - f(s))
            w = np.where(r <= huber, 1.0, huber / np.maximum(r, 1e-9))
        return f
    n = len(s)
    h = np.diff(s)
    i = np.arange(n - 2)
    D = np.zeros((n - 2, n))
    D[i, i] = 2 / (h[:-1] * (h[:-1] + h[1:]))
    D[i, i + 1] = -2 / (h[:-1] * h[1:])
    D[i, i + 2] = 2 / (h[1:] * (h[:-1] + h[1:]))
    lam = 0.5 * (s.max() - s.min() + 1) ** 3 / n ** 2
    P = lam * D.T @ (D * ((h[:-1] + h[1:]) / 2)[:, None])
    for _ in range(iterations):
        z = np.linalg.solve(np.diag(w) + P, w * v)
        r = np.abs(v - z)
        w = np.where(r <= huber, 1.0, huber / np.maximum(r, 1e-9))
    return lambda q: np.interp(q, s, z)


def _rail(points: np.ndarray, times: np.ndarray, huber: float) -> np.ndarray | None:
    """Per drop time centroid, smoothed and densified: (M, 2) near -> far."""
    uniq = np.unique(times)
    if len(uniq) < 2:
        return None
    # Median, not mean: one drifting crumb must not drag its rail.
    cents = np.array([np.median(points[times == t], axis=0) for t in uniq])
    s = uniq.astype(np.float64)
    fx = _robust_smooth(s, cents[:, 0], huber)
    fy = _robust_smooth(s, cents[:, 1], huber)
    dense = np.linspace(s[0], s[-1], max(4 * len(s), 8))
    return np.stack([fx(dense), fy(dense)], axis=1)


def _extend_to_bottom(rail: np.ndarray, height: int) -> np.ndarray:
    p0, p1 = rail[0], rail[min(3, len(rail) - 1)]
    d = p0 - p1
    if d[1] <= 1e-3:  # not heading down the image: extend straight down
        d = np.array([0.0, 1.0])
    k = (height + 2 - p0[1]) / d[1]
    if k <= 0:
        return rail
    return np.vstack([p0 + d * k, rail])


def fit_path_mask(points: np.ndarray, drop_frames: np.ndarray, sides: np.ndarray,
                  size: tuple[int, int], cfg: MaskFitConfig = MaskFitConfig()
                  ) -> tuple[np.ndarray, dict, bool]:
    """Fit the ribbon for one frame.

    Args:
        points: (M, 2) pixel positions of the visible later crumbs in this frame.
        drop_frames: (M,) frame each crumb was dropped at.
        sides: (M,) rail of each crumb (LEFT / RIGHT).
        size: (width, height) of the image.

    Returns:
        mask (H, W) bool, quality {visible_crumbs, drop_times, inside_fraction, solidity,
        reason}, and success (the quality gate passed).
    """
    width, height = size
    mask = np.zeros((height, width), np.uint8)
    quality = {"visible_crumbs": int(len(points)),
               "drop_times": int(len(np.unique(drop_frames))) if len(points) else 0,
               "inside_fraction": 0.0, "solidity": 0.0, "reason": ""}
    left, right = points[sides == LEFT], points[sides == RIGHT]
    if min(len(np.unique(drop_frames[sides == LEFT])), len(np.unique(drop_frames[sides == RIGHT]))
           ) < cfg.min_drop_times:
        quality["reason"] = "too little future: fewer visible crumb drops than needed"
        return mask.astype(bool), quality, False
    rl = _rail(left, drop_frames[sides == LEFT], cfg.huber_px)
    rr = _rail(right, drop_frames[sides == RIGHT], cfg.huber_px)
    if rl is None or rr is None:
        quality["reason"] = "a rail has too few points"
        return mask.astype(bool), quality, False
    rl = _extend_to_bottom(rl, height)
    rr = _extend_to_bottom(rr, height)
    poly = np.vstack([rl, rr[::-1]])
    cv2.fillPoly(mask, [np.round(np.clip(poly, -1e5, 1e5) * 16).astype(np.int32)], 1,
                 lineType=cv2.LINE_8, shift=4)
    ribbon = mask.copy()
    k = max(3, int(cfg.opening_frac * np.hypot(width, height)) | 1)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (k, k)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n > 2:
        biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        mask = (labels == biggest).astype(np.uint8)
    area = int(mask.sum())
    if area == 0:
        quality["reason"] = "empty ribbon"
        return mask.astype(bool), quality, False
    tol = max(3, int(round(cfg.inside_tolerance_frac * width)))
    # Inside the ribbon the crumbs define (before the opening trims its thin far end: a crumb
    # there is not an outlier, the ribbon is just narrower than the cleaning kernel).
    grown = cv2.dilate(ribbon, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tol + 1,) * 2))
    xi = np.clip(np.round(points[:, 0]).astype(int), 0, width - 1)
    yi = np.clip(np.round(points[:, 1]).astype(int), 0, height - 1)
    inside = float(grown[yi, xi].mean())
    hull = cv2.convexHull(points.astype(np.float32))
    hull_area = max(float(cv2.contourArea(hull)), 1.0)
    # Solidity as in the reference gate: mask area against the crumbs' convex hull, capped at 1
    # (the ribbon reaches the image bottom, below the lowest crumbs).
    solidity = min(1.0, area / hull_area)
    quality.update(inside_fraction=round(inside, 4), solidity=round(solidity, 4))
    ok = inside >= cfg.min_inside_fraction and solidity >= cfg.min_solidity
    if not ok:
        quality["reason"] = "quality gate failed"
    return mask.astype(bool), quality, ok
