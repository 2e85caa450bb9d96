"""The one definition of an exported dataset, shared by the writer (`export`) and the reader
(`reader`).

A `ventura` export is a folder: `images/*.jpg`, `masks/*.png`, `samples.parquet` (one row per
`Sample`) and `dataset.json` (format, version, the waypoint spec, counts, filters, sources).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

from ventura_viz.errors import VenturaError
from ventura_viz.vocab import WaypointSpec

FORMAT_VERSION = 1
FORMATS = ("ventura", "gnm", "mcap", "lerobot")
SPLITS = ("train", "val", "test")
META_NAME = "dataset.json"
SAMPLES_NAME = "samples.parquet"


@dataclass
class Sample:
    """One exported frame (a row of samples.parquet).

    Attributes:
        waypoints: spec.count x 3 floats, flattened, robot frame (x forward, y left, z up),
            metres; NaN where the frame has none.
        waypoints_complete: the remaining path was at least count x spacing long.
        intrinsics: K (3 x 3) flattened, or empty.
        split: train / val / test, by recording.
        mask_provenance: auto, edited, propagated, predicted or ground_truth.
    """

    recording: str
    recording_id: int
    frame: int
    timestamp_ns: int
    caption: str
    caption_variants: list[str]
    task_type: str
    waypoints: list[float]
    waypoints_complete: bool
    intrinsics: list[float]
    split: str
    mask_provenance: str
    review_status: str
    target: str = ""
    unseen: bool = False
    image_path: str = ""
    mask_path: str = ""
    width: int = 0
    height: int = 0


SAMPLE_COLUMNS = tuple(f.name for f in fields(Sample))


def samples_arrow_schema():
    """samples.parquet's column types, from `Sample`: inferred from the rows, a column whose
    every value is empty (no caption variants, no intrinsics) was typed list<null>."""
    import pyarrow as pa

    # the annotations as written (this module postpones their evaluation)
    types = {"str": pa.string(), "int": pa.int64(), "bool": pa.bool_(),
             "list[str]": pa.list_(pa.string()), "list[float]": pa.list_(pa.float64())}
    return pa.schema([(f.name, types[f.type]) for f in fields(Sample)])


def read_meta(root: str | Path, want_format: str | None = None) -> dict:
    """An export's dataset.json, checked, with `waypoint_spec` (a WaypointSpec: exports from
    before it was recorded used the default)."""
    root = Path(root)
    path = root / META_NAME
    if not root.exists():
        raise VenturaError("no such folder", root)
    if not root.is_dir():
        raise VenturaError(f"is a file; give the export's folder (the one holding "
                           f"{META_NAME})", root)
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise VenturaError(f"not an export ({META_NAME} missing)", root) from None
    except (OSError, ValueError) as exc:
        raise VenturaError(f"{META_NAME} is unreadable ({exc})", path) from exc
    if not isinstance(meta, dict):
        raise VenturaError(f"not an export's {META_NAME} (not a JSON object)", path)
    if want_format is not None and meta.get("format") != want_format:
        raise VenturaError(f"export format is {meta.get('format')!r}, need {want_format!r}", root)
    meta["waypoint_spec"] = WaypointSpec.from_dict(meta.get("waypoints"))
    return meta
