"""Run locks: a process works in a run only while it holds `<runs dir>/.locks/<run id>.lock`."""

from __future__ import annotations

import fcntl
import json
import os
import socket
from pathlib import Path

from prefmorl_cli.experiment.errors import StoreError
from prefmorl_cli.experiment.errors import one_line as _one_line
from prefmorl_cli.experiment.ids import check_run_id

LOCKS = ".locks"


class RunLocked(StoreError):
    """Another process holds the run's lock."""


class RunLock:
    """An exclusive `flock` on `<runs dir>/.locks/<run id>.lock`, held while a process works in a run.

    The lock lives outside the run folder so that it can be taken before the folder exists and
    survives the folder being replaced. The kernel frees it when the process dies, however it dies,
    so a crashed run never stays locked. `flock` needs a file system that honours it (local disks
    and NFSv4 do).
    """

    def __init__(self, runs_dir: Path, run_id: str) -> None:
        check_run_id(run_id)
        self.runs_dir = Path(runs_dir)
        self.path = self.runs_dir / LOCKS / f"{run_id}.lock"
        self.run_id = run_id
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock now or raise RunLocked naming the holder."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StoreError(f"cannot write to {self.runs_dir}: {_one_line(exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RunLocked(f"run {self.run_id} is being worked on by another process{holder}") from None
        except OSError as exc:
            os.close(fd)
            raise StoreError(f"cannot lock run {self.run_id} ({_one_line(exc)})") from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_holder(fd: int) -> str:
    try:
        holder = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f" (pid {int(holder['pid'])} on {holder['host']})"
    except (OSError, ValueError, KeyError, TypeError):
        return ""
