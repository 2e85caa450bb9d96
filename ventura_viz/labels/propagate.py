"""Carry a mask fixed by hand on a keyframe to the frames around it.

A path mask lies on the ground, so from one frame to the next it moves by the ground plane's
homography. The keyframe's mask is sampled into points (its outline and its inside), the points
are tracked like crumbs by the recording's tracker, and a homography is fitted to the tracked
points of each frame (RANSAC); the mask is warped with it. Where too few points survive, the
odometry's plane homography stands in (with a camera model), else the last good one is held and
the frame says so. Between two keyframes both are carried towards each other and blended by
their signed distance fields, weighted by where the frame lies between them.

`plan_segments` decides which frames a new keyframe covers: the failed frames after it, until
an auto label is good again, another keyframe, or `max_span` frames; a run of failed frames
between two keyframes is interpolated.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAX_SPAN = 150          # frames one keyframe is carried at most
MIN_POINTS = 6          # tracked points for a homography fit


@dataclass(frozen=True)
class Segment:
    """Frames `first..last` (inclusive) get a propagated mask from keyframe `start` (before
    them) and, when set, keyframe `end` (after them: interpolated)."""

    start: int | None
    end: int | None
    first: int
    last: int

    @property
    def frames(self) -> range:
        return range(self.first, self.last + 1)


def plan_segments(keyframe: int, n_frames: int, *, failed: set[int], keyframes: set[int],
                  max_span: int = MAX_SPAN) -> list[Segment]:
    """The segments a (new or changed) keyframe takes part in: the run of failed frames after
    it, and the run before it when another keyframe closes that run on the other side."""
    keyframes = set(keyframes) | {keyframe}
    out = []
    # forwards: failed frames without a keyframe, up to max_span
    f = keyframe + 1
    while f < n_frames and f in failed and f not in keyframes and f - keyframe <= max_span:
        f += 1
    if f - 1 > keyframe:
        end = f if f < n_frames and f in keyframes else None
        out.append(Segment(keyframe, end, keyframe + 1, f - 1))
    elif f < n_frames and f in keyframes:
        pass  # two keyframes side by side: nothing between them
    # backwards: only a run closed by an earlier keyframe is interpolated (the frames before a
    # keyframe are that earlier keyframe's to carry)
    f = keyframe - 1
    while f >= 0 and f in failed and f not in keyframes and keyframe - f <= max_span:
        f -= 1
    if f >= 0 and f in keyframes and f + 1 <= keyframe - 1:
        out.append(Segment(f, keyframe, f + 1, keyframe - 1))
    return out


def sample_points(mask: np.ndarray, rows: int = 24) -> np.ndarray:
    """Points that pin a mask down: on rows spread evenly from its far end to its near end,
    each row's left edge, middle and right edge. Evenly in image rows means dense in distance
    far away, where points stay in view longest as the robot drives on."""
    m = mask.astype(bool)
    vs = np.nonzero(m.any(axis=1))[0]
    pts = []
    if len(vs):
        h = m.shape[0]
        for v in np.unique(np.linspace(vs[0], min(vs[-1], h - 3), rows).astype(int)):
            us = np.nonzero(m[v])[0]
            if len(us):
                pts += [(us[0], v), ((us[0] + us[-1]) / 2, v), (us[-1], v)]
    return np.asarray(pts, np.float32).reshape(-1, 2)


def _fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    if len(src) < MIN_POINTS:
        return None
    H, inl = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    if H is None or not np.isfinite(H).all() or inl is None or int(inl.sum()) < MIN_POINTS:
        return None
    if np.linalg.det(H[:2, :2]) <= 0:   # a flip is no motion of a plane seen from above
        return None
    return H


def carry(mask: np.ndarray, frames: list[np.ndarray], tracker, *, context: dict | None = None,
          odometry_h=None) -> tuple[list[np.ndarray], list[dict]]:
    """Carry `mask` (drawn on frames[0]) to each of `frames`. Returns the masks (frames[0]'s is
    the mask itself) and per frame how it was carried (`method`: tracked, odometry or held;
    `points`: tracked points used). `odometry_h(i)`, when given, is the plane homography from
    frames[0] to frames[i] from odometry, or None."""
    h, w = mask.shape
    pts = sample_points(mask)
    video = np.stack(frames)
    queries = np.c_[np.zeros(len(pts), np.float32), pts].astype(np.float32)
    tracks, vis = tracker.track(video, queries, **(context or {}))
    # A tracker that carries points it cannot see (the ground tracker moves them with the
    # ground's homography) says where: those positions pin the plane's motion down too.
    carried = getattr(tracker, "carried", None)
    if carried is not None and carried.shape == vis.shape:
        vis = carried
    # The ground tracker knows the ground's motion itself, seen points or not.
    chain = getattr(tracker, "ground_chain", None)
    if chain is not None and len(chain) != len(frames):
        chain = None
    out, how = [mask.astype(bool)], [{"method": "keyframe", "points": int(len(pts))}]
    last = np.eye(3)
    for i in range(1, len(frames)):
        ok = vis[i]
        if chain is not None:
            H, method = chain[i], "ground motion"
        else:
            H, method = _fit_homography(pts[ok], tracks[i][ok]), "tracked"
        if H is None and odometry_h is not None:
            H, method = odometry_h(i), "odometry"
        if H is None:
            H, method = last, "held"
        last = H
        warped = cv2.warpPerspective(mask.astype(np.uint8), H, (w, h), flags=cv2.INTER_NEAREST)
        out.append(warped > 0)
        how.append({"method": method, "points": int(ok.sum())})
    return out, how


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Negative inside, positive outside, in pixels."""
    m = mask.astype(np.uint8)
    if not m.any():
        return np.full(m.shape, 1e4, np.float32)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 3)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    return (outside - inside).astype(np.float32)


def blend(a: np.ndarray, b: np.ndarray, weight_b: float) -> np.ndarray:
    """A path mask between `a` (carried forwards from the earlier keyframe, weight 0) and `b`
    (carried backwards from the later one, weight 1).

    The two cover different stretches of the path: `a` reaches only as far as the earlier
    keyframe saw, `b` lacks what lies between this frame and the later keyframe. Image rows
    that only one of them covers are taken from it; rows both cover are blended through the
    masks' signed distance fields, so a correction at either keyframe fades in smoothly."""
    a, b = a.astype(bool), b.astype(bool)
    rows_a, rows_b = a.any(axis=1), b.any(axis=1)
    both = rows_a & rows_b
    out = np.zeros_like(a)
    out[rows_a & ~rows_b] = a[rows_a & ~rows_b]
    out[rows_b & ~rows_a] = b[rows_b & ~rows_a]
    if both.any():
        w = float(np.clip(weight_b, 0.0, 1.0))
        sdf = (1 - w) * signed_distance(a) + w * signed_distance(b)
        out[both] = sdf[both] < 0
    return out


def propagate_segment(seg: Segment, keyframe_masks: dict[int, np.ndarray], frame_at, tracker, *,
                      context_for=None, odometry_for=None) -> dict[int, tuple[np.ndarray, dict]]:
    """Masks for every frame of `seg`: {frame: (mask, quality)}. `frame_at(f)` gives a frame;
    `context_for(frame_ids)` the tracker's context for a clip of those frames;
    `odometry_for(frame_ids)` a function i -> plane homography from clip frame 0 to i, or None."""
    def run(key: int, frames: list[int]):
        clip = [frame_at(f) for f in frames]
        ctx = context_for(frames) if context_for is not None else None
        odo = odometry_for(frames) if odometry_for is not None else None
        return carry(keyframe_masks[key], clip, tracker, context=ctx, odometry_h=odo)

    frames = list(seg.frames)
    fwd = bwd = None
    if seg.start is not None:
        fwd = run(seg.start, [seg.start] + frames)
    if seg.end is not None:
        bwd = run(seg.end, [seg.end] + frames[::-1])
    out = {}
    for i, f in enumerate(frames):
        if fwd is not None and bwd is not None:
            a, how_a = fwd[0][i + 1], fwd[1][i + 1]
            j = len(frames) - i
            b, how_b = bwd[0][j], bwd[1][j]
            wgt = (f - seg.start) / (seg.end - seg.start)
            m = blend(a, b, wgt)
            q = {"from": [seg.start, seg.end], "weight_end": round(wgt, 3),
                 "method": f"interpolated ({how_a['method']}/{how_b['method']})",
                 "points": [how_a["points"], how_b["points"]]}
        elif fwd is not None:
            m, how = fwd[0][i + 1], fwd[1][i + 1]
            q = {"from": [seg.start], "method": how["method"], "points": how["points"]}
        else:
            j = len(frames) - i
            m, how = bwd[0][j], bwd[1][j]
            q = {"from": [seg.end], "method": how["method"], "points": how["points"]}
        out[f] = (m, q)
    return out
