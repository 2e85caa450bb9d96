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
    huber_m: float = 0.15            # robust scale of rails fitted on the ground, metres
    max_ground_range_m: float = 80.0  # crumbs farther than this are too foreshortened to fit


def _robust_smooth(s: np.ndarray, v: np.ndarray, huber: float, iterations: int = 3,
                   stiffness: float = 0.5) -> callable:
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
    lam = stiffness * (s.max() - s.min() + 1) ** 3 / n ** 2
    P = lam * D.T @ (D * ((h[:-1] + h[1:]) / 2)[:, None])
    for _ in range(iterations):
        z = np.linalg.solve(np.diag(w) + P, w * v)
        r = np.abs(v - z)
        # Down-weight outliers only: a threshold below the fit's own typical residual would
        # down-weight every point, and the smoother would then flatten a real curve.
        h = max(huber, 2.5 * 1.4826 * float(np.median(r)))
        w = np.where(r <= h, 1.0, h / np.maximum(r, 1e-9))
    return lambda q: np.interp(q, s, z)


def _rail(points: np.ndarray, times: np.ndarray, huber: float, stiffness: float = 0.5
          ) -> np.ndarray | None:
    """Per drop time centroid, smoothed and densified: (M, 2) near -> far."""
    uniq = np.unique(times)
    if len(uniq) < 2:
        return None
    # Median, not mean: one drifting crumb must not drag its rail.
    cents = np.array([np.median(points[times == t], axis=0) for t in uniq])
    s = uniq.astype(np.float64)
    fx = _robust_smooth(s, cents[:, 0], huber, stiffness=stiffness)
    fy = _robust_smooth(s, cents[:, 1], huber, stiffness=stiffness)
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


def unbend(rail: np.ndarray, ahead_m: float) -> np.ndarray:
    """Move a rail fitted to crumbs back onto the path the robot drives.

    A crumb dropped at the bottom of the image marks ground `ahead_m` in front of the robot
    along its heading at that moment. On a curve of radius R that ground lies outside the path
    the robot then drives, by R' - R where R' = sqrt(R^2 + ahead^2) is the radius of the
    crumbs' own curve: negligible for a robot that sees the ground at its feet, over a metre for
    a car whose camera first sees the road 7 m ahead on a 20 m ramp. Each point moves towards
    its centre of curvature by that amount."""
    if len(rail) < 5 or ahead_m <= 0:
        return rail
    d = np.gradient(rail, axis=0)
    seg = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    t = d / seg[:, None]
    ang = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rail, axis=0), axis=1))])
    # Curvature = d(heading)/d(arc), by a local linear fit over a few metres: finite
    # differences of a fitted rail are too noisy, and heavy smoothing flattens the curve.
    half = max(2.0, ahead_m)
    kappa = np.zeros(len(rail))
    for i in range(len(rail)):
        sel = np.abs(arc - arc[i]) <= half
        if sel.sum() >= 3 and np.ptp(arc[sel]) > 0.5:
            kappa[i] = np.polyfit(arc[sel], ang[sel], 1)[0]
    r_crumbs = 1.0 / np.maximum(np.abs(kappa), 1e-6)
    r_path = np.sqrt(np.maximum(r_crumbs ** 2 - ahead_m ** 2, (0.5 * r_crumbs) ** 2))
    shift = np.where(r_crumbs < 1e4, r_crumbs - r_path, 0.0)
    normal_left = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return rail + normal_left * (np.sign(kappa) * shift)[:, None]


def _fit_ground_rail(points: np.ndarray, times: np.ndarray, huber_m: float,
                     ahead_m: float = 0.0) -> np.ndarray | None:
    """A rail fitted on the ground (metres, near -> far) and moved back onto the driven path
    (`unbend`); None when too few points."""
    # Softer than in pixels: on the ground a curve's points are not foreshortened, and the
    # road's own curvature must survive the smoothing.
    rail = _rail(points, times, huber_m, stiffness=0.02)
    return None if rail is None else unbend(rail, ahead_m)


def _borrow_near_part(weak: np.ndarray, strong: np.ndarray, gap_m: float = 2.0) -> np.ndarray:
    """When one rail's crumbs start much farther away than the other's (its near crumbs were
    lost), give it the other rail's near shape, kept at the separation they have where both
    exist: the two edges of a path run side by side."""
    if weak[0, 0] - strong[0, 0] <= gap_m:
        return weak
    k = int(np.argmin(np.linalg.norm(strong - weak[0], axis=1)))
    if k == 0:
        return weak
    offset = weak[0] - strong[k]
    return np.vstack([strong[:k] + offset, weak])


def _extend_on_ground(rail: np.ndarray, near_x: float) -> np.ndarray:
    """Extend from the nearest fitted point to `near_x` along a quadratic y(x) fitted to the
    near part of the rail (a curve keeps curving; a straight image line would not)."""
    x0 = rail[0, 0]
    if x0 <= near_x + 0.05:
        return rail
    near = rail[: max(3, len(rail) // 3)]
    near = near[near[:, 0] <= x0 + max(6.0, 2 * (x0 - near_x))]
    if len(near) >= 3 and np.all(np.diff(near[:, 0]) > 0):
        deg = 2 if near[-1, 0] - near[0, 0] > 2.0 else 1
        c = np.polyfit(near[:, 0] - x0, near[:, 1], deg)
        xs = np.linspace(near_x, x0, 12)[:-1]
        ext = np.stack([xs, np.polyval(c, xs - x0)], axis=1)
    else:
        d = rail[0] - rail[min(3, len(rail) - 1)]
        n = np.linalg.norm(d)
        d = d / n if n > 1e-9 else np.array([-1.0, 0.0])
        if d[0] >= -1e-3:
            d = np.array([-1.0, 0.0])
        k = (near_x - x0) / d[0]
        ext = np.stack([rail[0] + d * t for t in np.linspace(k, 0, 12)[:-1]])
    return np.vstack([ext, rail])


def fit_path_mask(points: np.ndarray, drop_frames: np.ndarray, sides: np.ndarray,
                  size: tuple[int, int], cfg: MaskFitConfig = MaskFitConfig(),
                  ground=None, seed_ahead_m: float = 0.0) -> tuple[np.ndarray, dict, bool]:
    """Fit the ribbon for one frame.

    Args:
        points: (M, 2) pixel positions of the visible later crumbs in this frame.
        drop_frames: (M,) frame each crumb was dropped at.
        sides: (M,) rail of each crumb (LEFT / RIGHT).
        size: (width, height) of the image.
        ground: a `geometry.GroundPlane` (the camera mount and intrinsics) or None. With it the
            rails are fitted on the ground in metres and extended towards the robot along their
            curvature, so the ribbon follows the road's perspective; without it they are fitted
            in pixels and extended in straight lines.
        seed_ahead_m: how far ahead of the robot the crumbs were dropped (the ground the seed
            box sees); with `ground`, rails are moved back onto the driven path (`unbend`).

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
    drops = {name: len(np.unique(drop_frames[sides == side]))
             for name, side in (("left", LEFT), ("right", RIGHT))}
    quality["drops_left"], quality["drops_right"] = drops["left"], drops["right"]
    short = [name for name, n in drops.items() if n < cfg.min_drop_times]
    if short:
        seen = ", ".join(f"{name} rail {n}" for name, n in drops.items())
        which = " and ".join(f"the {name} rail" for name in short)
        quality["reason"] = (f"too little future on {which}: visible crumb drops {seen} "
                             f"(need {cfg.min_drop_times} per rail)")
        return mask.astype(bool), quality, False
    if ground is not None:
        near_x = min(ground.bottom_distance_m(), 1e3) * 0.7 + 0.3 * ground.mount.forward_m
        rails = []
        for side, pts in ((LEFT, left), (RIGHT, right)):
            xy, ok = ground.to_ground(pts, cfg.max_ground_range_m)
            t = drop_frames[sides == side][ok]
            rails.append(_fit_ground_rail(xy[ok], t, cfg.huber_m, seed_ahead_m)
                         if len(np.unique(t)) >= 2 else None)
        rl, rr = rails
        if rl is not None and rr is not None:
            rl, rr = _borrow_near_part(rl, rr), _borrow_near_part(rr, rl)
            projected = []
            for rail in (rl, rr):
                uv, front = ground.to_image(_extend_on_ground(rail, near_x))
                projected.append(uv[front] if front.sum() >= 2 else None)
            rl, rr = projected
    else:
        rl = _rail(left, drop_frames[sides == LEFT], cfg.huber_px)
        rr = _rail(right, drop_frames[sides == RIGHT], cfg.huber_px)
    if rl is None or rr is None:
        quality["reason"] = "a rail has too few points"
        return mask.astype(bool), quality, False
    if ground is None:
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
