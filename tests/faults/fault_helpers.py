"""Helpers of the fault-injection tests: children started and killed, one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from helpers import as_at_a_terminal

VENTURA = Path(sys.executable).with_name("ventura-viz")


def start_cli(*args, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([str(VENTURA), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=as_at_a_terminal,
                            **kwargs)


def kill_after(proc: subprocess.Popen, seconds: float, sig: int = 9) -> bool:
    """Send `sig` after `seconds` unless the process finished; True if it was killed."""
    deadline = time.time() + seconds
    while time.time() < deadline:
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    if proc.poll() is not None:
        return False
    os.kill(proc.pid, sig)
    proc.communicate(timeout=60)
    return True


def assert_one_error(proc, *needles: str) -> str:
    """Exit 2, no traceback, exactly one `ventura-viz: error:` line holding every needle."""
    stderr = proc.stderr if isinstance(proc.stderr, str) else proc.stderr.decode()
    assert proc.returncode == 2, (proc.returncode, stderr, proc.stdout)
    assert "Traceback" not in stderr, stderr
    errors = [ln for ln in stderr.splitlines() if ln.startswith("ventura-viz: error:")]
    assert len(errors) == 1, stderr
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]
