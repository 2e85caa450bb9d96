"""The ground-plane tracker on plain asphalt: crumbs follow the true ground motion."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "geometry"))
import ground_scene  # noqa: E402

from ventura_viz.geometry import CameraMount  # noqa: E402
from ventura_viz.tracking import make_tracker  # noqa: E402
from ventura_viz.tracking.ground import plane_homography  # noqa: E402

MOUNT = CameraMount(height_m=0.6, pitch_deg=12.0)


def truth(queries, cams, intr):
    """Where the ground under each query pixel (at its query frame) is in every frame."""
    from ventura_viz.tracking.lk import ground_reprojection

    T = len(cams)
    out = np.zeros((T, len(queries), 2))
    ok = np.zeros((T, len(queries)), bool)
    for n, (t0, x, y) in enumerate(queries):
        for t in range(int(t0), T):
            uv, valid = ground_reprojection(np.array([[x, y]], np.float32), cams[int(t0)],
                                            cams[t], intr.K)
            out[t, n], ok[t, n] = uv[0], valid[0]
    return out, ok


@pytest.fixture(scope="module")
def reversed_drive():
    """Driving forward over a plain patch, played backwards (as the labeller plays it): the
    crumbs dropped at the bottom of the image recede towards the horizon."""
    video, poses, intr = ground_scene.scene(MOUNT, n=30, speed=0.1, yaw_rate=0.01)
    return video[::-1].copy(), poses[::-1].copy(), intr




@pytest.mark.parametrize("with_odometry", [False, True])
def test_crumbs_on_textureless_ground_follow_the_homography(reversed_drive, with_odometry):
    """With the camera mount (known or self-calibrated), with and without odometry."""
    video, poses, intr = reversed_drive
    cams = ground_scene.camera_poses(poses, MOUNT)
    # Crumbs on the plain patch (grey 110, no texture at all) in the lower middle of the image.
    xs = np.linspace(130, 190, 4)
    q = np.array([[t, x, y] for t in (0, 6) for x in xs for y in (215, 228)], np.float32)
    patch = video[0, 200:235, 120:200, 0]
    assert patch.std() < 1.0, "the crumbs must start on ground without texture"
    ctx = {"intrinsics": intr, "mount": MOUNT, **({"poses": poses} if with_odometry else {})}
    tracks, vis = make_tracker("ground").track(video, q, **ctx)
    expected, valid = truth(q, cams, intr)
    for n in range(len(q)):
        t = np.arange(int(q[n, 0]), len(video))
        t = t[valid[t, n] & (expected[t, n, 1] > 90)]
        err = np.linalg.norm(tracks[t, n] - expected[t, n], axis=1)
        # within 1% of the image width after 30 frames on ground without any texture
        assert err.max() < 3.2, f"crumb {n}: {err.max():.2f} px off the true ground motion"
        assert vis[t, n].mean() > 0.9
    # LK alone has nothing to hold on to there.
    lk_tracks, lk_vis = make_tracker("lk", use_odometry=False).track(video, q)
    lk_err = [np.linalg.norm(lk_tracks[-1, n] - expected[-1, n]) for n in range(len(q))
              if lk_vis[-1, n]]
    assert len(lk_err) < len(q) or np.median(lk_err) > 2.0


def test_plane_homography_matches_reprojection(reversed_drive):
    video, poses, intr = reversed_drive
    cams = ground_scene.camera_poses(poses, MOUNT)
    pts = np.array([[100.0, 200.0], [250.0, 180.0], [160.0, 230.0]], np.float32)
    from ventura_viz.tracking.lk import ground_reprojection
    from ventura_viz.tracking.ground import apply_h

    H = plane_homography(cams[0], cams[5], intr.K)
    want, _ = ground_reprojection(pts, cams[0], cams[5], intr.K)
    assert np.abs(apply_h(H, pts) - want).max() < 1e-3


def test_occluded_crumbs_are_hidden(reversed_drive):
    video, poses, intr = reversed_drive
    video = video.copy()
    q = np.array([[0, 160, 220]], np.float32)
    tracks, _ = make_tracker("ground").track(video, q)
    # a dark walker covers where the crumb is in frames 10-13
    for t in range(10, 14):
        x, y = tracks[t, 0].astype(int)
        video[t, max(0, y - 15):y + 15, max(0, x - 15):x + 15] = 20
    tracks2, vis2 = make_tracker("ground").track(video, q)
    assert not vis2[10:14, 0].any()
    assert vis2[16:, 0].mean() > 0.8, "visible again once the walker has gone"
