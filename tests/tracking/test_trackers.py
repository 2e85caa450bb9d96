"""Trackers on synthetic motion, occlusion, and the CoTracker3 glue (without weights)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ventura_viz.tracking import LKTracker, TrackerError, make_tracker
from ventura_viz.tracking.cotracker import (
    CoTracker3,
    queries_to_tensor,
    track_in_windows,
    video_to_tensor,
    windows,
)


def textured(seed=0, h=300, w=400):
    rng = np.random.default_rng(seed)
    big = cv2.resize(rng.uniform(0, 255, (h // 5, w // 5, 3)).astype(np.float32), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    return np.clip(big + rng.normal(0, 10, big.shape), 0, 255).astype(np.uint8)


def moving_video(T=30, v=(-1.5, -0.7)):
    big = textured()
    return np.stack([cv2.warpAffine(big, np.float32([[1, 0, v[0] * t], [0, 1, v[1] * t]]),
                                    (320, 240)) for t in range(T)])


def test_lk_follows_known_motion():
    video = moving_video()
    q = np.array([[0, 100, 100], [0, 150, 120], [5, 200, 80], [0, 60, 200]], np.float32)
    tracks, vis = LKTracker().track(video, q)
    assert tracks.shape == (30, 4, 2) and vis.shape == (30, 4)
    for n in range(4):
        t = np.arange(int(q[n, 0]), 30)
        expected = q[n, 1:] + np.outer(t - q[n, 0], [-1.5, -0.7])
        assert np.abs(tracks[t, n] - expected).max() < 0.5
        assert vis[t, n].all()
    assert not vis[:5, 2].any()  # before its query frame a point is not reported


def test_lk_occluded_points_are_invisible():
    video = moving_video(T=24).copy()
    # a flat grey board slides over the right half between frames 8 and 15
    for t in range(8, 16):
        video[t, :, 160:] = 128
    q = np.array([[0, 220, 120], [0, 240, 60], [0, 60, 120]], np.float32)
    _, vis = LKTracker().track(video, q)
    assert not vis[9:16, :2].any(), "points under the occluder must be invisible"
    assert vis[:8, :2].all() and vis[:, 2].all()


def test_lk_redetects_after_short_occlusion():
    video = moving_video(T=24).copy()
    for t in (10, 11):
        video[t, 100:140, 80:120] = 128
    q = np.array([[0, 110, 130]], np.float32)  # passes under the patch in frames 10-11
    tracks, vis = LKTracker().track(video, q)
    assert not vis[10:12, 0].any() and vis[14:, 0].all()
    expected = q[0, 1:] + 23 * np.array([-1.5, -0.7])
    assert np.abs(tracks[23, 0] - expected).max() < 1.0


def test_geometric_tracker_needs_poses():
    with pytest.raises(TrackerError, match="needs odometry"):
        make_tracker("geometric").track(np.zeros((3, 8, 8, 3), np.uint8),
                                        np.zeros((1, 3), np.float32))


def test_cotracker_tensor_conversion_and_windows():
    video = np.random.default_rng(0).integers(0, 255, (5, 6, 7, 3), dtype=np.uint8)
    t = video_to_tensor(video)
    assert tuple(t.shape) == (1, 5, 3, 6, 7) and float(t.max()) <= 255 and t.dtype.is_floating_point
    assert float(t[0, 2, 1, 3, 4]) == float(video[2, 3, 4, 1])
    assert tuple(queries_to_tensor(np.zeros((4, 3))).shape) == (1, 4, 3)
    assert windows(10, 16, 8) == [(0, 10)]
    w = windows(100, 48, 32)
    assert w[0] == (0, 48) and w[-1][1] == 100 and all(b - a == 48 for a, b in w)


def test_cotracker_windowing_chains_points_across_windows():
    """The window glue hands each point to the next window where the last one saw it. The
    model here is exact ground-truth motion (a real function, not the network), so any error
    comes from the windowing."""
    import torch

    v = np.array([2.0, 1.0], np.float32)

    def exact_motion(video_t, queries_t):
        T = video_t.shape[1]
        q = queries_t[0].numpy()
        tr = np.zeros((1, T, len(q), 2), np.float32)
        for j, (t0, x, y) in enumerate(q):
            tr[0, :, j] = np.array([x, y]) + np.outer(np.arange(T) - t0, v)
        vis = np.ones((1, T, len(q)), bool)
        return torch.from_numpy(tr), torch.from_numpy(vis)

    video = np.zeros((100, 8, 8, 3), np.uint8)
    q = np.array([[0, 10, 10], [40, 5, 5], [70, 1, 1]], np.float32)
    tracks, vis = track_in_windows(exact_motion, video, q, window=24, step=16)
    for n in range(3):
        t = np.arange(int(q[n, 0]), 100)
        np.testing.assert_allclose(tracks[t, n], q[n, 1:] + np.outer(t - q[n, 0], v), atol=1e-4)
        assert vis[t, n].all() and not vis[: int(q[n, 0]), n].any()


def test_cotracker_without_weights_says_how_to_get_them(tmp_path):
    tracker = CoTracker3(repo=tmp_path)  # an empty folder is not a clone
    with pytest.raises(TrackerError, match="CC-BY-NC-4.0") as exc:
        tracker.track(np.zeros((8, 16, 16, 3), np.uint8), np.zeros((1, 3), np.float32))
    assert "--cotracker-repo" in str(exc.value)


@pytest.mark.weights
def test_cotracker_real_weights_track_motion():
    import os

    repo = os.environ.get("COTRACKER_REPO")
    ckpt = os.environ.get("COTRACKER_CHECKPOINT")
    if not repo:
        pytest.skip("set COTRACKER_REPO (and COTRACKER_CHECKPOINT) to run with real weights")
    video = moving_video(T=24)
    q = np.array([[0, 100, 100], [0, 150, 120]], np.float32)
    tracks, vis = CoTracker3(repo=repo, checkpoint=ckpt).track(video, q)
    expected = q[:, 1:] + 23 * np.array([-1.5, -0.7])
    assert np.abs(tracks[23] - expected).max() < 2.0
