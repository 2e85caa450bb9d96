"""Helpers shared by the tests: synthetic frames and poses, running the CLI."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

W, H = 96, 64
K = np.array([[80.0, 0, W / 2], [0, 80.0, H / 2], [0, 0, 1]])
DT_NS = 100_000_000


def synthetic_frame(i: int, w: int = W, h: int = H) -> np.ndarray:
    """A textured frame whose content identifies its index (mean grows with i)."""
    import cv2

    rng = np.random.default_rng(i)
    coarse = rng.uniform(0, 60, (h // 8, w // 8, 3)).astype(np.float32)
    base = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.clip(base + min(i * 3, 190), 0, 255).astype(np.uint8)


def pose_at(i: int) -> tuple[list[float], list[float]]:
    yaw = 0.02 * i
    return [0.1 * i, 0.01 * i * i, 0.0], [0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))]


def as_at_a_terminal() -> None:
    """`preexec_fn` for a child the test will Ctrl-C: a suite started in the background
    (`make test &`, `nohup`, some CI runners) inherits SIGINT ignored, and Python then never
    installs its KeyboardInterrupt handler, so the child would not see the test's SIGINT and
    would run on (that is what `nohup` is for)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_cli(*args: str, check: bool = False, cwd: Path | None = None,
            timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the installed console script the way a user does."""
    exe = Path(sys.executable).with_name("ventura-viz")
    proc = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"ventura-viz {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return proc


