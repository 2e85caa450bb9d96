"""Procedural terrain textures (multi-octave value noise), so trackers have texture to follow."""

from __future__ import annotations

import cv2
import numpy as np

# name -> (base RGB, secondary RGB, style). `unseen` terrains are held out of training splits.
TERRAINS: dict[str, dict] = {
    "grass": {"base": (70, 120, 45), "alt": (110, 150, 60), "style": "blades", "unseen": False},
    "sidewalk": {"base": (165, 162, 155), "alt": (135, 132, 128), "style": "slabs",
                 "unseen": False},
    "dirt": {"base": (125, 95, 65), "alt": (95, 70, 45), "style": "noise", "unseen": False},
    "gravel": {"base": (150, 145, 135), "alt": (95, 90, 85), "style": "stones", "unseen": False},
    "mulch": {"base": (95, 55, 35), "alt": (60, 35, 22), "style": "chips", "unseen": True},
}


def value_noise(rng: np.random.Generator, size: int, octaves: int = 5) -> np.ndarray:
    """Fractal noise in [0, 1], tileable enough for texture repeats."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 4 * 2 ** o
        coarse = rng.random((cells, cells)).astype(np.float32)
        coarse = np.pad(coarse, 1, mode="wrap")
        up = cv2.resize(coarse, (size + 2 * size // cells, size + 2 * size // cells),
                        interpolation=cv2.INTER_CUBIC)
        off = size // cells
        out += amp * up[off:off + size, off:off + size]
        total += amp
        amp *= 0.5
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def terrain_texture(name: str, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """RGB uint8 texture for a terrain type; `rng` varies it per episode."""
    spec = TERRAINS[name]
    base = np.asarray(spec["base"], np.float32)
    alt = np.asarray(spec["alt"], np.float32)
    tint = rng.uniform(0.9, 1.1, 3).astype(np.float32)
    n = value_noise(rng, size)
    img = base * (1 - n[..., None]) + alt * n[..., None]
    fine = rng.normal(0, 1, (size, size)).astype(np.float32)
    style = spec["style"]
    if style == "blades":
        blades = cv2.GaussianBlur(fine, (1, 7), 0) * 22
        img += blades[..., None] * np.array([0.6, 1.0, 0.4], np.float32)
    elif style == "slabs":
        img += fine[..., None] * 6
        step = size // 2
        img[::step, :, :] *= 0.55
        img[:, ::step, :] *= 0.55
        img[1::step, :, :] *= 0.7
        img[:, 1::step, :] *= 0.7
    elif style == "stones":
        count = size * size // 40
        ys, xs = rng.integers(0, size, count), rng.integers(0, size, count)
        shades = rng.uniform(0.55, 1.35, count)
        for y, x, s in zip(ys, xs, shades):
            cv2.circle(img, (int(x), int(y)), int(rng.integers(1, 4)),
                       tuple(float(c) for c in base * s), -1)
    elif style == "chips":
        count = size * size // 60
        for _ in range(count):
            x, y = rng.integers(0, size, 2)
            ang = rng.uniform(0, 180)
            s = rng.uniform(0.6, 1.4)
            cv2.ellipse(img, (int(x), int(y)), (int(rng.integers(2, 6)), 1), ang, 0, 360,
                        tuple(float(c) for c in base * s), -1)
    else:
        img += fine[..., None] * 10
    return np.clip(img * tint, 0, 255).astype(np.uint8)
