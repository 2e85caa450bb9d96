"""The image files of an export, re-encoded in worker processes (`--jobs`) or on a Ray cluster
(`--ray`) when the source needs it.

An export keeps the recording's own JPEG bytes where it logged JPEG. Anything else (a video,
raw or PNG frames) is decoded and encoded as JPEG, and for a video source that is most of an
export's time. With workers, the frames to export are cut into pieces (`PIECE_FRAMES` each, in
the order the export writes them); a few pieces at a time are re-encoded ahead of the writer,
which takes their bytes in order. The bytes are the serial export's (same decoder, encoder and
quality), and the driver alone writes the export folder, so interrupting it leaves the same
nothing-published state as a serial export.

On a cluster, the recordings' paths must be reachable from every node, as for
`autolabel --ray`.
"""

from __future__ import annotations

from collections import deque

from ventura_viz.errors import VenturaError
from ventura_viz.io.codecs import encode_jpeg

EXPORT_JPEG_QUALITY = 95
PIECE_FRAMES = 200    # frames per task: a video seeks once per piece
MAX_AHEAD = 32


def jpeg_file(rec, frame: int) -> tuple[bytes, bool]:
    """The frame as a JPEG file, and whether it was encoded here: as logged when it is JPEG
    (False), else decoded once and encoded (True: known to decode)."""
    enc = rec.encoded(frame)
    if enc.kind == "jpeg":
        return bytes(enc.data), False  # as logged: no re-encoding
    return encode_jpeg(rec.frame_from(frame, enc), EXPORT_JPEG_QUALITY), True


def image_bytes(rec, frame: int) -> bytes:
    """The frame as a JPEG file (`jpeg_file` without the flag)."""
    return jpeg_file(rec, frame)[0]


def encode_piece(path: str, topics: dict, frames: list[int]) -> list[bytes] | None:
    """A worker's task: the JPEG bytes of `frames` of the recording at `path`, or None when the
    recording logged JPEG (nothing to re-encode: the writer copies those bytes itself)."""
    import cv2

    from ventura_viz.io import open_recording

    cv2.setNumThreads(1)   # one core per task: workers would fight over OpenCV's pool
    rec = open_recording(path, **topics)
    if rec.encoded(frames[0]).kind == "jpeg":
        return None
    return [image_bytes(rec, f) for f in frames]


class SerialImages:
    """Every image encoded in this process, when it is written (the default). `encoded_here`:
    the (recording id, frame)s whose JPEG was encoded from pixels rather than copied, which the
    export's read-back check need not decode."""

    workers = 0

    def __init__(self):
        self.encoded_here: set[tuple[int, int]] = set()

    def get(self, recording_id: int, rec, frame: int) -> bytes:
        data, made = jpeg_file(rec, frame)
        if made:
            self.encoded_here.add((recording_id, frame))
        return data

    def close(self, abort: bool = False) -> None:
        pass


def _worker_init() -> None:
    """Ctrl-C reaches the whole process group: a worker leaves it to the exporting process,
    which stops the workers itself (else each printed a traceback of where it was waiting)."""
    import signal

    from ventura_viz.procs import pool_worker_init

    pool_worker_init()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _ProcessEngine:
    def __init__(self, jobs: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = jobs
        # Spawned, not forked: the exporting process may hold decoder threads (PyAV) whose
        # locks a forked child would inherit taken, and hang on.
        self._pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init,
                                         mp_context=multiprocessing.get_context("spawn"))

    def submit(self, *args):
        return self._pool.submit(encode_piece, *args)

    def result(self, handle):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return handle.result()
        except BrokenProcessPool:
            raise VenturaError("a worker process re-encoding images died (killed, or out of "
                               "memory); nothing was published: run the export again") from None

    def cancel(self, handle) -> None:
        handle.cancel()

    def close(self, abort: bool) -> None:
        if abort:   # Ctrl-C: stop the workers now rather than after their pieces
            for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
                try:
                    proc.terminate()
                except Exception:
                    pass
        self._pool.shutdown(wait=not abort, cancel_futures=True)


class _RayEngine:
    def __init__(self, address: str, num_cpus: int | None):
        from ventura_viz.cluster import LOCAL, TASK_RETRIES, connect, require_ray

        self._ray = require_ray()
        self._started_here = connect(address, num_cpus if address == LOCAL else None)
        self._remote = self._ray.remote(max_retries=TASK_RETRIES, retry_exceptions=False,
                                        num_cpus=1)(encode_piece)
        self.workers = max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def submit(self, *args):
        return self._remote.remote(*args)

    def result(self, handle):
        from ventura_viz.cluster import task_error

        try:
            return self._ray.get(handle)
        except self._ray.exceptions.RayError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, VenturaError):
                raise cause from None
            raise VenturaError(f"re-encoding images on Ray failed: {task_error(exc)}") from None

    def cancel(self, handle) -> None:
        try:
            self._ray.cancel(handle, force=True)
        except Exception:
            pass

    def close(self, abort: bool) -> None:
        if self._started_here:
            self._ray.shutdown()


class ParallelImages:
    """Pieces of the export's frames re-encoded ahead of the writer, at most `ahead` pieces
    in flight, handed out in order. `plan` is (recording id, path, topics, frames) per
    recording, in the order the export writes them; the writer may skip planned frames (a
    frame left out for its mask), never go back."""

    def __init__(self, engine, plan: list[tuple[int, str, dict, list[int]]], ahead: int,
                 piece_frames: int = PIECE_FRAMES):
        self._engine = engine
        self.workers = engine.workers
        self._serial = SerialImages()   # frames the writer copies or encodes itself
        self.encoded_here = self._serial.encoded_here
        self._todo = deque((rid, path, topics, frames[i:i + piece_frames])
                           for rid, path, topics, frames in plan
                           for i in range(0, len(frames), piece_frames))
        self._ahead = max(1, ahead)
        self._flight: deque = deque()   # (recording id, frames, handle), in order
        self._current: tuple[int, dict[int, bytes] | None] | None = None
        self._top_up()

    def _top_up(self) -> None:
        while self._todo and len(self._flight) < self._ahead:
            rid, path, topics, frames = self._todo.popleft()
            self._flight.append((rid, frames, self._engine.submit(path, topics, frames)))

    def get(self, recording_id: int, rec, frame: int) -> bytes:
        while True:
            if self._current is not None and self._current[0] == recording_id:
                got = self._current[1]
                if got is None:          # logged as JPEG: copy it here
                    return self._serial.get(recording_id, rec, frame)
                if frame in got:
                    self.encoded_here.add((recording_id, frame))
                    return got.pop(frame)
            if not self._flight:         # not planned (left out early): encode it here
                return self._serial.get(recording_id, rec, frame)
            rid, frames, handle = self._flight.popleft()
            self._top_up()
            if rid != recording_id or (frame not in frames and frames[-1] < frame):
                self._engine.cancel(handle)   # a piece whose frames were all left out
                self._current = None
                continue
            data = self._engine.result(handle)
            if data is None:
                self._drop(rid)
            self._current = (rid, None if data is None else dict(zip(frames, data)))

    def _drop(self, recording_id: int) -> None:
        """The recording logged JPEG: its other pieces have nothing to do."""
        self._todo = deque(t for t in self._todo if t[0] != recording_id)
        keep = deque()
        for item in self._flight:
            if item[0] == recording_id:
                self._engine.cancel(item[2])
            else:
                keep.append(item)
        self._flight = keep
        self._top_up()

    def close(self, abort: bool = False) -> None:
        for _, _, handle in self._flight:
            self._engine.cancel(handle)
        self._flight.clear()
        self._engine.close(abort)


def make_engine(jobs: int = 1, ray_address: str | None = None):
    """`jobs` local worker processes, or a Ray cluster (`jobs` workers when it is local)."""
    if ray_address is not None:
        return _RayEngine(ray_address, jobs if jobs > 1 else None)
    return _ProcessEngine(jobs)


def image_workers(plan: list[tuple[int, str, dict, list[int]]], *, jobs: int = 1,
                  ray_address: str | None = None):
    """SerialImages, or ParallelImages on `jobs` local processes or a Ray cluster."""
    if ray_address is None and jobs <= 1:
        return SerialImages()
    engine = make_engine(jobs, ray_address)
    # Two pieces per worker keep every worker busy; the cap bounds what waits in memory
    # (a piece of 200 frames at 960 x 540 is about 30 MB of JPEG).
    return ParallelImages(engine, plan, ahead=min(2 * engine.workers, MAX_AHEAD))
