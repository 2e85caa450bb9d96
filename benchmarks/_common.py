"""Shared helpers for benchmarks: JSON output and peak memory."""

from __future__ import annotations

import json
import resource
import sys


def peak_rss_mb() -> float:
    """This process's own peak resident memory. Linux's `ru_maxrss` keeps what the process had
    before `exec`, so a child started by a large parent reports at least the parent's size;
    `VmHWM` belongs to the process's own (post-exec) memory."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def emit(result: dict, args, **settings) -> None:
    """Print `result` (JSON with --json) with the settings it ran with: the script's arguments,
    what it adds in `settings`, and any `settings` the result already has."""
    as_json = bool(getattr(args, "json", False))
    ran_with = {k: (str(v) if not isinstance(v, (int, float, str, bool, type(None), list))
                    else v) for k, v in vars(args).items() if k != "json"}
    result = {**result, "settings": {**ran_with, **settings, **result.get("settings", {})}}
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>28}: {v}")
    sys.stdout.flush()
