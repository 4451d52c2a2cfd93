"""Atomic writes: to a dot-prefixed temp file in the same folder, fsynced, then moved over the target.

A reader sees the old file or the new one, never half of one, and globs (which skip dot files) never
see the temp file; a Ctrl-C or SIGTERM meanwhile takes effect once the file is in place.
"""

from __future__ import annotations

import json
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


def temp_path(path: Path) -> Path:
    """The dot-prefixed temp file next to `path` that an atomic write goes through."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Call `write` on a temp file next to `path`, fsync it, then move it over `path` in one step.

    On any failure the temp file is removed and `path` is left as it was. A Ctrl-C or SIGTERM that
    arrives meanwhile takes effect once the file is in place (`signals_deferred`).
    """
    tmp = temp_path(path)
    with signals_deferred():
        try:
            with open(tmp, "wb") as handle:
                write(handle)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        fsync_dir(path.parent)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held for the duration, then delivered to the handlers they would have met.

    A handler that raises (Ctrl-C's KeyboardInterrupt, the runner's SIGTERM) would otherwise raise
    inside whatever the block calls, and not every library lets it through: torch.save's zip writer
    turns it into "RuntimeError: unexpected pos", so a stopped run was marked failed instead of
    killed. Main thread only (signals are handled there); elsewhere a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: held.append(signum)) for sig in _DEFERRED}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(held):
            signal.raise_signal(sig)  # the restored handler runs as this returns


_DEFERRED = (signal.SIGINT, signal.SIGTERM)


def fsync_dir(folder: Path) -> None:
    """Make a rename durable; best effort (not every file system lets a folder be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def json_bytes(data: Any) -> bytes:
    return (json.dumps(data, indent=2, allow_nan=False) + "\n").encode()
