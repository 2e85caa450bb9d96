"""The canvas compositor, without a browser: layers, opacity, crumbs, waypoints, polygons."""

from __future__ import annotations

import numpy as np

from ventura_viz.app.render import Layers, compose, polygon_to_mask, rect_to_mask
from ventura_viz.vocab import MASK_CLASSES


def _frame(h=60, w=80):
    return np.full((h, w, 3), 100, np.uint8)


def _square(h=60, w=80, y0=30, x0=20, s=20):
    m = np.zeros((h, w), bool)
    m[y0:y0 + s, x0:x0 + s] = True
    return m


def test_masks_are_tinted_in_their_own_colour_and_respect_the_layer_switches():
    frame, m = _frame(), _square()
    out = compose(frame, Layers(), masks={"auto": m})
    inside, outside = out[40, 30].astype(int), out[5, 5].astype(int)
    np.testing.assert_array_equal(outside, frame[5, 5])   # nothing drawn off the mask
    colour = np.array(MASK_CLASSES["auto"].colour)
    # tinted towards the auto colour, by the auto opacity
    expected = frame[40, 30] * (1 - Layers().opacity["auto"]) + colour * Layers().opacity["auto"]
    assert np.abs(inside - expected).max() <= 1
    off = compose(frame, Layers(auto_mask=False), masks={"auto": m})
    np.testing.assert_array_equal(off, frame)
    np.testing.assert_array_equal(frame, _frame())        # the input is never modified
    gt = compose(frame, Layers(ground_truth=True), masks={"ground_truth": m})
    assert not np.array_equal(gt[40, 30], out[40, 30])   # another colour


def test_crumbs_waypoints_polygon_and_scale():
    frame = _frame()
    pos = np.array([[10.0, 10.0], [70.0, 50.0]])
    colours = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    out = compose(frame, Layers(), masks={}, crumbs=(pos, colours))
    assert out[10, 10, 0] > 200 and out[50, 70, 2] > 200
    hidden = compose(frame, Layers(tracks=False), masks={}, crumbs=(pos, colours))
    np.testing.assert_array_equal(hidden, frame)
    wps = [(np.array([[40.0, 59.0], [40.0, 40.0], [40.0, 20.0]]), (0, 255, 0))]
    out = compose(frame, Layers(), masks={}, waypoints_px=wps)
    assert out[30, 40, 1] > 200
    poly = [(5.0, 5.0), (30.0, 5.0), (30.0, 25.0)]
    out = compose(frame, Layers(), masks={}, polygon=poly, polygon_colour=(255, 255, 255))
    assert (out[5, 5] > 240).all()
    big = compose(frame, Layers(), masks={"auto": _square()}, scale=2)
    assert big.shape == (120, 160, 3)


def test_heat_map_and_shape_helpers():
    frame = _frame()
    heat = np.zeros((60, 80), np.float32)
    heat[:, 40:] = 1.0
    out = compose(frame, Layers(), masks={}, plan_heat=heat)
    np.testing.assert_array_equal(out[:, :30], frame[:, :30])   # zero likelihood: untouched
    assert np.abs(out[:, 50:].astype(int) - 100).mean() > 20
    m = polygon_to_mask([(10, 10), (30, 10), (30, 30), (10, 30)], 80, 60)
    assert m[20, 20] and not m[5, 5] and abs(int(m.sum()) - 400) < 60
    r = rect_to_mask((50, 40), (20, 10), 80, 60)   # corners in any order
    assert r[20, 30] and not r[45, 30] and int(r.sum()) == 30 * 30
    assert not rect_to_mask((-50, -50), (-10, -10), 80, 60).any()
