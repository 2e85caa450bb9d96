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
    """Ctrl-C held until a safe point: the first SIGINT only sets `requested`, which a loop
    checks between steps (to save what it has, then stop); a second one interrupts at once.
    Outside the main thread, or where SIGINT is not Python's default handler, it does
    nothing (the interrupt behaves as usual)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def __enter__(self) -> "DeferredInterrupt":
        import signal

        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._on_interrupt)
        return self

    def _on_interrupt(self, signum, frame) -> None:
        import signal

        if self.requested:   # a second Ctrl-C: now
            signal.signal(signal.SIGINT, self._previous)
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
