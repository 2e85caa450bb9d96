"""Errors for expected mistakes (bad files, wrong flags). The CLI prints them on one line, exit 2."""

from __future__ import annotations

import os
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path


class VenturaError(Exception):
    """A user-facing error: the message names the file and what is wrong."""

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = Path(path) if path is not None else None
        super().__init__(f"{path}: {message}" if path is not None else message)


class RecordingError(VenturaError):
    """A recording cannot be opened or read."""


class FrameDecodeError(RecordingError):
    """One frame's bytes could not be decoded into an image."""


def os_error_reason(exc: OSError) -> str:
    """What an OSError means, in words (disk full, permission, name too long, ...)."""
    import errno

    return {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
            errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
            errno.ENAMETOOLONG: "file name too long",
            errno.EROFS: "read-only file system"}.get(exc.errno, exc.strerror or str(exc))


def describe_os_error(exc: OSError) -> str:
    """An OSError as `FILE: what happened`."""
    name = exc.filename
    blocker = file_in_the_way(exc)
    if blocker is not None:
        # errno's words ("File exists", "Not a directory") do not say that a file is in the
        # way of a folder, nor which: the path named may be a folder below it.
        within = "" if blocker == os.fsdecode(name) else f" (for {os.fsdecode(name)})"
        return f"{blocker}: is a file, where a folder is needed{within}"
    what = os_error_reason(exc)
    return f"{os.fsdecode(name)}: {what}" if name is not None else what


def _first_file_along(path: Path, *, itself: bool) -> Path | None:
    """The first of `path`'s folders (and `path`, when `itself`) that exists and is not a
    folder, from the root down; None when there is none."""
    for part in [*reversed(path.parents), *([path] if itself else [])]:
        if part.exists() and not part.is_dir():
            return part
    return None


def file_in_the_way(exc: OSError) -> str | None:
    """For an OSError from making a folder or a file inside one where a file stands (EEXIST,
    ENOTDIR): that file's path. None for any other error."""
    import errno

    if exc.errno not in (errno.EEXIST, errno.ENOTDIR) or exc.filename is None:
        return None
    blocker = _first_file_along(Path(os.fsdecode(exc.filename)), itself=True)
    return str(blocker) if blocker is not None else None


def check_no_file_in_the_way(path: str | Path) -> None:
    """Before any work: every folder above `path` that exists must be a folder; otherwise one
    line naming the file in the way and the path the user asked for."""
    path = Path(path)
    blocker = _first_file_along(path, itself=False)
    if blocker is not None:
        raise VenturaError(f"is a file, where a folder is needed (for {path})", blocker)


def check_output_folder(out: Path, flag: str = "--out") -> None:
    """An output folder (`--out` of training, `sample`, `eval closed-loop`, `--dest` of
    `pack-models`) must be a folder or not exist yet: one line, before any work."""
    if out.exists() and not out.is_dir():
        raise VenturaError(f"{flag} is a file; give a folder", out)
    check_no_file_in_the_way(out)


def check_own_folder(out: Path, own: Collection[str], what: str, flag: str = "--out",
                     markers: Collection[str] = ()) -> None:
    """An output folder that a run writes several files into: new, empty, or a folder of an
    earlier run of the same kind (resumed, replaced or left as it is; the caller decides). A
    folder with anything else in it is refused before any write: a run would overwrite its
    files (a README.md became a model card) or mix its files into an export, a workspace or
    a model. `own`: the names (or glob patterns) a run writes; `markers`: those only such a
    run has, one of which must be there (none given: no such test). Hidden entries (temp
    files) are not counted."""
    from fnmatch import fnmatch

    check_output_folder(out, flag)
    export = enclosing_export(out)
    if export is not None:
        raise VenturaError(f"{flag} is inside an export ({export}), which the next export "
                           "of that name replaces whole, with this run's files: give a folder "
                           "outside it", out)
    if not out.is_dir():
        return
    entries = [p.name for p in out.iterdir() if not p.name.startswith(".")]
    if not entries:
        return
    foreign = sorted(n for n in entries if not any(fnmatch(n, pat) for pat in own))
    if foreign or (markers and not any(n in markers for n in entries)):
        names = foreign or sorted(entries)
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        raise VenturaError(f"{flag} holds files that are not from a {what} run ({shown}); "
                           "the run would overwrite or mix with them: give a new or empty "
                           "folder", out)


def enclosing_export(path: Path) -> Path | None:
    """The ventura-viz export that `path` lies inside (not `path` itself), if any: an export
    given again with --overwrite is replaced whole, with whatever was put into it."""
    import json

    try:
        parents = Path(os.path.abspath(path)).parents
    except (OSError, ValueError):
        return None
    for parent in parents:
        meta = parent / "dataset.json"
        try:
            if not meta.is_file():
                continue
            tool = json.loads(meta.read_text()).get("tool_version", "")
        except (OSError, ValueError, AttributeError):
            continue
        if str(tool).startswith("ventura-viz"):
            return parent
    return None


@contextmanager
def damaged_file_is_one_line(path: Path, message: str) -> Iterator[None]:
    """Reading a saved model or checkpoint (torch.load and what uses its tensors): any failure
    but ours becomes one line, `message` with `{kind}` as the failure's type. A damaged file
    fails in many ways (zip, pickle, missing keys, shapes), and torch's own text is a
    paragraph (for random bytes, about weights_only): the kind and what to do are what help."""
    try:
        yield
    except VenturaError:
        raise
    except Exception as exc:
        raise VenturaError(message.format(kind=type(exc).__name__), path) from None
