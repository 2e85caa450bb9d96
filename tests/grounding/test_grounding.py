"""Grounding policy: shapes, spatial softmax, save/load, learning on a fixed batch."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ventura_viz.grounding import GroundingConfig, GroundingPolicy
from ventura_viz.grounding.model import PRESETS, SpatialSoftmax


def test_spatial_softmax_finds_the_peak():
    ss = SpatialSoftmax(1, 1)
    with torch.no_grad():
        ss.conv.weight.fill_(1.0)
        ss.conv.bias.zero_()
        ss.log_temperature.fill_(-3.0)
    x = torch.zeros(1, 1, 9, 9)
    x[0, 0, 2, 6] = 10.0
    kp = ss(x)[0]
    assert kp[0] > 0.3 and kp[1] < -0.3  # right of centre, above it


def test_shapes_and_resnet34_layout():
    m = GroundingPolicy()
    out = m(torch.rand(2, 3, 96, 128), torch.rand(2, 1, 96, 128))
    assert out.shape == (2, 8, 3)
    big = GroundingPolicy(GroundingConfig(preset="resnet34", resnet=dict(PRESETS["resnet34"])))
    assert big.resnet.config.depths == [3, 4, 6, 3]
    assert big(torch.rand(1, 3, 96, 128), torch.rand(1, 1, 96, 128)).shape == (1, 8, 3)


def test_save_load_and_learning(tmp_path):
    torch.manual_seed(0)
    m = GroundingPolicy()
    img, plan = torch.rand(8, 3, 96, 128), torch.rand(8, 1, 96, 128)
    target = torch.randn(8, 8, 3)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = float(F.mse_loss(m(img, plan), target).detach())
    for _ in range(40):
        loss = F.mse_loss(m(img, plan), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(F.mse_loss(m(img, plan), target).detach()) < 0.5 * first
    m.eval().save_pretrained(tmp_path / "g")
    m2 = GroundingPolicy.from_pretrained(tmp_path / "g")
    rgb = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    p = np.random.default_rng(1).random((120, 160)).astype(np.float32)
    np.testing.assert_allclose(m.predict(rgb, p), m2.predict(rgb, p), atol=1e-5)


def _bar_plans(n: int, rng: np.random.Generator):
    """Path masks that lean left or right by a random amount, on images of pure noise: only
    the plan says where to go. Target: the lean, as the waypoints' lateral offset."""
    import cv2

    plans, targets = [], []
    for _ in range(n):
        lean = float(rng.uniform(-1, 1))
        m = np.zeros((96, 128), np.float32)
        top = (int(64 + 50 * lean), 40)
        cv2.fillPoly(m, [np.array([(54, 95), (74, 95), (top[0] + 4, top[1]),
                                   (top[0] - 4, top[1])], np.int32)], 1.0)
        plans.append(m)
        k = np.arange(1, 9) / 8
        targets.append(np.stack([k * 8, -lean * 3 * k ** 2, 0 * k], axis=1))
    return (torch.from_numpy(np.stack(plans))[:, None],
            torch.from_numpy(np.stack(targets)).float())


def test_the_plan_encoder_makes_the_policy_read_the_plan():
    from ventura_viz.grounding.train import augment

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    m = GroundingPolicy(GroundingConfig(plan_channels=16, straight_prior=True))
    plans, targets = _bar_plans(64, rng)
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    for step in range(150):
        idx = torch.randint(0, 64, (16,), generator=g)
        img = torch.rand(16, 3, 96, 128, generator=g)
        bi, bp, bt = augment(img, plans[idx], targets[idx], g, soften=True)
        loss = F.mse_loss(m(bi, bp), bt)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    test_plans, test_targets = _bar_plans(16, np.random.default_rng(1))
    with torch.no_grad():
        pred = m(torch.rand(16, 3, 96, 128), test_plans)
    lateral_err = (pred[:, -1, 1] - test_targets[:, -1, 1]).abs().mean()
    spread = test_targets[:, -1, 1].abs().mean()
    assert lateral_err < 0.4 * spread, (float(lateral_err), float(spread))


def test_augment_mirrors_image_plan_and_waypoints_together():
    from ventura_viz.grounding.train import augment

    img = torch.rand(32, 3, 8, 10)
    plan = torch.zeros(32, 1, 8, 10)
    plan[:, :, :, 0] = 1.0                       # the path on the left edge
    wp = torch.zeros(32, 8, 3)
    wp[:, :, 1] = 1.0                            # waypoints to the left
    g = torch.Generator().manual_seed(3)
    bi, bp, bt = augment(img, plan, wp, g, soften=False)
    flipped = bt[:, 0, 1] < 0
    assert 0 < int(flipped.sum()) < 32
    assert torch.equal(bp[flipped][:, :, :, -1], plan[flipped][:, :, :, 0])
    assert torch.equal(bi[flipped], img[flipped].flip(-1))
    assert torch.equal(bi[~flipped], img[~flipped]) and torch.equal(bt[~flipped], wp[~flipped])
