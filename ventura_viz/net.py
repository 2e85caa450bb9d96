"""Network checks shared by the commands that talk to other programs (a Ray cluster, a Rerun
viewer): fail at once, with the reason, where the other side's client would retry silently."""

from __future__ import annotations


def unreachable(host: str, port: int, timeout: float) -> str | None:
    """Why nothing accepts a TCP connection at host:port ("Connection refused", "timed out"),
    or None when something does."""
    import socket

    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return None
    except OSError as exc:
        return "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
