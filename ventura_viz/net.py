"""Network checks shared by the commands that talk to other programs (a Ray cluster, a Rerun
viewer): fail at once, with the reason, where the other side's client would retry silently."""

from __future__ import annotations

import socket
import subprocess
import time


def unreachable(host: str, port: int, timeout: float) -> str | None:
    """Why nothing accepts a TCP connection at host:port ("Connection refused", "timed out"),
    or None when something does."""
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return None
    except OSError as exc:
        return "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))


def wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """Until something accepts connections on 127.0.0.1:`port` (or `proc` ends)."""
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None:
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 just now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
