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
    first = float(F.mse_loss(m(img, plan), target))
    for _ in range(40):
        loss = F.mse_loss(m(img, plan), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(F.mse_loss(m(img, plan), target)) < 0.5 * first
    m.eval().save_pretrained(tmp_path / "g")
    m2 = GroundingPolicy.from_pretrained(tmp_path / "g")
    rgb = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    p = np.random.default_rng(1).random((120, 160)).astype(np.float32)
    np.testing.assert_allclose(m.predict(rgb, p), m2.predict(rgb, p), atol=1e-5)
