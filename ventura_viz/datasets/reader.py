"""`PathPlanDataset`: a torch Dataset over a `ventura` export, for training the planner and the
grounding policy. The export's layout is `ventura_viz.datasets.schema`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ventura_viz.datasets.schema import SAMPLES_NAME, SPLITS, read_meta
from ventura_viz.errors import VenturaError
from ventura_viz.vocab import WaypointSpec


# The sample columns training and evaluation read (the export writes every column of
# `schema.Sample`); a table without one is refused when opened, not mid-training.
READ_COLUMNS = ("split", "image_path", "mask_path", "caption", "caption_variants", "waypoints",
                "waypoints_complete", "task_type", "unseen")


class PathPlanDataset:
    """Samples of a `ventura` export.

    Each item is a dict: `image` float32 (3, H, W), `mask` float32 (1, H, W) in {0, 1},
    `caption` str (a random variant when `caption_variants` is on), `waypoints` float32
    (count, 3) in metres (robot frame, x forward, y left; count and spacing are the export's
    `waypoint_spec`), `waypoints_valid` bool, `task_type` str, `unseen` bool, and `index`.

    Args:
        root: export folder (with samples.parquet and dataset.json).
        split: `train`, `val`, `test` or `all`.
        size: (height, width) to resize to, or None to keep the export's size.
        normalise: `minus_one_one` (diffusion VAE input), `zero_one`, or `imagenet`.
        caption_variants: sample among the caption and its variants (training augmentation).
        seed: seed for caption sampling.
    """

    def __init__(self, root: str | Path, split: str = "train", *,
                 size: tuple[int, int] | None = None, normalise: str = "minus_one_one",
                 caption_variants: bool = False, seed: int = 0):
        import pyarrow.parquet as pq

        self.root = Path(root)
        self.meta = read_meta(self.root, "ventura")
        self.waypoint_spec: WaypointSpec = self.meta["waypoint_spec"]
        if not (self.root / SAMPLES_NAME).exists():
            raise VenturaError(f"not a ventura export ({SAMPLES_NAME} missing)", self.root)
        if split not in SPLITS + ("all",):
            raise VenturaError(f"split must be {', '.join(SPLITS)} or all")
        try:
            table = pq.read_table(self.root / SAMPLES_NAME)
        except (OSError, ValueError) as exc:   # pyarrow's ArrowInvalid is a ValueError
            raise VenturaError(f"not a readable Parquet table ({exc})",
                               self.root / SAMPLES_NAME) from None
        missing = [c for c in READ_COLUMNS if c not in table.column_names]
        if missing:
            raise VenturaError(f"not a ventura sample table (no {', '.join(missing)} column"
                               f"{'s' if len(missing) > 1 else ''})", self.root / SAMPLES_NAME)
        rows = table.to_pylist()
        self.rows = [r for r in rows if split == "all" or r["split"] == split]
        # A missing file is found now, before a run creates anything, not an hour into it
        # (a stat per file: about 50 ms for 10 000 samples).
        for i, r in enumerate(self.rows):
            for column in ("image_path", "mask_path"):
                self._file(i, column)
        self.split, self.size, self.normalise = split, size, normalise
        self.caption_variants = caption_variants
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.rows)

    def _file(self, i: int, column: str) -> Path:
        """Sample i's image or mask file; a missing one is said so here (OpenCV would print
        a warning of its own before the error)."""
        path = self.root / self.rows[i][column]
        if not path.is_file():
            raise VenturaError(f"missing from the export ({column} of sample {i})", path)
        return path

    def load_image(self, i: int) -> np.ndarray:
        """RGB uint8 at the dataset's size."""
        path = self._file(i, "image_path")
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise VenturaError("image is unreadable", path)
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if self.size is not None:
            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        return img

    def load_mask(self, i: int) -> np.ndarray:
        path = self._file(i, "mask_path")
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise VenturaError("mask is unreadable", path)
        if self.size is not None:
            m = cv2.resize(m, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        return (m > 127).astype(np.float32)

    def waypoints(self, i: int) -> np.ndarray:
        """Sample i's waypoints, float32 (count, 3) metres (NaN where it has none)."""
        return np.asarray(self.rows[i]["waypoints"], np.float32).reshape(
            self.waypoint_spec.count, 3)

    def __getitem__(self, i: int) -> dict:
        import torch

        r = self.rows[i]
        img = self.load_image(i).astype(np.float32) / 255.0
        if self.normalise == "minus_one_one":
            img = img * 2 - 1
        elif self.normalise == "imagenet":
            img = (img - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
        caption = r["caption"]
        if self.caption_variants and r["caption_variants"]:
            options = [caption] + list(r["caption_variants"])
            caption = options[int(self._rng.integers(len(options)))]
        wp = self.waypoints(i)
        valid = bool(r["waypoints_complete"]) and bool(np.isfinite(wp).all())
        return {"image": torch.from_numpy(img.transpose(2, 0, 1).astype(np.float32)),
                "mask": torch.from_numpy(self.load_mask(i)[None]),
                "caption": caption,
                "waypoints": torch.from_numpy(np.nan_to_num(wp)),
                "waypoints_valid": valid, "task_type": r["task_type"],
                "unseen": bool(r["unseen"]), "index": i}
