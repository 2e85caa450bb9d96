"""Curated dataset export: `ventura` (Parquet + images + masks), `gnm`, and `mcap` formats.

Exports are built in a temp folder beside the target, read back and validated, then renamed into
place: a failed or interrupted export never leaves a half-written dataset under the real name.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ventura_viz import __version__
from ventura_viz.errors import VenturaError
from ventura_viz.io.codecs import encode_jpeg
from ventura_viz.io.summary import GROUND_TRUTH_TASK_TOPIC
from ventura_viz.store.label_store import REVIEW_STATUSES, encode_mask
from ventura_viz.store.workspace import Workspace

FORMAT_VERSION = 1
FORMATS = ("ventura", "gnm", "mcap")
SPLITS = ("train", "val", "test")


@dataclass
class ExportOptions:
    """What to export and how.

    Attributes:
        format: `ventura` (default), `gnm` or `mcap`.
        statuses: review statuses to include (default: accepted only).
        task_types: only frames of these task types (None: all).
        recordings: only these recordings (names, paths or ids; None: all).
        fractions: train/val/test fractions, split by recording, never by frame.
        seed: seed of the split.
        mask_source: `label` (edited, else auto), or one provenance
            (`auto`, `edited`, `predicted`, `ground_truth`).
        stride: export every n-th frame.
    """

    format: str = "ventura"
    statuses: tuple[str, ...] = ("accepted",)
    task_types: tuple[str, ...] | None = None
    recordings: tuple[str, ...] | None = None
    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    seed: int = 0
    mask_source: str = "label"
    stride: int = 1

    def validate(self) -> None:
        if self.format not in FORMATS:
            raise VenturaError(f"export format must be one of {', '.join(FORMATS)}")
        for s in self.statuses:
            if s not in REVIEW_STATUSES:
                raise VenturaError(f"review status must be one of {', '.join(REVIEW_STATUSES)}")
        if len(self.fractions) != 3 or any(f < 0 for f in self.fractions) or \
                abs(sum(self.fractions) - 1) > 1e-6:
            raise VenturaError("split fractions must be three non-negative numbers summing to 1")
        if self.stride < 1:
            raise VenturaError("stride must be at least 1")


@dataclass
class Sample:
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


@dataclass
class ExportResult:
    path: Path
    format: str
    samples: int
    counts: dict = field(default_factory=dict)


def split_recordings(names: list[str], fractions, seed: int) -> dict[str, str]:
    """Assign whole recordings to splits: shuffle with `seed`, cut by fractions. Every split
    with a non-zero fraction gets at least one recording when there are enough."""
    order = sorted(names)
    np.random.default_rng(seed).shuffle(order)
    n = len(order)
    counts = [int(round(f * n)) for f in fractions]
    for i, f in enumerate(fractions):
        if f > 0 and counts[i] == 0 and n >= sum(1 for x in fractions if x > 0):
            counts[i] = 1
    while sum(counts) > n:
        counts[int(np.argmax(counts))] -= 1
    counts[0] += n - sum(counts)
    out, k = {}, 0
    for split, c in zip(SPLITS, counts):
        for name in order[k:k + c]:
            out[name] = split
        k += c
    return out


def _recording_task(rec) -> dict:
    text = rec.text_at(GROUND_TRUTH_TASK_TOPIC, 0) if rec.texts else None
    if not text:
        return {}
    try:
        return json.loads(text)
    except ValueError:
        return {}


def collect_samples(ws: Workspace, opts: ExportOptions, progress: Callable | None = None):
    """Yield (Sample, recording, mask) for every frame that passes the filters."""
    store = ws.store
    rows = store.recordings()
    if opts.recordings:
        wanted = {store.find_recording(r).id for r in opts.recordings}
        rows = [r for r in rows if r.id in wanted]
    splits = split_recordings([r.name for r in rows], opts.fractions, opts.seed)
    for row in rows:
        status = store.review_status(row.id, row.frames)
        frames = [f for f in range(0, row.frames, opts.stride) if status[f] in opts.statuses]
        if not frames:
            continue
        rec = ws.open_recording(row.id)
        task = _recording_task(rec)
        table = store.mask_table(row.id)
        intr = rec.intrinsics.K.reshape(-1).tolist() if rec.intrinsics is not None else []
        for f in frames:
            if progress:
                progress()
            if opts.mask_source == "label":
                got = store.get_mask(row.id, f)
            else:
                got = store.get_mask(row.id, f, opts.mask_source)
            if got is None:
                continue
            mask, prov, quality = got
            if prov == "auto" and not table["auto"].get(f, {}).get("success", True):
                continue  # the auto-labeller flagged this frame as failed
            caps = store.captions(row.id, f)
            task_type = next((c.task_type for c in caps if c.task_type),
                             task.get("task_type", "task_agnostic"))
            if opts.task_types and task_type not in opts.task_types:
                continue
            main = next((c for c in caps if c.kind in ("human", "seed")), caps[0] if caps else None)
            variants = [c.text for c in caps if main is None or c.id != main.id]
            wp = store.get_waypoints(row.id, f)
            yield Sample(recording=row.name, recording_id=row.id, frame=f,
                         timestamp_ns=int(rec.timestamps_ns[f]),
                         caption=main.text if main else task.get("caption", ""),
                         caption_variants=variants, task_type=task_type,
                         waypoints=(wp[0].reshape(-1).tolist() if wp else [float("nan")] * 24),
                         waypoints_complete=bool(wp and wp[1]), intrinsics=intr,
                         split=splits[row.name], mask_provenance=prov,
                         review_status=str(status[f]), target=str(task.get("target") or ""),
                         unseen=bool(task.get("unseen", False)), width=row.width,
                         height=row.height), rec, mask


def export_dataset(ws: Workspace, out: str | Path, opts: ExportOptions, *,
                   overwrite: bool = False, progress: bool = False,
                   on_progress: Callable[[int, int], None] | None = None) -> ExportResult:
    """Build, validate and atomically publish an export at `out`."""
    from tqdm import tqdm

    opts.validate()
    out = Path(out)
    if out.exists() and not overwrite:
        raise VenturaError("export folder already exists (use --overwrite)", out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    total = sum(sum(1 for f in range(0, r.frames, opts.stride)
                    if ws.store.review_status(r.id, r.frames)[f] in opts.statuses)
                for r in ws.store.recordings())
    bar = tqdm(total=total, desc="export", unit="frame", disable=not progress)
    done = [0]

    def tick() -> None:
        bar.update(1)
        done[0] += 1
        if on_progress:
            on_progress(done[0], total)

    try:
        samples = list(_write(ws, tmp, opts, tick))
        bar.close()
        if not samples:
            raise VenturaError(
                f"nothing to export: no frame with review status {'/'.join(opts.statuses)}"
                + (f" and task type {'/'.join(opts.task_types)}" if opts.task_types else "")
                + " has a mask. Review frames in the app or pass --status.")
        counts = _counts(samples)
        meta = {"format": opts.format, "format_version": FORMAT_VERSION,
                "tool_version": f"ventura-viz {__version__}", "created_at": time.time(),
                "samples": len(samples), "counts": counts, "filters": asdict(opts),
                "sources": sorted({s.recording for s in samples}),
                "workspace": str(ws.root.resolve())}
        (tmp / "dataset.json").write_text(json.dumps(meta, indent=1))
        validate_export(tmp, opts.format, len(samples))
        if out.exists():
            trash = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(trash)
            tmp.rename(out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            tmp.rename(out)
        return ExportResult(out, opts.format, len(samples), counts)
    except BaseException:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _counts(samples: list[Sample]) -> dict:
    c: dict = {"split": {}, "task_type": {}}
    for s in samples:
        c["split"][s.split] = c["split"].get(s.split, 0) + 1
        c["task_type"][s.task_type] = c["task_type"].get(s.task_type, 0) + 1
    return c


def _image_bytes(rec, frame: int) -> bytes:
    enc = rec.encoded(frame)
    if enc.kind == "jpeg":
        return bytes(enc.data)  # as logged: no re-encoding
    return encode_jpeg(rec.frame(frame), 95)


def _write(ws: Workspace, root: Path, opts: ExportOptions, tick):
    if opts.format == "ventura":
        yield from _write_ventura(ws, root, opts, tick)
    elif opts.format == "gnm":
        yield from _write_gnm(ws, root, opts, tick)
    else:
        yield from _write_mcap(ws, root, opts, tick)


def _write_ventura(ws, root: Path, opts, tick):
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "images").mkdir()
    (root / "masks").mkdir()
    samples = []
    for s, rec, mask in collect_samples(ws, opts, tick):
        stem = f"{Path(s.recording).stem}_{s.frame:06d}"
        s.image_path = f"images/{stem}.jpg"
        s.mask_path = f"masks/{stem}.png"
        (root / s.image_path).write_bytes(_image_bytes(rec, s.frame))
        (root / s.mask_path).write_bytes(encode_mask(mask))
        samples.append(s)
    if samples:
        table = pa.Table.from_pylist([asdict(s) for s in samples])
        pq.write_table(table, root / "samples.parquet")
    yield from samples


def _write_gnm(ws, root: Path, opts, tick):
    by_rec: dict[str, list] = {}
    dataset = ws.root.resolve().name or "ventura"
    samples = []
    for s, rec, _mask in collect_samples(ws, opts, tick):
        if not rec.has_poses:
            continue
        traj = root / Path(s.recording).stem
        items = by_rec.setdefault(s.recording, [])
        if not items:
            traj.mkdir()
        s.image_path = f"{traj.name}/{len(items)}.jpg"
        (root / s.image_path).write_bytes(_image_bytes(rec, s.frame))
        pose = rec.poses[s.frame]
        items.append((pose[:2, 3].copy(), float(np.arctan2(pose[1, 0], pose[0, 0])), s))
        samples.append(s)
    for name, items in by_rec.items():
        traj = root / Path(name).stem
        with open(traj / "traj_data.pkl", "wb") as f:
            pickle.dump({"position": np.stack([p for p, _, _ in items]),
                         "yaw": np.array([y for _, y, _ in items])}, f)
    for split in ("train", "test"):
        d = root / "data_splits" / dataset / split
        d.mkdir(parents=True)
        names = sorted({Path(s.recording).stem for _, _, s in
                        (it for items in by_rec.values() for it in items)
                        if (s.split == "train") == (split == "train")})
        (d / "traj_names.txt").write_text("".join(f"{n}\n" for n in names))
    yield from samples


def _write_mcap(ws, root: Path, opts, tick):
    from ventura_viz.io.mcap_writer import Ros2McapWriter, copy_recording

    by_rec: dict[int, list] = {}
    recs = {}
    for s, rec, mask in collect_samples(ws, opts, tick):
        by_rec.setdefault(s.recording_id, []).append((s, mask))
        recs[s.recording_id] = rec
    samples = []
    for rid, items in by_rec.items():
        out = root / f"{Path(items[0][0].recording).stem}.mcap"
        with Ros2McapWriter(out) as w:
            copy_recording(w, recs[rid])
            for s, mask in items:
                t = s.timestamp_ns
                w.mono_png("/ventura/path_mask", t, mask.astype(np.uint8) * 255)
                w.string("/ventura/caption", t, json.dumps(
                    {"caption": s.caption, "variants": s.caption_variants,
                     "task_type": s.task_type}))
                w.float32_array("/ventura/waypoints", t, np.asarray(s.waypoints).reshape(8, 3))
                s.image_path = out.name
                samples.append(s)
    yield from samples


def validate_export(root: Path, fmt: str, expected: int) -> None:
    """Read the export back; raise if anything is missing or unreadable."""
    import cv2

    if fmt == "ventura":
        import pyarrow.parquet as pq

        table = pq.read_table(root / "samples.parquet")
        if table.num_rows != expected:
            raise VenturaError(f"export check: {table.num_rows} rows, expected {expected}", root)
        for rel in table.column("image_path").to_pylist() + table.column("mask_path").to_pylist():
            if cv2.imread(str(root / rel), cv2.IMREAD_UNCHANGED) is None:
                raise VenturaError(f"export check: {rel} is unreadable", root)
    elif fmt == "gnm":
        n = 0
        for traj in (p for p in root.iterdir() if (p / "traj_data.pkl").exists()):
            with open(traj / "traj_data.pkl", "rb") as f:
                data = pickle.load(f)
            imgs = list(traj.glob("*.jpg"))
            if len(imgs) != len(data["position"]):
                raise VenturaError(f"export check: {traj.name} has {len(imgs)} images for "
                                   f"{len(data['position'])} poses", root)
            n += len(imgs)
        if n != expected:
            raise VenturaError(f"export check: {n} images, expected {expected}", root)
    else:
        from ventura_viz.io import open_recording

        n = 0
        for path in root.glob("*.mcap"):
            rec = open_recording(path)
            n += rec.channels["/ventura/path_mask"].count if "/ventura/path_mask" in \
                rec.channels else 0
        if n != expected:
            raise VenturaError(f"export check: {n} labelled frames, expected {expected}", root)
