"""Measures shared by the labeller's quality figures, training and evaluation."""

from __future__ import annotations

import numpy as np

from ventura_viz.vocab import WaypointSpec


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def mean_l2(a: np.ndarray, b: np.ndarray) -> float:
    """Mean Euclidean distance between corresponding points (N, D)."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1).mean())


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two point sets (N, D), (M, D)."""
    d = np.linalg.norm(np.asarray(a)[:, None, :] - np.asarray(b)[None, :, :], axis=-1)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def straight_ahead(spec: WaypointSpec = WaypointSpec()) -> np.ndarray:
    """The constant-velocity baseline: `spec.count` waypoints straight ahead, (count, 3)."""
    n = spec.count
    return np.stack([spec.spacing_m * np.arange(1, n + 1), np.zeros(n), np.zeros(n)], 1)
