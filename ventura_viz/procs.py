"""Child processes that never outlive the program that started them."""

from __future__ import annotations

import threading


def die_with_parent() -> None:
    """Run in a child process (as `preexec_fn` or a pool initializer): on Linux it receives
    SIGTERM when its parent dies, even by kill -9, so no worker keeps writing to a workspace or
    serving a port after the job was stopped. Elsewhere it does nothing."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_lasting_child(argv: list[str], **popen_kwargs):
    """`subprocess.Popen(argv, preexec_fn=die_with_parent)`, from a thread that lives as long
    as this process: the parent-death signal fires when the *thread* that started the child
    ends, and the caller's thread (a UI callback's) may end any time."""
    import queue
    import subprocess

    global _launcher
    with _launcher_lock:
        if _launcher is None:
            requests: "queue.Queue" = queue.Queue()

            def serve() -> None:
                while True:
                    args, kwargs, answer = requests.get()
                    try:
                        answer.put((True, subprocess.Popen(args, preexec_fn=die_with_parent,
                                                           **kwargs)))
                    except BaseException as exc:  # handed to the caller
                        answer.put((False, exc))

            threading.Thread(target=serve, daemon=True, name="child-launcher").start()
            _launcher = requests
    answer: "queue.Queue" = queue.Queue(maxsize=1)
    _launcher.put((list(argv), popen_kwargs, answer))
    ok, value = answer.get()
    if not ok:
        raise value
    return value


_launcher = None
_launcher_lock = threading.Lock()


def stop_child(proc, timeout_s: float = 5.0) -> None:
    """End a child process: SIGTERM, then SIGKILL if it is still there after `timeout_s`."""
    import subprocess

    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()


def pool_worker_init() -> None:
    """A process pool's initializer: the worker dies with its parent, and its progress bars
    take a lock of their own: tqdm's default lock is shared between processes, and a worker
    killed while holding it (Ctrl-C terminates workers) would leave the parent waiting for it
    forever."""
    from tqdm import tqdm

    die_with_parent()
    tqdm.set_lock(threading.RLock())


def pid_alive(pid: int) -> bool:
    """Is a process with this id running (leftovers of dead ones may be cleaned up)?"""
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's: alive
        return True
    return True


class DeferredInterrupt:
    """Ctrl-C or SIGTERM held until a safe point: the first one only records itself, which a
    loop checks (`requested`) between steps, to save what it has and then `stop_now()`; a
    second one acts at once. The held signal is then handed to the handler it replaced (so
    Ctrl-C stops as Ctrl-C, exit 130, and SIGTERM as the CLI's SIGTERM, exit 143). Only
    signals with a Python handler are held, and only in the main thread; elsewhere it does
    nothing (the signal behaves as usual)."""

    def __init__(self, on_forced=None) -> None:
        self.pending: int | None = None
        self._previous: dict = {}
        self._on_forced = on_forced   # called on a second signal, before it acts (a note)

    @property
    def requested(self) -> bool:
        return self.pending is not None

    def __enter__(self) -> "DeferredInterrupt":
        import signal

        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(signum)
            if callable(handler):   # not SIG_DFL / SIG_IGN: Python would act on it
                self._previous[signum] = signal.signal(signum, self._on_signal)
        return self

    def _on_signal(self, signum, frame) -> None:
        if self.pending is not None:   # a second one: now
            if self._on_forced is not None:
                self._on_forced()
            self._hand_over(signum, frame)
        self.pending = signum

    def _hand_over(self, signum, frame) -> None:
        handler = self._previous.get(signum)
        self.__exit__()
        handler(signum, frame)   # raises (KeyboardInterrupt, or the CLI's Terminated)
        raise KeyboardInterrupt   # a handler that returned: still stop

    def stop_now(self) -> None:
        """At the safe point: act on the held signal as its own handler would have."""
        if self.pending is not None:
            self._hand_over(self.pending, None)

    def __exit__(self, *exc) -> None:
        import signal

        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}
