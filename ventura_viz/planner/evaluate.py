"""Open-loop evaluation on an export (the paper's Table III): mask IoU against the labels, mean
L2 and Hausdorff distance of grounded waypoints, per task type and for seen vs unseen targets;
with baselines from the same run: constant-velocity straight ahead, the same planner with the
empty instruction, and the ground-truth mask fed to the grounding policy (an upper bound)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def mean_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=-1).mean())


def straight_ahead(count: int = 8, spacing: float = 0.4) -> np.ndarray:
    return np.stack([spacing * np.arange(1, count + 1), np.zeros(count), np.zeros(count)], 1)


def evaluate(data, system, *, split: str = "test", num_steps: int = 4, max_samples: int | None
             = None, seed: int = 0, progress: bool = True) -> dict:
    from tqdm import tqdm

    from ventura_viz.data import PathPlanDataset
    from ventura_viz.errors import VenturaError
    from ventura_viz.labels.masks import mask_iou

    ds = PathPlanDataset(data, split)
    if len(ds) == 0:
        raise VenturaError(f"the export has no {split!r} samples", data)
    idx = np.arange(len(ds))
    if max_samples and len(idx) > max_samples:
        idx = np.random.default_rng(seed).choice(idx, max_samples, replace=False)
    rows: list[dict] = []
    grounding = system.grounding
    spacing = grounding.config.spacing_m if grounding is not None else 0.4
    for i in tqdm(idx, desc=f"eval {split}", disable=not progress):
        i = int(i)
        r = ds.rows[i]
        img = ds.load_image(i)
        label = ds.load_mask(i) > 0.5
        gen = lambda: torch.Generator().manual_seed(seed + i)  # noqa: E731
        out = system.planner(img, r["caption"], num_steps=num_steps, generator=gen())
        empty = system.planner(img, "", num_steps=num_steps, generator=gen())
        rec = {"task_type": r["task_type"], "unseen": bool(r["unseen"]),
               "mask_iou": mask_iou(out.mask, label),
               "baseline_empty_prompt_mask_iou": mask_iou(empty.mask, label)}
        wp = np.asarray(r["waypoints"], np.float64).reshape(8, 3)
        if r["waypoints_complete"] and np.isfinite(wp).all():
            straight = straight_ahead(8, spacing)
            rec["baseline_straight_mean_l2_m"] = mean_l2(straight, wp)
            rec["baseline_straight_hausdorff_m"] = hausdorff(straight, wp)
            if grounding is not None:
                for key, plan in (("", out.likelihood), ("baseline_empty_prompt_",
                                                         empty.likelihood),
                                  ("baseline_gt_mask_", label.astype(np.float32))):
                    pred = grounding.predict(img, plan).astype(np.float64)
                    rec[f"{key}mean_l2_m"] = mean_l2(pred, wp)
                    rec[f"{key}hausdorff_m"] = hausdorff(pred, wp)
        rows.append(rec)

    def summarise(items: list[dict]) -> dict:
        keys = sorted({k for it in items for k in it if k not in ("task_type", "unseen")})
        out = {"samples": len(items)}
        for k in keys:
            vals = [it[k] for it in items if k in it]
            out[k] = round(float(np.mean(vals)), 4) if vals else None
        return out

    result = summarise(rows)
    by_task: dict = defaultdict(list)
    by_seen: dict = defaultdict(list)
    for rec in rows:
        by_task[rec["task_type"]].append(rec)
        by_seen["unseen" if rec["unseen"] else "seen"].append(rec)
    result["per_task"] = {k: summarise(v) for k, v in sorted(by_task.items())}
    result["seen_unseen"] = {k: summarise(v) for k, v in sorted(by_seen.items())}
    result["split"] = split
    result["num_steps"] = num_steps
    return result
