"""Masks carried from a fixed keyframe: which frames a keyframe covers, the ground motion that
carries a mask, and the blend between two keyframes; checked against exact ground truth (a
synthetic drive over a plane) and the sample world's ground-truth masks."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "geometry"))
import ground_scene  # noqa: E402

from ventura_viz.geometry import CameraMount  # noqa: E402
from ventura_viz.labels.propagate import (  # noqa: E402
    Segment,
    blend,
    carry,
    plan_segments,
    propagate_segment,
    sample_points,
)
from ventura_viz.metrics import mask_iou  # noqa: E402
from ventura_viz.tracking import make_tracker  # noqa: E402
from ventura_viz.tracking.ground import plane_homography  # noqa: E402

MOUNT = CameraMount(height_m=0.6, pitch_deg=12.0)


def test_a_keyframe_covers_the_failed_frames_after_it():
    failed = set(range(10, 30))
    # the first failed frame fixed: carried to the rest of the run
    assert plan_segments(10, 40, failed=failed, keyframes={10}) == [Segment(10, None, 11, 29)]
    # a second fix inside the run: interpolated between the two, and carried on after it
    segs = plan_segments(20, 40, failed=failed, keyframes={10, 20})
    assert Segment(20, None, 21, 29) in segs and Segment(10, 20, 11, 19) in segs
    # a fix before the run's end keyframe: interpolated up to it
    assert plan_segments(10, 40, failed=failed, keyframes={10, 25})[0] == Segment(10, 25, 11, 24)
    # the frames before a keyframe that no earlier keyframe closes are not touched
    assert plan_segments(29, 40, failed=failed, keyframes={29}) == []
    # an auto label that is good again ends the run; max_span caps it
    assert plan_segments(10, 40, failed=failed - {15}, keyframes={10}) == \
        [Segment(10, None, 11, 14)]
    assert plan_segments(10, 40, failed=failed, keyframes={10}, max_span=5) == \
        [Segment(10, None, 11, 15)]


def test_blend_keeps_what_only_one_side_covers_and_fades_between():
    a = np.zeros((60, 80), bool)
    b = np.zeros((60, 80), bool)
    a[20:60, 10:30] = True           # the earlier keyframe's carried mask: near rows
    b[5:40, 20:40] = True            # the later one's: far rows, shifted
    mid = blend(a, b, 0.5)
    assert mid[5:20].sum() == b[5:20].sum()       # rows only b covers come from b
    assert mid[40:60].sum() == a[40:60].sum()     # rows only a covers come from a
    row = mid[30]                                   # both: in between
    assert np.nonzero(row)[0].min() in range(12, 19) and np.nonzero(row)[0].max() in range(32, 38)
    assert (blend(a, b, 0.0)[20:40] == a[20:40]).all()
    assert (blend(a, b, 1.0)[20:40] == b[20:40]).all()


def test_sample_points_spread_from_far_to_near():
    m = np.zeros((120, 160), bool)
    m[40:120, 50:110] = True
    pts = sample_points(m)
    assert len(pts) >= 30
    assert pts[:, 1].min() <= 41 and pts[:, 1].max() >= 110
    assert m[pts[:, 1].astype(int), pts[:, 0].astype(int)].all()


@pytest.mark.parametrize("tracker", ["ground", "lk"])
def test_a_ground_mask_is_carried_with_the_ground(tracker):
    """On an exact synthetic drive (a slow curve) the carried mask matches where the marked
    ground really went: the true plane homography applied to the keyframe's mask."""
    video, poses, intr = ground_scene.scene(MOUNT, n=16, speed=0.08, yaw_rate=0.02, plain=None)
    cams = ground_scene.camera_poses(poses, MOUNT)
    mask = np.zeros(video.shape[1:3], np.uint8)
    cv2.fillPoly(mask, [np.array([[145, 85], [175, 85], [230, 200], [90, 200]])], 1)
    trk = make_tracker(tracker)
    ctx = ({"poses": poses, "intrinsics": intr, "mount": MOUNT, "frame_ids": list(range(16))}
           if trk.needs_geometry else {})
    out, how = carry(mask.astype(bool), list(video), trk, context=ctx)
    ious = []
    for i in range(1, 16):
        H = plane_homography(cams[0], cams[i], intr.K)
        true = cv2.warpPerspective(mask, H, mask.shape[::-1], flags=cv2.INTER_NEAREST) > 0
        if true.sum() > 400:     # a sliver about to leave the image says nothing
            ious.append(mask_iou(out[i], true))
    assert len(ious) >= 10
    assert min(ious) > (0.9 if tracker == "ground" else 0.8), np.round(ious, 3)
    assert {h["method"] for h in how[1:]} <= {"ground motion", "tracked", "held"}


def test_propagated_masks_follow_the_sample_worlds_ground_truth(episodes_dir):
    """A keyframe fixed to the ground-truth mask, carried 20 frames by the default tracker,
    stays close to the ground truth; between two such keyframes it stays closer."""
    from ventura_viz.io import open_recording
    from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC

    rec = open_recording(sorted(episodes_dir.glob("*.mcap"))[0])
    gt = rec.channels[GROUND_TRUTH_MASK_TOPIC]

    def G(f):
        return gt.get(f)[:, :, 0] > 127

    mount = CameraMount.for_recording(rec)
    trk = make_tracker("ground")

    def ctx(frames):
        return {"poses": rec.poses[frames], "intrinsics": rec.intrinsics, "mount": mount,
                "frame_ids": frames}

    k0, k1 = 20, 40
    fwd = propagate_segment(Segment(k0, None, k0 + 1, k1 - 1), {k0: G(k0)}, rec.frame, trk,
                            context_for=ctx)
    both = propagate_segment(Segment(k0, k1, k0 + 1, k1 - 1), {k0: G(k0), k1: G(k1)},
                             rec.frame, trk, context_for=ctx)
    iou_fwd = np.mean([mask_iou(m, G(f)) for f, (m, _) in fwd.items()])
    iou_both = np.mean([mask_iou(m, G(f)) for f, (m, _) in both.items()])
    assert iou_fwd > 0.7, iou_fwd
    assert iou_both >= iou_fwd - 0.01 and iou_both > 0.75, (iou_fwd, iou_both)
    assert all(q["from"] == [k0, k1] for _, q in both.values())
