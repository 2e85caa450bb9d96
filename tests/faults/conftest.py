"""Fault injection: small file systems that fill up, children killed at random points."""

from __future__ import annotations

import subprocess

import pytest


@pytest.fixture
def small_disk(tmp_path):
    """Mount a tmpfs of the given size (MB) and return its folder; skipped where mounting is
    not allowed (not root, or no CAP_SYS_ADMIN)."""
    mounts = []

    def make(megabytes: float) -> Path:
        d = tmp_path / f"disk{len(mounts)}"
        d.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={int(megabytes * 1024)}k",
                               "tmpfs", str(d)], capture_output=True)
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.decode().strip()})")
        mounts.append(d)
        return d

    yield make
    for d in mounts:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)
