"""Curated dataset export: `ventura` (Parquet + images + masks), `gnm`, `mcap` and `lerobot`
(LeRobot v3.0: `datasets.lerobot`) formats.

Exports are built in a temp folder beside the target, read back and validated, then renamed into
place: a failed or interrupted export never leaves a half-written dataset under the real name.
An export only ever replaces a previous export (a folder with its `dataset.json`), never a
folder that holds the workspace, other exports or anything else. What an interrupted export
left (an unfinished build, or an overwrite stopped between its two renames) is recovered or
cleaned up by the next export to the same place, and reported.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ventura_viz import __version__
from ventura_viz.cluster import announce
from ventura_viz.errors import VenturaError, check_no_file_in_the_way, os_error_reason
from ventura_viz.io.codecs import complete_file
from ventura_viz.io.safe_pickle import load_data_pickle
from ventura_viz.procs import pid_alive
from ventura_viz.vocab import (
    GROUND_TRUTH_TASK_TOPIC,
    LABEL_PRIORITY,
    REVIEW_STATUSES,
    WaypointSpec,
)
from ventura_viz.datasets.images import SerialImages, image_workers
from ventura_viz.datasets.schema import (
    FORMAT_VERSION,
    FORMATS,
    META_NAME,
    SAMPLES_NAME,
    SPLITS,
    Sample,
    samples_arrow_schema,
)
from ventura_viz.store.label_store import StoredMask, file_stem
from ventura_viz.store.workspace import Workspace

# Formats whose images are files of their own, which workers can re-encode (mcap copies the
# recording whole; lerobot encodes one video stream).
PARALLEL_FORMATS = ("ventura", "gnm")


@dataclass
class ExportOptions:
    """What to export and how.

    Attributes:
        format: `ventura` (default), `gnm`, `mcap` or `lerobot`.
        statuses: review statuses to include (default: accepted only).
        task_types: only frames of these task types (None: all).
        recordings: only these recordings (names, paths or ids; None: all).
        fractions: train/val/test fractions, split by recording, never by frame.
        seed: seed of the split.
        mask_source: `label` (edited, else auto), or one provenance
            (`auto`, `edited`, `predicted`, `ground_truth`).
        stride: export every n-th frame.
        min_mask_area: leave out frames whose mask covers less than this fraction of the
            image (a path that has left the view: closed-loop rollouts that went astray have
            many, and a planner trained on them learns to draw nothing).
    """

    format: str = "ventura"
    statuses: tuple[str, ...] = ("accepted",)
    task_types: tuple[str, ...] | None = None
    recordings: tuple[str, ...] | None = None
    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    seed: int = 0
    mask_source: str = "label"
    stride: int = 1
    min_mask_area: float = 0.0

    def validate(self) -> None:
        if self.format not in FORMATS:
            raise VenturaError(f"export format must be one of {', '.join(FORMATS)}")
        for s in self.statuses:
            if s not in REVIEW_STATUSES:
                raise VenturaError(f"review status must be one of {', '.join(REVIEW_STATUSES)}")
        if len(self.fractions) != 3 or not all(math.isfinite(f) and f >= 0
                                                   for f in self.fractions) or \
                abs(sum(self.fractions) - 1) > 1e-6:
            raise VenturaError("split fractions must be three non-negative numbers summing to 1")
        if self.stride < 1:
            raise VenturaError("stride must be at least 1")
        if not (math.isfinite(self.min_mask_area) and 0 <= self.min_mask_area < 1):
            raise VenturaError("the minimum mask area must be a fraction of the image, "
                               "at least 0 and under 1")


@dataclass
class ExportResult:
    path: Path
    format: str
    samples: int
    counts: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    left_out: dict = field(default_factory=dict)


VALIDATED_MARK = ".validated"  # inside a build folder: read back and checked, ready to publish


def is_export(folder: Path) -> bool:
    """Is `folder` an export made by ventura-viz (its dataset.json says so)?"""
    try:
        meta = json.loads((folder / META_NAME).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and str(meta.get("tool_version", "")).startswith("ventura-viz")


def check_export_target(ws: Workspace, out: Path, overwrite: bool) -> None:
    """Refuse any target an export must not replace (see the module docstring)."""
    name = str(out)
    if "\0" in name:
        raise VenturaError("export name contains a NUL character")
    for part in out.parts:
        if len(os.fsencode(part)) > 200:
            raise VenturaError(f"export name is too long ({len(os.fsencode(part))} bytes in one "
                               "folder name; at most 200)")
    target, root = out.resolve(), ws.root.resolve()
    if target == root or target in root.parents:
        raise VenturaError("the export folder would contain the workspace; choose a folder "
                           "outside it or under its exports/", out)
    exports = ws.exports_dir.resolve()
    if target == exports:
        raise VenturaError("that is the workspace's exports folder itself; give the export a "
                           "name inside it", out)
    if root in target.parents and exports not in target.parents:
        # backups/, rerun/, models/ ... belong to the workspace: an export there could later
        # be overwritten together with them
        raise VenturaError("is inside the workspace but not under its exports/ folder; "
                           f"choose {ws.exports_dir / out.name} or a folder outside the "
                           "workspace", out)
    if out.is_symlink():
        raise VenturaError("is a symbolic link; give the folder it points to", out)
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return  # nothing there, or an empty folder made for it
    if not out.is_dir():
        raise VenturaError("exists and is not a folder; choose another export name", out)
    if not is_export(out):
        raise VenturaError("exists and is not a ventura-viz export (no dataset.json of ours); "
                           "choose another name (an export only ever replaces an export)", out)
    if any(is_export(p) for p in out.iterdir() if p.is_dir()):
        raise VenturaError("holds other exports; refusing to replace it", out)
    if not overwrite:
        raise VenturaError("an export of that name already exists; choose another name, or "
                           "replace it (--overwrite)", out)
    check_only_export_files(out)


def check_only_export_files(out: Path, while_running: bool = False) -> None:
    """Refuse to replace the export at `out` when it holds anything it did not write (or a
    folder that cannot be read): before the build, and `while_running` just before the swap."""
    foreign, unreadable = files_not_written_by_export(out) if out.is_dir() else ([], None)
    if while_running and (foreign or unreadable):
        raise VenturaError(f"files were put into it while this export ran ("
                           f"{_some(foreign or [unreadable])}); nothing was replaced (move "
                           "them out of it, then export again)", out)
    if unreadable:
        raise VenturaError(f"cannot read {unreadable} in it, so cannot tell whether it holds "
                           "files the export did not write; make it readable or move it out "
                           "(nothing was replaced)", out)
    if foreign:
        raise VenturaError(f"holds files the export did not write ({_some(foreign)}); "
                           "--overwrite replaces the whole folder, so move them out of it "
                           "first (nothing was replaced)", out)


EXPORT_FILES = "export_files.txt"
"""Every file an export wrote, one relative path a line: what --overwrite may replace."""
# Files an operating system's file browser puts into any folder it shows: never a user's data.
OS_JUNK = (".DS_Store", "Thumbs.db", "desktop.ini")


def _some(paths: list[str]) -> str:
    return ", ".join(paths[:4]) + (f" and {len(paths) - 4} more" if len(paths) > 4 else "")


def list_export_files(folder: Path) -> tuple[list[str], str | None]:
    """(every file, symbolic link and empty folder under `folder` as a relative path, sorted;
    the first folder that could not be read, or None). Folders end in "/"."""
    entries: list[str] = []
    unreadable: list[str] = []

    def note(err: OSError) -> None:
        unreadable.append(os.path.relpath(err.filename, folder) + "/")

    for root, dirs, files in os.walk(folder, onerror=note):
        rel = Path(root).relative_to(folder)
        links = [d for d in dirs if os.path.islink(os.path.join(root, d))]
        dirs[:] = [d for d in dirs if d not in links]   # a link is an entry, not walked into
        names = files + links
        entries += [(rel / n).as_posix() for n in names]
        if not names and not dirs and rel != Path("."):
            entries.append(rel.as_posix() + "/")
    return sorted(entries), (unreadable[0] if unreadable else None)


def files_not_written_by_export(folder: Path) -> tuple[list[str], str | None]:
    """(what the export at `folder` holds beyond the files it wrote, by its EXPORT_FILES; the
    first folder in it that cannot be read). Nothing for an export made before exports listed
    their files (ventura-viz before 2026-12): it is replaced whole, as then."""
    try:
        written = set((folder / EXPORT_FILES).read_text().splitlines())
    except FileNotFoundError:
        return [], None
    except (OSError, UnicodeDecodeError) as exc:
        return [], f"{EXPORT_FILES} ({exc})"
    entries, unreadable = list_export_files(folder)
    written.add(VALIDATED_MARK)   # a build's mark, left by a run stopped after publishing
    foreign = [e for e in entries if e not in written and not _is_os_junk(e)
               and not (e.endswith("/") and any(w.startswith(e) for w in written))]
    return foreign, unreadable


def _is_os_junk(entry: str) -> bool:
    name = entry.rstrip("/").rsplit("/", 1)[-1]
    return name in OS_JUNK or name.startswith("._")


def write_export_files(folder: Path) -> None:
    entries, unreadable = list_export_files(folder)
    if unreadable:
        raise VenturaError(f"cannot read {unreadable} of the export being built", folder)
    (folder / EXPORT_FILES).write_text(
        "".join(e + "\n" for e in entries + [EXPORT_FILES] if e != VALIDATED_MARK))


def recover_interrupted(out: Path) -> list[str]:
    """Finish or undo what an interrupted export to `out` left beside it; say what was done.

    Build folders are `.NAME.PID.*.partial`, an overwrite moves the old export to
    `.NAME.old-PID` before publishing the new one. Leftovers of processes still running are
    left alone."""
    notes: list[str] = []
    parent = out.parent
    if not parent.is_dir():
        return notes
    prefix = f".{out.name}."
    builds, olds = [], []
    for p in parent.iterdir():
        if not p.name.startswith(prefix) or not p.is_dir():
            continue
        rest = p.name[len(prefix):]
        if rest.startswith("old-") and rest[4:].isdigit():
            olds.append((int(rest[4:]), p))
        elif p.name.endswith(".partial") and rest.split(".")[0].isdigit():
            builds.append((int(rest.split(".")[0]), p))
    builds = [(pid, p) for pid, p in builds if not pid_alive(pid) or pid == os.getpid()]
    olds = [(pid, p) for pid, p in olds if not pid_alive(pid) or pid == os.getpid()]
    if not out.exists():
        ready = [p for _, p in builds if (p / VALIDATED_MARK).exists()]
        if ready:  # stopped between the renames: the new export was complete and checked
            newest = max(ready, key=lambda p: p.stat().st_mtime)
            newest.rename(out)
            (out / VALIDATED_MARK).unlink(missing_ok=True)
            builds = [(pid, p) for pid, p in builds if p != newest]
            notes.append(f"published {out.name}: an interrupted overwrite had finished and "
                         "checked it")
        elif olds:
            newest = max((p for _, p in olds), key=lambda p: p.stat().st_mtime)
            newest.rename(out)
            olds = [(pid, p) for pid, p in olds if p != newest]
            notes.append(f"restored the previous {out.name}: an interrupted overwrite had "
                         "moved it aside")
    for _, p in olds:
        notes.append(_removed(p, "the old copy an interrupted overwrite left behind"))
    for _, p in builds:
        notes.append(_removed(p, "an unfinished export of an interrupted run"))
    return notes


def _removed(folder: Path, what: str) -> str:
    """Delete `folder` and say so, or say that it could not be deleted."""
    shutil.rmtree(folder, ignore_errors=True)
    if folder.exists():
        return f"could not remove {folder} ({what}; some of it cannot be deleted): delete " \
               "it by hand"
    return f"removed {folder.name}, {what}"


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


def recording_splits(rows, opts: ExportOptions) -> dict[str, str]:
    """Each selected recording's split (the draw among all of them, exported or not)."""
    return split_recordings([r.name for r in rows], opts.fractions, opts.seed)


def _recording_task(rec) -> dict:
    text = rec.text_at(GROUND_TRUTH_TASK_TOPIC, 0) if rec.texts else None
    if not text:
        return {}
    try:
        return json.loads(text)
    except ValueError:
        return {}


def selected_recordings(ws: Workspace, opts: ExportOptions) -> list:
    rows = ws.store.recordings()
    if opts.recordings:
        wanted = {ws.store.find_recording(r).id for r in opts.recordings}
        rows = [r for r in rows if r.id in wanted]
    return rows


def export_waypoint_spec(ws: Workspace, rows) -> WaypointSpec:
    """The waypoint spec the selected recordings were labelled with; they must agree."""
    specs = {}
    for row in rows:
        ts = ws.store.latest_track_set(row.id)
        if ts is not None:
            specs.setdefault(waypoint_spec_of(ts.params), []).append(row.name)
    if len(specs) > 1:
        listing = "; ".join(f"{s.count} at {s.spacing_m} m: {', '.join(n[:3])}"
                            for s, n in specs.items())
        raise VenturaError("the recordings were labelled with different waypoint settings "
                           f"({listing}); export them separately (--recordings)")
    return next(iter(specs), WaypointSpec())


def waypoint_spec_of(params: dict) -> WaypointSpec:
    """The waypoint spec recorded in a track set's parameters (older sets: their own keys)."""
    if "waypoints" in params:
        return WaypointSpec.from_dict(params["waypoints"])
    if "waypoint_count" in params:
        return WaypointSpec(int(params["waypoint_count"]), float(params["waypoint_spacing_m"]))
    return WaypointSpec()


def export_plan(ws: Workspace, opts: ExportOptions, rows) -> list:
    """(row, frames, review status) per recording with frames of the chosen review statuses
    (every `stride`-th), in `rows`' order: what the export will look at."""
    plan = []
    for row in rows:
        status = ws.store.review_status(row.id, row.frames)
        frames = [f for f in range(0, row.frames, opts.stride) if status[f] in opts.statuses]
        if frames:
            plan.append((row, frames, status))
    return plan


def _with_usable_masks(ws: Workspace, opts: ExportOptions, row, frames: list[int]) -> list[int]:
    """The frames `collect_samples` will not leave out for their mask (none, or a failed auto
    label), read from the mask table without decoding: what workers re-encode ahead. (Frames
    left out for other reasons are encoded and dropped; one this misses is encoded by the
    writer itself: either way the files are the same.)"""
    table = ws.store.mask_table(row.id)
    order = LABEL_PRIORITY if opts.mask_source == "label" else (opts.mask_source,)
    keep = []
    for f in frames:
        prov = next((p for p in order if f in table[p]), None)
        if prov is not None and (prov != "auto" or table["auto"][f]["success"]):
            keep.append(f)
    return keep


def collect_samples(ws: Workspace, opts: ExportOptions, progress: Callable | None = None,
                    left_out: dict | None = None, spec: WaypointSpec | None = None, *,
                    order_by_split: bool = False):
    """Yield (Sample, recording, StoredMask) for every frame that passes the filters,
    recording by recording (train first, then val, then test with `order_by_split`). Frames of
    the chosen review statuses that cannot be exported are counted in `left_out` by reason."""
    left_out = {} if left_out is None else left_out

    def leave(why: str) -> None:
        left_out[why] = left_out.get(why, 0) + 1

    store = ws.store
    rows = selected_recordings(ws, opts)
    spec = spec or export_waypoint_spec(ws, rows)
    splits = recording_splits(rows, opts)
    if order_by_split:
        rows = sorted(rows, key=lambda r: SPLITS.index(splits[r.name]))
    for row, frames, status in export_plan(ws, opts, rows):
        rec = ws.open_recording(row.id)
        task = _recording_task(rec)
        table = store.mask_table(row.id)
        intr = rec.intrinsics.K.reshape(-1).tolist() if rec.intrinsics is not None else []
        for f in frames:
            if progress:
                progress()
            if opts.mask_source == "label":
                got = store.get_mask_png(row.id, f)
            else:
                got = store.get_mask_png(row.id, f, opts.mask_source)
            if got is None:
                leave("without a mask")
                continue
            mask, prov, quality = StoredMask(got[0]), got[1], got[2]
            if prov == "auto" and not table["auto"].get(f, {}).get("success", True):
                leave("with a failed auto label")  # fix it by hand to export it
                continue
            if opts.min_mask_area and \
                    np.count_nonzero(mask.array) < opts.min_mask_area * mask.array.size:
                leave(f"with a mask under {opts.min_mask_area:.0%} of the image")
                continue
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
                         waypoints=(wp[0].reshape(-1).tolist() if wp else
                                    [float("nan")] * spec.values),
                         waypoints_complete=bool(wp and wp[1]), intrinsics=intr,
                         split=splits[row.name], mask_provenance=prov,
                         review_status=str(status[f]), target=str(task.get("target") or ""),
                         unseen=bool(task.get("unseen", False)), width=row.width,
                         height=row.height), rec, mask


def export_dataset(ws: Workspace, out: str | Path, opts: ExportOptions, *,
                   overwrite: bool = False, progress: bool = False,
                   on_progress: Callable[[int, int], None] | None = None,
                   jobs: int = 1, ray_address: str | None = None) -> ExportResult:
    """Build, validate and atomically publish an export at `out`. `jobs` > 1 or a
    `ray_address` re-encode the images of the ventura and gnm formats in worker processes or
    on a Ray cluster (`datasets.images`); the result is the same."""
    from tqdm import tqdm

    opts.validate()
    out = Path(out)
    check_no_file_in_the_way(out)
    check_export_target(ws, out, overwrite)
    rows = selected_recordings(ws, opts)
    spec = export_waypoint_spec(ws, rows)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        notes = recover_interrupted(out)
        check_export_target(ws, out, overwrite)  # a recovered export now stands there
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.{os.getpid()}.", suffix=".partial",
                                    dir=out.parent))
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; an export is for sharing
    except OSError as exc:
        raise VenturaError(f"cannot create the export ({os_error_reason(exc)})", out) from exc
    plan = export_plan(ws, opts, rows)
    total = sum(len(frames) for _, frames, _ in plan)
    notes = list(notes)
    parallel = jobs > 1 or ray_address is not None
    if parallel and opts.format not in PARALLEL_FORMATS:
        notes.append(f"--jobs / --ray re-encode images for the {' and '.join(PARALLEL_FORMATS)} "
                     f"formats; the {opts.format} export ran in this process")
        parallel = False
    if parallel and progress:   # seconds pass before the first image is back
        if ray_address is not None:
            announce(ray_address)
        else:
            print(f"starting {jobs} worker processes ...", file=sys.stderr, flush=True)
    try:
        images = image_workers([(r.id, str(ws.store.resolve_path(r.id)), ws.store.topics(r.id),
                                 _with_usable_masks(ws, opts, r, frames))
                                for r, frames, _ in plan],
                               jobs=jobs, ray_address=ray_address) if parallel \
            else SerialImages()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    bar = tqdm(total=total, desc="export", unit="frame", disable=not progress)
    done = [0]
    left_out: dict[str, int] = {}

    def tick() -> None:
        bar.update(1)
        done[0] += 1
        if on_progress:
            on_progress(done[0], total)

    try:
        try:
            samples = list(_write(ws, tmp, opts, tick, left_out, spec, images))
        except BaseException:
            images.close(abort=True)
            raise
        images.close()
        bar.close()
        if not samples:
            raise VenturaError(
                f"nothing to export: no frame with review status {'/'.join(opts.statuses)}"
                + (f" and task type {'/'.join(opts.task_types)}" if opts.task_types else "")
                + " has a usable mask"
                + (f" ({_left_out_text(left_out)})" if left_out else "")
                + ". Review frames first, or export other review statuses (e.g. --status "
                "accepted unreviewed).")
        counts = _counts(samples)
        notes += empty_split_notes(counts, recording_splits(rows, opts))
        missing = [s.recording for s in samples if not s.caption]
        if missing:
            n, uncaptioned = len(missing), sorted(set(missing))
            names = ", ".join(uncaptioned) if len(uncaptioned) <= 4 else \
                ", ".join(uncaptioned[:3]) + f" and {len(uncaptioned) - 3} more"
            count = f"none of the {n} samples has a caption" if n == len(samples) else \
                f"{n} of {len(samples)} samples have no caption"
            notes.append(f"{count} ({names}): the planner learns them as the empty "
                         "instruction. Caption them in the app's Captions tab to train "
                         "instruction following")
        meta = {"format": opts.format, "format_version": FORMAT_VERSION,
                "tool_version": f"ventura-viz {__version__}", "created_at": time.time(),
                "samples": len(samples), "waypoints": spec.to_dict(), "counts": counts,
                "left_out": left_out,
                "filters": asdict(opts), "sources": sorted({s.recording for s in samples}),
                # each source's robot geometry and where every number of it came from
                "geometry": {r.name: ws.store.geometry(r.id) for r in rows
                             if r.name in {s.recording for s in samples}},
                "workspace": str(ws.root.resolve()), "files_list": EXPORT_FILES}
        (tmp / META_NAME).write_text(json.dumps(meta, indent=1))
        write_export_files(tmp)
        validate_export(tmp, opts.format, len(samples),
                        encoded_here={s.image_path for s in samples
                                      if (s.recording_id, s.frame) in images.encoded_here})
        (tmp / VALIDATED_MARK).touch()
        if out.exists() and any(out.iterdir()) and not overwrite:
            raise VenturaError("another export of that name was published while this one "
                               "ran; nothing was replaced (choose another name, or overwrite "
                               "it)", out)
        check_only_export_files(out, while_running=True)
        if out.exists() and any(out.iterdir()):
            trash = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(trash)
            tmp.rename(out)
            shutil.rmtree(trash, ignore_errors=True)
            if trash.exists():
                notes.append(f"the previous export is in {trash}, which could not be deleted "
                             "whole: delete it by hand")
        else:
            if out.exists():
                out.rmdir()  # the empty folder made for it
            tmp.rename(out)
        (out / VALIDATED_MARK).unlink(missing_ok=True)
        return ExportResult(out, opts.format, len(samples), counts, notes, left_out)
    except OSError as exc:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise VenturaError(f"writing the export failed ({os_error_reason(exc)}); nothing was "
                           "published", out) from exc
    except BaseException:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _left_out_text(left_out: dict) -> str:
    return ", ".join(f"{n} {why}" for why, n in sorted(left_out.items()))


def empty_split_notes(counts: dict, splits: dict[str, str]) -> list[str]:
    """Say so when a split got recordings but no sample: recordings are drawn into splits
    among all the selected recordings, reviewed or not (so that reviewing more frames never
    moves a recording to another split), and a few reviewed recordings may all land in val or
    test, which `train` then refuses. `splits`: each selected recording's split."""
    got = counts["split"]
    empty = [s for s in SPLITS if s in splits.values() and not got.get(s)]
    if not empty:
        return []
    fix = ("--split 1 0 0 puts every exported recording in train" if "train" in empty else
           "export frames of more recordings to fill it")
    return [f"no {'/'.join(empty)} samples: the {len(splits)} selected recordings are drawn "
            "into splits whether or not their frames are exported, and those with exported "
            f"frames fell in {'/'.join(s for s in SPLITS if got.get(s))}; {fix}, or name the "
            "recordings with --recordings (the splits are then drawn among those alone)"]


def _counts(samples: list[Sample]) -> dict:
    c: dict = {"split": {}, "task_type": {}}
    for s in samples:
        c["split"][s.split] = c["split"].get(s.split, 0) + 1
        c["task_type"][s.task_type] = c["task_type"].get(s.task_type, 0) + 1
    return c


def _write(ws: Workspace, root: Path, opts: ExportOptions, tick, left_out: dict,
           spec: WaypointSpec, images):
    writer = {"ventura": _write_ventura, "gnm": _write_gnm, "mcap": _write_mcap,
              "lerobot": _write_lerobot}[opts.format]
    yield from writer(ws, root, opts, tick, left_out, spec, images)


def _write_ventura(ws, root: Path, opts, tick, left_out, spec, images):
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "images").mkdir()
    (root / "masks").mkdir()
    samples = []
    for s, rec, mask in collect_samples(ws, opts, tick, left_out, spec):
        stem = f"{file_stem(s.recording)}_{s.frame:06d}"
        s.image_path = f"images/{stem}.jpg"
        s.mask_path = f"masks/{stem}.png"
        (root / s.image_path).write_bytes(images.get(s.recording_id, rec, s.frame))
        (root / s.mask_path).write_bytes(mask.png)   # as stored: encode_mask's PNG
        samples.append(s)
    if samples:
        table = pa.Table.from_pylist([asdict(s) for s in samples],
                                     schema=samples_arrow_schema())
        pq.write_table(table, root / SAMPLES_NAME)
    yield from samples


def _write_gnm(ws, root: Path, opts, tick, left_out, spec, images):
    by_rec: dict[str, list] = {}
    dataset = ws.root.resolve().name or "ventura"
    samples = []
    for s, rec, _mask in collect_samples(ws, opts, tick, left_out, spec):
        if not rec.has_poses:
            left_out["without odometry (GNM needs poses)"] = \
                left_out.get("without odometry (GNM needs poses)", 0) + 1
            continue
        traj = root / file_stem(s.recording)
        items = by_rec.setdefault(s.recording, [])
        if not items:
            traj.mkdir()
        s.image_path = f"{traj.name}/{len(items)}.jpg"
        (root / s.image_path).write_bytes(images.get(s.recording_id, rec, s.frame))
        pose = rec.poses[s.frame]
        items.append((pose[:2, 3].copy(), float(np.arctan2(pose[1, 0], pose[0, 0])), s))
        samples.append(s)
    for name, items in by_rec.items():
        traj = root / file_stem(name)
        with open(traj / "traj_data.pkl", "wb") as f:
            pickle.dump({"position": np.stack([p for p, _, _ in items]),
                         "yaw": np.array([y for _, y, _ in items])}, f)
    for split in ("train", "test"):
        d = root / "data_splits" / dataset / split
        d.mkdir(parents=True)
        names = sorted({file_stem(s.recording) for _, _, s in
                        (it for items in by_rec.values() for it in items)
                        if (s.split == "train") == (split == "train")})
        (d / "traj_names.txt").write_text("".join(f"{n}\n" for n in names))
    yield from samples


NO_ACTION = "without odometry (LeRobot's action is the waypoints)"


def _write_lerobot(ws, root: Path, opts, tick, left_out, spec, _images):
    from ventura_viz.datasets.lerobot import check_recordings, write_lerobot

    # What one dataset cannot hold is said before any frame is encoded (it was found at the
    # second recording, seconds into the video).
    check_recordings([row for row, frames, _ in export_plan(ws, opts,
                                                            selected_recordings(ws, opts))
                      if row.has_poses and _with_usable_masks(ws, opts, row, frames)],
                     opts.stride)

    def with_actions():
        # A frame without odometry has no waypoints, and in LeRobot the waypoints are the
        # action: left out, as GNM does, not written as NaN.
        for s, rec, mask in collect_samples(ws, opts, tick, left_out, spec,
                                            order_by_split=True):
            if not np.isfinite(np.asarray(s.waypoints, np.float64)).all():
                left_out[NO_ACTION] = left_out.get(NO_ACTION, 0) + 1
                continue
            yield s, rec, mask

    yield from write_lerobot(root, with_actions(), spec, stride=opts.stride)


def _write_mcap(ws, root: Path, opts, tick, left_out, spec, _images):
    from ventura_viz.io.mcap_writer import Ros2McapWriter, copy_recording

    by_rec: dict[int, list] = {}
    recs = {}
    for s, rec, mask in collect_samples(ws, opts, tick, left_out, spec):
        by_rec.setdefault(s.recording_id, []).append((s, mask))
        recs[s.recording_id] = rec
    samples = []
    for rid, items in by_rec.items():
        out = root / f"{file_stem(items[0][0].recording)}.mcap"
        with Ros2McapWriter(out) as w:
            copy_recording(w, recs[rid])
            for s, mask in items:
                t = s.timestamp_ns
                w.mono_png("/ventura/path_mask", t, mask.array.astype(np.uint8) * 255)
                w.string("/ventura/caption", t, json.dumps(
                    {"caption": s.caption, "variants": s.caption_variants,
                     "task_type": s.task_type}))
                w.float32_array("/ventura/waypoints", t, np.asarray(s.waypoints).reshape(-1, 3))
                s.image_path = out.name
                samples.append(s)
    yield from samples


def _complete(path: Path, kind: str) -> bool:
    try:
        return complete_file(kind, path.read_bytes())
    except OSError:
        return False


def validate_export(root: Path, fmt: str, expected: int,
                    encoded_here: set[str] = frozenset()) -> None:
    """Read the export back; raise if anything is missing or unreadable. `encoded_here`:
    images this export encoded from pixels itself, checked whole but not decoded again."""
    import cv2

    if fmt == "ventura":
        import pyarrow.parquet as pq

        table = pq.read_table(root / SAMPLES_NAME)
        if table.num_rows != expected:
            raise VenturaError(f"export check: {table.num_rows} rows, expected {expected}", root)
        # Every image is checked whole; a log's own JPEG bytes are also decoded, at an eighth
        # of their size (libjpeg scales in its inverse DCT, so every byte is read). Masks are the
        # store's PNGs copied as they are: each is checked whole (signature, end chunk) and a
        # few are decoded; decoding every one took about half of a serial export's time.
        for rel in table.column("image_path").to_pylist():
            if not _complete(root / rel, "jpeg"):   # libjpeg decodes a truncated file, in grey
                raise VenturaError(f"export check: {rel} is unreadable (truncated: no end of "
                                   "image); if the log's own frame is damaged, mark that frame "
                                   "rejected to leave it out", root)
            if rel not in encoded_here and \
                    cv2.imread(str(root / rel), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
                raise VenturaError(f"export check: {rel} is unreadable", root)
        masks = table.column("mask_path").to_pylist()
        for k, rel in enumerate(masks):
            if not _complete(root / rel, "png") or (k in (0, len(masks) // 2, len(masks) - 1) and
                                               cv2.imread(str(root / rel),
                                                          cv2.IMREAD_UNCHANGED) is None):
                raise VenturaError(f"export check: {rel} is unreadable", root)
    elif fmt == "lerobot":
        from ventura_viz.datasets.lerobot import validate

        validate(root, expected)
    elif fmt == "gnm":
        n = 0
        for traj in (p for p in root.iterdir() if (p / "traj_data.pkl").exists()):
            data = load_data_pickle((traj / "traj_data.pkl").read_bytes())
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
