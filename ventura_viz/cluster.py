"""Ray clusters for batch work (`autolabel --ray`, `export --ray`): reach one, or start one on
this machine, and say plainly why not."""

from __future__ import annotations

from ventura_viz.errors import VenturaError

LOCAL = "local"
TASK_RETRIES = 3                # a task whose worker dies (killed, out of memory) runs again


def require_ray():
    try:
        import ray
    except ImportError as exc:
        raise VenturaError("--ray needs the Ray package: pip install 'ventura-viz[ray]' "
                           f"({exc})") from None
    return ray


def check_address(address: str, hint: str = "") -> str:
    """`local`, `auto`, `ray://host:port` or `host:port`; anything else is a mistake (for
    `autolabel`, most often a recording typed right after `--ray`: `hint` says so)."""
    a = address.strip()
    if a in (LOCAL, "auto"):
        return a
    rest = a[len("ray://"):] if a.startswith("ray://") else a
    if "://" in rest:   # e.g. the dashboard's http:// address, pasted
        raise VenturaError(f"--ray {address!r}: give the cluster's HOST:PORT (the GCS port, "
                           "6379 by default) or ray://HOST:PORT (Ray Client, 10001), not a "
                           "web address")
    host, sep, port = rest.rpartition(":")
    if sep and host and port.isdigit():
        if not 0 < int(port) < 65536:
            raise VenturaError(f"--ray {address!r}: port {port} is not a port (1-65535)")
        return a
    raise VenturaError(f"--ray {address!r}: give 'local' (a Ray cluster on this machine), "
                       "'auto' (the cluster this machine belongs to), HOST:PORT or "
                       f"ray://HOST:PORT{hint}")


def announce(address: str) -> None:
    """Say so on stderr before `connect`: starting or joining a cluster takes seconds."""
    import sys

    print("starting a local Ray cluster ..." if address == LOCAL else
          f"joining the Ray cluster at {address} ...", file=sys.stderr, flush=True)


CONNECT_TIMEOUT_S = 10.0


def probe(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail at once when nothing listens at a HOST:PORT or ray://HOST:PORT address: Ray itself
    retries an unreachable cluster without end, printing a line every few seconds."""
    from ventura_viz.net import unreachable

    hostport = address[len("ray://"):] if address.startswith("ray://") else address
    host, _, port = hostport.rpartition(":")
    if not port.isdigit():
        raise VenturaError(f"--ray {address!r}: the address needs a port (HOST:PORT)")
    reason = unreachable(host, int(port), timeout)
    if reason:
        raise VenturaError(f"cannot reach the Ray cluster at {address!r} ({reason}); is "
                           "`ray start --head` running there, and is the port open?")


def connect(address: str, num_cpus: int | None = None) -> bool:
    """Join the Ray cluster at `address`, or start one on this machine for `local` (with
    `num_cpus` workers). True when this call started it (the caller shuts it down)."""
    ray = require_ray()
    address = check_address(address)
    if ray.is_initialized():
        return False
    try:
        if address == LOCAL:
            # Tasks run with one CPU each, so `num_cpus` is also how many run at once.
            ray.init(num_cpus=num_cpus, include_dashboard=False, configure_logging=False,
                     logging_level="warning", log_to_driver=True,
                     object_store_memory=256 * 1024 * 1024)
        else:
            if address != "auto":
                probe(address)
            ray.init(address=address, configure_logging=False, logging_level="warning")
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise VenturaError(f"cannot reach the Ray cluster at {address!r}: {exc}") from None
    return address == LOCAL


def task_error(exc: BaseException) -> str:
    """A failed Ray task's error, for a person: its own VenturaError as it is."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, VenturaError):
        return str(cause)
    if cause is not None:
        return f"{type(cause).__name__}: {cause}"
    return f"its task failed {TASK_RETRIES + 1} times ({type(exc).__name__}: " \
           f"{str(exc).splitlines()[0] if str(exc) else ''})"
