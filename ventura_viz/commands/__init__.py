"""The `ventura-viz` command line: one console script, one module per verb.

Each verb module has `NAME`, `HELP`, `add_arguments(parser)` and `run(args) -> int`: a thin
layer over an importable library function. Expected mistakes (bad files, wrong flags) print one
line `ventura-viz: error: ...` and exit 2; Ctrl-C exits 130 after the running job has left its
outputs consistent.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ventura_viz import __version__
from ventura_viz.errors import VenturaError, describe_os_error

# In the order `--help` lists them.
VERBS = ("info", "convert", "sample", "autolabel", "workspace", "export", "log", "app", "train",
         "eval", "pack_models")


def build_parser(verb_to_run: str | None = None) -> argparse.ArgumentParser:
    """The whole command line. A verb's `add_heavy_arguments` (options whose definitions need
    a slow import, like rerun's standard ones) are added for `verb_to_run` only, or for every
    verb when it is None, so that starting one verb never pays for another's imports."""
    parser = argparse.ArgumentParser(
        prog="ventura-viz",
        description="Turn robot logs into language-conditioned path-planning datasets: ingest, "
                    "auto-label, review in a web app, export, train and evaluate (VENTURA).")
    parser.add_argument("--version", action="version", version=f"ventura-viz {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name in VERBS:
        verb = importlib.import_module(f"ventura_viz.commands.{name}")
        p = sub.add_parser(verb.NAME, help=verb.HELP, description=verb.HELP)
        verb.add_arguments(p)
        if hasattr(verb, "add_heavy_arguments") and verb_to_run in (None, verb.NAME):
            verb.add_heavy_arguments(p)
        p.set_defaults(_run=verb.run)
    return parser


def _exit_now_if_rerun_is_stuck(code: int) -> None:
    """A Rerun stream whose file writer stopped (a full disk) blocks for ever when it is
    released, as it would be at interpreter exit: leave without that."""
    mod = sys.modules.get("ventura_viz.rerun_log")
    if mod is not None and mod.ABANDONED_STREAMS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, `timeout`, a service manager) or SIGHUP, handled like Ctrl-C: the
    running job stops the way it does on Ctrl-C, leaving no temp files and its outputs
    consistent; the process then exits with 128 + `signum`."""

    def __init__(self, signum: int = 15):
        super().__init__()
        self.signum = signum


def terminate_like_ctrl_c() -> None:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    me = os.getpid()

    def on_term(signum, frame):
        if os.getpid() != me:   # a forked worker: die as before, its parent cleans up
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated(signum)

    signal.signal(signal.SIGTERM, on_term)
    if signal.getsignal(signal.SIGHUP) is signal.SIG_DFL:   # not under nohup
        signal.signal(signal.SIGHUP, on_term)   # the terminal closed: as SIGTERM


def leave_early_on_a_signal(code: int) -> None:
    """The job is done and its outputs are in place: Ctrl-C or SIGTERM while the interpreter
    winds down (joining a process pool's threads, releasing streams) ends it with the job's
    own status, where Python's default killed it by the signal (status -2, as if the job had
    been stopped) and could print a traceback from the clean-up."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def leave(signum, frame):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

    signal.signal(signal.SIGINT, leave)
    signal.signal(signal.SIGTERM, leave)


def main(argv: list[str] | None = None) -> int:
    import sqlite3

    # File names need not be UTF-8: print them escaped rather than die on them.
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    # Before the verbs are imported (half a second): Ctrl-C or SIGTERM then was a traceback
    # from an import, or a death by the signal (review).
    terminate_like_ctrl_c()
    try:
        from ventura_viz.commands.eval import normalise_argv

        argv = normalise_argv(list(sys.argv[1:] if argv is None else argv))
        parser = build_parser(next((a for a in argv if a in VERBS), ""))
        args = parser.parse_args(argv)
        code = int(args._run(args) or 0)
        leave_early_on_a_signal(code)
        return code
    except VenturaError as exc:
        print(f"ventura-viz: error: {exc}", file=sys.stderr)
        _exit_now_if_rerun_is_stuck(2)
        return 2
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        print(f"ventura-viz: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        # Leave now: every write is already committed or rolled back, and interpreter exit
        # can hang joining a process pool whose workers were killed mid-message.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + exc.signum if terminated else 130)
    except BrokenPipeError:
        return 0
    except OSError as exc:  # expected on a full disk, an unreadable file, a too-long name
        print(f"ventura-viz: error: {describe_os_error(exc)}", file=sys.stderr)
        _exit_now_if_rerun_is_stuck(2)
        return 2
    except sqlite3.Error as exc:  # outside the store's own translation
        print(f"ventura-viz: error: label database: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
