"""Auto-labelling on a Ray cluster: one task per recording, or per piece of a long one.

The driver (the `autolabel --ray` process) alone touches the workspace. For each recording it
registers it, resolves the robot geometry, derives the labelling plan and begins a staged
track set; Ray tasks then track, fit and encode the frames of their piece (whole tracking
windows, plus the windows just after it tracked again as warm-up, so pieces add up to exactly
one pass: `labels.breadcrumbs.track_breadcrumbs(windows=...)`) and send back crumbs, PNG masks
and waypoints. The driver writes each recording's pieces in order, one transaction each, and
switches the recording over (`finish_track_set`) once all arrived. A recording whose task
fails keeps the labels it had; Ctrl-C cancels the tasks and leaves only invisible staged rows,
which the next run drops: the workspace is never half-written.

Workers read the recordings themselves, so on a cluster the recordings' paths must be
reachable from every node (a shared file system), and every node needs ventura-viz installed
in the same Python environment (or a Ray runtime environment that provides it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from ventura_viz.cluster import (
    LOCAL,
    TASK_RETRIES,
    announce,
    check_address,
    connect,
    require_ray,
    task_error,
)
from ventura_viz.errors import VenturaError
from ventura_viz.jobs.autolabel import (
    AutolabelConfig,
    AutolabelResult,
    LabelSink,
    LabelStats,
    begin_recording,
    finish_labelling,
    label_frames,
    plan_labelling,
    start_labelling,
)
from ventura_viz.store.workspace import Workspace

DEFAULT_PIECE_FRAMES = 3000     # frames per task for long recordings (5 min at 10 fps)


@dataclass
class PieceResult:
    """What a task sends back for its piece of a recording (already encoded for the store)."""

    crumbs: list[tuple[int, bytes]] = field(default_factory=list)
    masks: list[tuple[str, dict]] = field(default_factory=list)
    waypoints: list[dict] = field(default_factory=list)
    stats: LabelStats = field(default_factory=LabelStats)
    decode_failures: list[int] = field(default_factory=list)


class CollectSink(LabelSink):
    def __init__(self):
        self.result = PieceResult()

    def crumbs(self, first_crumb: int, data: bytes) -> None:
        self.result.crumbs.append((first_crumb, data))

    def masks(self, provenance: str, masks: dict) -> None:
        self.result.masks.append((provenance, masks))

    def waypoints(self, waypoints: dict) -> None:
        self.result.waypoints.append(waypoints)


def label_piece(path: str, topics: dict, cfg: AutolabelConfig, geometry, windows: tuple[int, int],
                progress, key: str) -> PieceResult:
    """A Ray task: label the tracking windows `windows` of the recording at `path`."""
    import cv2

    from ventura_viz.io import open_recording

    # One CPU per task: OpenCV's own thread pool would make the tasks of a node fight over
    # its cores (measured: it buys a serial run nothing on 2 cores, at 20% more CPU time).
    cv2.setNumThreads(1)
    if progress is not None:   # waited for, so that a retry is counted as one
        import ray

        ray.get(progress.started.remote(key))
    rec = open_recording(path, **topics)
    plan = plan_labelling(rec, cfg, geometry)
    sink = CollectSink()

    def tick(n: int) -> None:
        if progress is not None:
            progress.add.remote(key, n)

    sink.result.stats = label_frames(rec, cfg, plan, sink, windows=windows, progress=tick)
    sink.result.decode_failures = list(rec.metadata.get("decode_failures", []))
    return sink.result


class ProgressCounter:
    """A Ray actor the tasks report frames to; a retried task starts its count again."""

    def __init__(self):
        self.frames: dict[str, int] = {}
        self.starts: dict[str, int] = {}

    def started(self, key: str) -> None:
        self.starts[key] = self.starts.get(key, 0) + 1
        self.frames[key] = 0

    def add(self, key: str, n: int) -> None:
        self.frames[key] = self.frames.get(key, 0) + n

    def snapshot(self) -> tuple[int, dict[str, int]]:
        return sum(self.frames.values()), dict(self.starts)


@dataclass
class _Recording:
    """The driver's state for one recording: its pieces, those written so far."""

    index: int
    result: AutolabelResult
    row: object = None
    rec: object = None
    track_set: int | None = None
    geometry: object = None
    pieces: list[tuple[int, int]] = field(default_factory=list)
    written: int = 0
    waiting: dict[int, PieceResult] = field(default_factory=dict)
    stats: LabelStats = field(default_factory=LabelStats)
    failed: str | None = None


def split_windows(n_windows: int, window_frames: int, piece_frames: int) -> list[tuple[int, int]]:
    per = max(1, piece_frames // max(1, window_frames))
    return [(i, min(i + per, n_windows)) for i in range(0, n_windows, per)]


def label_many_ray(ws_root: str | Path, paths: list[Path], cfg: AutolabelConfig, *,
                   address: str = LOCAL, num_cpus: int | None = None,
                   topics: dict | None = None, force: bool = False, endpoint=None,
                   piece_frames: int = DEFAULT_PIECE_FRAMES, progress: bool = False) -> list[dict]:
    """`jobs.autolabel.label_many` on Ray: the same results (dicts of `AutolabelResult`
    fields, or status "error"), plus `retries` where a task had to run again."""
    from tqdm import tqdm

    ray = require_ray()
    address = check_address(address)
    if progress:   # starting a cluster takes seconds before the bar can move
        announce(address)
    started_here = connect(address, num_cpus)
    ws = Workspace(ws_root, author="autolabel")
    store = ws.store
    remote_piece = ray.remote(max_retries=TASK_RETRIES, retry_exceptions=False,
                              num_cpus=1)(label_piece)
    counter = ray.remote(num_cpus=0)(ProgressCounter).remote()
    records: list[_Recording] = []
    results: list[dict | None] = [None] * len(paths)
    queue: list[tuple[int, int]] = []   # (recording, piece) still to submit, in order
    bar = tqdm(total=0, desc="frames", unit="frame", disable=not progress)
    pending: dict = {}
    try:
        upcoming = list(enumerate(paths))
        in_flight = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        topics_of: dict[int, dict] = {}
        retries: dict[str, int] = {}
        stop = False
        counter_up = False

        def prepare(i: int, path) -> bool:
            """The driver's part of a recording (cheap; it writes the store). False: stop."""
            try:
                row, rec, result = begin_recording(ws, path, cfg, topics=topics, force=force)
            except VenturaError as exc:
                results[i] = _error(path, exc)
                return not results[i]["fatal"]
            r = _Recording(i, result, row, rec)
            records.append(r)
            if result.status != "labelled":
                results[i] = asdict(result)
                return True
            plan, r.track_set = start_labelling(ws, row, rec, cfg, result)
            r.pieces = split_windows(len(plan.windows(len(rec))), plan.window, piece_frames)
            r.geometry = plan.geometry
            topics_of[len(records) - 1] = store.topics(row.id)
            queue.extend((len(records) - 1, k) for k in range(len(r.pieces)))
            bar.total += len(rec)   # grows as recordings are prepared: say how far that is
            bar.set_postfix_str(f"{len(records)} of {len(paths)} recordings started")
            return True

        while queue or pending or (upcoming and not stop):
            # Recordings are prepared as the cluster needs work, so tasks start at once.
            while len(pending) < in_flight and (queue or (upcoming and not stop)):
                if not queue:
                    stop = not prepare(*upcoming.pop(0))
                    continue
                ri, k = queue.pop(0)
                r = records[ri]
                if r.failed:
                    continue
                key = f"{ri}:{k}"
                if not counter_up:
                    # Tasks wait for the counter before they label: a worker killed while
                    # its task waited for the counter to start would be retried unseen
                    # (nothing counted its first start). Its start overlapped the first
                    # recording's preparation.
                    ray.get(counter.snapshot.remote())
                    counter_up = True
                ref = remote_piece.remote(str(store.resolve_path(r.row.id)), topics_of[ri],
                                          cfg, r.geometry, r.pieces[k], counter, key)
                pending[ref] = (ri, k)
            if not pending:
                continue
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            frames, starts = ray.get(counter.snapshot.remote())
            bar.n = min(frames, bar.total)
            bar.refresh()
            retries = {k: n - 1 for k, n in starts.items() if n > 1}
            for ref in ready:
                ri, k = pending.pop(ref)
                r = records[ri]
                try:
                    piece = ray.get(ref)
                except Exception as exc:   # the task failed (its error) or its retries ran out
                    if not r.failed:
                        r.failed = task_error(exc)
                        results[r.index] = {"recording": r.result.recording, "status": "error",
                                            "error": f"{r.result.recording}: {r.failed}",
                                            "fatal": False, "warnings": r.result.warnings}
                        for other, (rj, _) in list(pending.items()):
                            if rj == ri:
                                ray.cancel(other, force=True)
                    continue
                if r.failed:
                    continue
                r.waiting[k] = piece
                _write_ready(store, r)
                if r.written == len(r.pieces):
                    results[r.index] = _finish(store, r, cfg, endpoint, retries, ri)
    except BaseException:
        # Ctrl-C (or the store failing): stop every task now. Track sets begun here stay
        # unfinished, their staged rows invisible; the next run drops them.
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:
                pass
        raise
    finally:
        bar.close()
        store.close()
        if started_here:
            ray.shutdown()
    for i, path in enumerate(paths):
        if results[i] is None:
            results[i] = {"recording": Path(path).name, "status": "not run", "warnings": []}
    return results


def _write_ready(store, r: _Recording) -> None:
    """Write the pieces that are next in order (each piece in its own transactions)."""
    while r.written in r.waiting:
        piece = r.waiting.pop(r.written)
        for first, data in piece.crumbs:
            store.append_track_chunk(r.track_set, first, data)
        for provenance, masks in piece.masks:
            store.put_masks(r.row.id, provenance, masks, staged_for=r.track_set)
        for wps in piece.waypoints:
            store.put_waypoints(r.row.id, "odometry", wps, staged_for=r.track_set)
        r.stats.merge(piece.stats)
        failures = r.rec.metadata.setdefault("decode_failures", [])
        failures += [f for f in piece.decode_failures if f not in failures]
        r.written += 1


def _finish(store, r: _Recording, cfg, endpoint, retries: dict, ri: int) -> dict:
    result = finish_labelling(store, r.row.id, r.rec, cfg, endpoint, r.track_set, r.stats,
                              r.result)
    out = asdict(result)
    n = sum(v for k, v in retries.items() if k.startswith(f"{ri}:"))
    out["retries"] = n
    if n:
        out["warnings"].append(f"{n} task(s) ran again after their worker died")
    r.rec = None     # the driver keeps no frames of finished recordings
    return out


def _error(path, exc: VenturaError) -> dict:
    from ventura_viz.store.label_store import StoreError

    return {"recording": Path(path).name, "status": "error", "error": str(exc),
            "fatal": isinstance(exc, StoreError), "warnings": []}
