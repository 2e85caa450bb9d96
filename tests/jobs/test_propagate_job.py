"""The propagation job on a real auto-labelled workspace: a fix on the first failed frame is
carried to the rest of the failed run, stored as `propagated` in one undo entry, taken back by
one undo, and dropped with its keyframe."""

from __future__ import annotations

import numpy as np

from ventura_viz.jobs.propagate import propagate_keyframe
from ventura_viz.metrics import mask_iou
from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC


def test_a_fixed_keyframe_is_carried_through_the_failed_run(labelled_workspace):
    ws = labelled_workspace
    store = ws.store
    row = store.recordings()[0]
    table = store.mask_table(row.id)
    failed = sorted(f for f, m in table["auto"].items() if not m["success"])
    assert len(failed) >= 20
    rec = ws.open_recording(row.id)
    gt = rec.channels[GROUND_TRUTH_MASK_TOPIC]
    k = failed[0]
    store.set_mask(row.id, k, gt.get(k)[:, :, 0] > 127, action="fix")
    res = propagate_keyframe(ws, row.id, k)
    assert res.frames == len(failed) - 1 and res.segments[0].first == k + 1
    assert "carried to" in res.describe()
    table = store.mask_table(row.id)
    assert set(failed[1:]) <= set(table["propagated"])
    # close to the ground truth while there is a path left to see
    ious = [mask_iou(store.get_mask(row.id, f)[0], gt.get(f)[:, :, 0] > 127)
            for f in failed[1:] if (gt.get(f)[:, :, 0] > 127).sum() > 200]
    if ious:
        assert np.median(ious) > 0.6, ious
    assert store.get_mask(row.id, failed[1])[1] == "propagated"
    assert store.history(row.id)[0]["action"].startswith(f"propagate frame {k}")
    # one undo: the carried masks go, the fix stays
    store.undo(row.id)
    table = store.mask_table(row.id)
    assert not table["propagated"] and k in table["edited"]
    store.redo(row.id)
    assert set(failed[1:]) <= set(store.mask_table(row.id)["propagated"])
    # resetting the keyframe drops what was carried from it, in one entry
    assert store.reset_mask(row.id, k)
    assert not store.mask_table(row.id)["propagated"]
    store.undo(row.id)
    assert set(failed[1:]) <= set(store.mask_table(row.id)["propagated"])


def test_nothing_to_carry_when_the_next_frame_is_good(labelled_workspace):
    ws = labelled_workspace
    row = ws.store.recordings()[0]
    ws.store.set_mask(row.id, 5, np.ones((row.height, row.width), bool))
    res = propagate_keyframe(ws, row.id, 5)
    assert res.frames == 0 and not ws.store.mask_table(row.id)["propagated"]
    assert "nothing to carry" in res.describe()
    assert propagate_keyframe(ws, row.id, 6).frames == 0   # not a keyframe
